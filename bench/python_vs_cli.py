#!/usr/bin/env python3
"""The Python bindings against the CLI on the same file: read, derain with the default model,
write the background events. Each side runs `--repeat` times; the median wall time is reported
(the CLI's includes its process start and LibTorch's load, the Python side's the model load).

    /usr/bin/python3 bench/python_vs_cli.py samples/rainy_street.raw [--mode chunked]
"""

import argparse
import os
import statistics
import subprocess
import tempfile
import time

import premamba


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("input")
    ap.add_argument("--mode", default="sliding")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cli", default=os.path.join(os.path.dirname(__file__), "..", "build",
                                                  "premamba"))
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    premamba.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        cli_out, py_out = os.path.join(tmp, "cli.npz"), os.path.join(tmp, "py.npz")
        cli_s, py_s = [], []
        for _ in range(args.repeat):
            t = time.perf_counter()
            subprocess.run([args.cli, "--threads", str(args.threads), "derain", args.input,
                            cli_out, "--mode", args.mode, "-q"], check=True)
            cli_s.append(time.perf_counter() - t)
            t = time.perf_counter()
            events, info = premamba.read(args.input)
            clean = premamba.Derainer(mode=args.mode).derain(events, info["sensor_size"])
            premamba.write(py_out, clean, sensor_size=info["sensor_size"])
            py_s.append(time.perf_counter() - t)
        a, _ = premamba.read(cli_out)
        b, _ = premamba.read(py_out)
        same = len(a) == len(b) and all((a[f] == b[f]).all() for f in ("x", "y", "t", "p"))
    n = len(events)
    c, p = statistics.median(cli_s), statistics.median(py_s)
    print(f"| {os.path.basename(args.input)} ({n} events, {args.mode}) | CLI {c:.2f} s "
          f"({n / c:,.0f} ev/s) | Python {p:.2f} s ({n / p:,.0f} ev/s) | Python / CLI "
          f"{p / c:.3f} | outputs identical: {same} |")


if __name__ == "__main__":
    main()
