"""Shared fixtures of the Python suite: the CLI the bindings are compared with, the shared data
(../shared next to the checkout, or $PREMAMBA_SHARED_DIR) and the checkout's samples."""

import os
import pathlib
import subprocess

import pytest

SOURCE = pathlib.Path(__file__).resolve().parents[2]


def _shared():
    return pathlib.Path(os.environ.get("PREMAMBA_SHARED_DIR", SOURCE.parent / "shared"))


@pytest.fixture(scope="session")
def cli():
    path = os.environ.get("PREMAMBA_CLI", str(SOURCE / "build" / "premamba"))
    if not os.access(path, os.X_OK):
        pytest.fail(f"the premamba CLI is not built at {path} (set PREMAMBA_CLI)")

    def run(*args, check=True):
        r = subprocess.run([path, "--threads", "2", *map(str, args)], capture_output=True,
                           text=True)
        if check and r.returncode != 0:
            raise AssertionError(f"premamba {' '.join(map(str, args))} failed: {r.stderr}")
        return r

    return run


@pytest.fixture(scope="session")
def real():
    d = _shared() / "data" / "real"
    if not d.is_dir():
        pytest.fail(f"no shared recordings at {d} (set PREMAMBA_SHARED_DIR)")
    return d


@pytest.fixture(scope="session")
def samples():
    return SOURCE / "samples"
