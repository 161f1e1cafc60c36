"""premamba.filters, metrics, render and simulate against the CLI on the same files."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

import premamba


@pytest.fixture(scope="module")
def labelled(samples):
    return premamba.read(samples / "rainy_street_labelled.npz")


@pytest.mark.parametrize("method", ["baf", "stcf", "knoise", "ynoise", "ts", "dwf", "fwf"])
def test_every_filter_equals_the_cli(labelled, cli, tmp_path, method):
    ev, info = labelled
    src = tmp_path / "in.npz"
    premamba.write(src, ev, sensor_size=info["sensor_size"])
    cli("filter", src, tmp_path / "kept.npz", "--method", method)
    f = premamba.filters.make(method, info["sensor_size"])
    keep = f.classify(ev)
    assert keep.dtype == bool and keep.shape == (len(ev),)
    cli_kept, _ = premamba.read(tmp_path / "kept.npz")
    np.testing.assert_array_equal(ev["t"][keep], cli_kept["t"])
    np.testing.assert_array_equal(ev["x"][keep], cli_kept["x"])
    f.reset()
    np.testing.assert_array_equal(f.filter(ev)["t"], cli_kept["t"])


def test_filters_stream_and_take_tonics_parameter_names(labelled):
    ev, info = labelled
    size = info["sensor_size"] + (2,)  # tonic's (W, H, P)
    a = premamba.filters.make("stcf", size, filter_time=5000, k=1)
    b = premamba.filters.make("stcf", size, dt_us=5000, k=1)
    assert a.options == b.options == {"dt_us": 5000, "k": 1, "radius": 1, "match_polarity": True}
    whole = a.classify(ev)
    parts = np.concatenate([b.classify(ev[i:i + 999]) for i in range(0, len(ev), 999)])
    np.testing.assert_array_equal(whole, parts)
    keep, score = premamba.filters.make("ts", size).classify(ev, score=True)
    np.testing.assert_array_equal(keep, score >= 0.2)
    assert [m["name"] for m in premamba.filters.methods()] == [
        "baf", "stcf", "knoise", "ynoise", "ts", "dwf", "fwf"]
    with pytest.raises(ValueError, match="methods|unknown"):
        premamba.filters.make("median", size)
    with pytest.raises(ValueError, match="window"):
        premamba.filters.make("stcf", size, window=3)  # a parameter stcf does not take
    with pytest.raises(ValueError, match="unknown filter parameter"):
        premamba.filters.make("stcf", size, tau=3)


def test_metrics_are_the_official_ones(labelled, cli, tmp_path):
    labels = np.array([0, 0, 0, 1, 1, -1])
    pred = np.array([0, 1, 0, 1, 0, 1], dtype=bool)
    sr, nr, da = premamba.metrics.sr_nr_da(labels, pred)
    assert (sr, nr, da) == pytest.approx((2 / 3, 1 / 2, (2 / 3 + 1 / 2) / 2))
    s = premamba.metrics.score(labels, pred)
    assert (s["bg_kept"], s["bg_removed"], s["rain_kept"], s["rain_removed"], s["ignored"]) == (
        2, 1, 1, 1, 1)
    assert premamba.metrics.sr_nr_da([1, 1], [1, 1]) == (0.0, 1.0, 0.5)  # no background: SR 0
    with pytest.raises(ValueError, match="labels"):
        premamba.metrics.sr_nr_da([0, 2], [0, 0])
    with pytest.raises(ValueError, match="predictions"):
        premamba.metrics.sr_nr_da([0, 1], [0])
    # Against the CLI: `filter` prints the official score of a labelled input.
    ev, info = labelled
    src = tmp_path / "in.npz"
    premamba.write(src, ev, sensor_size=info["sensor_size"])
    out = cli("filter", src, tmp_path / "kept.npz", "--method", "baf").stdout
    printed = re.search(r"SR ([0-9.]+) .*NR ([0-9.]+) .*DA ([0-9.]+)", out)
    assert printed, out
    removed = ~premamba.filters.make("baf", info["sensor_size"]).classify(ev)
    ours = premamba.metrics.sr_nr_da(ev["label"], removed)
    assert ours == pytest.approx(tuple(float(v) for v in printed.groups()), abs=6e-5)


def test_render_equals_the_clis_frame(labelled, cli, tmp_path):
    ev, info = labelled
    src = tmp_path / "in.npz"
    premamba.write(src, ev, sensor_size=info["sensor_size"])
    for colour in ("polarity", "label"):
        png = tmp_path / f"{colour}.png"
        cli("render", src, png, "--duration", "33ms", "--colour", colour)
        part = ev[ev["t"] < ev["t"][0] + 33000]
        img = premamba.render(part, info["sensor_size"], palette=colour)
        assert img.shape == (260, 346, 3) and img.dtype == np.uint8
        np.testing.assert_array_equal(img, premamba.read_png(png))
    premamba.write_png(tmp_path / "back.png", img)
    np.testing.assert_array_equal(premamba.read_png(tmp_path / "back.png"), img)
    with pytest.raises(ValueError, match="palette"):
        premamba.render(ev[["x", "y", "t", "p"]], palette="label")


def test_simulate_writes_what_the_cli_writes(cli, tmp_path):
    runs = premamba.simulate(tmp_path / "py", rain=[100], scene="slide", duration=0.3,
                             sensor_size=(128, 96), seed=7)
    cli("simulate", "--out", tmp_path / "cli", "--rain", "100", "--scene", "slide",
        "--duration", "0.3", "--size", "128x96", "--seed", "7", "-q")
    assert len(runs) == 1 and runs[0]["rate_mm_h"] == 100 and runs[0]["rain"] > 100
    py_files = sorted(p.relative_to(tmp_path / "py")
                      for p in (tmp_path / "py").rglob("*.npz"))
    cli_files = sorted(p.relative_to(tmp_path / "cli")
                       for p in (tmp_path / "cli").rglob("*.npz"))
    assert py_files == cli_files and len(py_files) == 6  # 3 windows of raw and merge data
    for rel in py_files:
        a, _ = premamba.read(tmp_path / "py" / rel)
        b, _ = premamba.read(tmp_path / "cli" / rel)
        for name in ("x", "y", "t", "p"):
            np.testing.assert_array_equal(a[name], b[name])
    summary = json.loads((tmp_path / "py" / "summary.json").read_text())
    assert summary["runs"][0]["rain"] == runs[0]["rain"]
    with pytest.raises(ValueError, match="whole number"):
        premamba.simulate(tmp_path / "bad", rain=[2.5], duration=0.1, sensor_size=(32, 24))


def test_simulate_takes_the_streak_generator_as_the_cli_does(cli, samples, tmp_path):
    bg = samples / "rainy_street.raw"
    runs = premamba.simulate(tmp_path / "py", rain=[60], background=bg, duration=0.2, seed=3,
                             generator="streak", background_keep=0.5)
    cli("simulate", "--out", tmp_path / "cli", "--rain", "60", "--background", bg, "--duration",
        "0.2", "--seed", "3", "--generator", "streak", "--background-keep", "0.5", "-q")
    assert runs[0]["rain"] > 0 and runs[0]["noise_events"] > 0
    assert len(runs[0]["draws"]) == 1 and "threshold_on" in runs[0]["draws"][0]
    summary = json.loads((tmp_path / "cli" / "summary.json").read_text())
    assert summary["generator"] == "streak"
    assert summary["runs"][0]["draws"] == runs[0]["draws"]
    for rel in sorted(p.relative_to(tmp_path / "py") for p in (tmp_path / "py").rglob("*.npz")):
        a, _ = premamba.read(tmp_path / "py" / rel)
        b, _ = premamba.read(tmp_path / "cli" / rel)
        np.testing.assert_array_equal(a["t"], b["t"])
    with pytest.raises(ValueError, match="generator"):
        premamba.simulate(tmp_path / "bad", rain=[10], duration=0.1, generator="esim")


def _write(path, obj):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def _model(threshold_rows):
    return {"dry": False, "methods": [
        {"method": f"model@{t}", "threshold": t,
         "groups": {"all": {"SR": sr, "NR": nr, "DA": (sr + nr) / 2, "pooled_DA": (sr + nr) / 2}}}
        for t, sr, nr in threshold_rows]}


def test_cross_generator_summary_chooses_on_validation_and_reads_off_the_tests(tmp_path):
    # The threshold and the filter parameters come from val_streak (the best DA with SR >= 0.95),
    # the test figures at that same threshold / parameter; the test set's own sweep is only the
    # upper-bound row.
    import subprocess
    import sys
    tool = Path(__file__).resolve().parents[2] / "tools" / "cross_generator_summary.py"
    r = tmp_path
    _write(r / "val_streak/m/results.json",
           _model([(0.5, 0.99, 0.1), (0.3, 0.96, 0.5), (0.1, 0.90, 0.9)]))
    _write(r / "test_streak_real/m/results.json",
           _model([(0.5, 0.98, 0.2), (0.3, 0.93, 0.4), (0.1, 0.80, 0.99)]))
    roc = lambda pts: {"baf": [{"dt_us": d, "removed_background": 1 - sr, "removed_rain": nr}
                               for d, sr, nr in pts]}
    _write(r / "val_streak/filters/roc.json", roc([(100, 0.5, 0.9), (1000, 0.97, 0.3)]))
    _write(r / "test_streak_real/filters/roc.json", roc([(100, 0.6, 0.95), (1000, 0.96, 0.2)]))
    out = subprocess.run([sys.executable, str(tool), str(r)], check=True, capture_output=True,
                         text=True).stdout
    assert "| m | 0.5 (own) | 0.980 / 0.200 / 0.590 | 0.590 |" in out
    # 0.3 is val's best DA with SR >= 0.95 (0.1 has the best DA but SR 0.90).
    assert "| m | 0.3 (val-chosen) | 0.930 / 0.400 / 0.665 | 0.665 |" in out
    # baf at dt_us 1000 (val's only point with SR >= 0.95), read off the test sweep.
    assert "| baf | dt_us=1000 | 0.960 / 0.200 / 0.580 |" in out
    assert "upper bound) | | baf: 0.600 / 0.950 / 0.775 |" in out
