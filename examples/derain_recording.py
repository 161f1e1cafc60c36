#!/usr/bin/env python3
"""Derain a recording with premamba's default model and draw a before/after picture.

    /usr/bin/python3 examples/derain_recording.py samples/rainy_street.raw clean.aedat4 before_after.png

Reads any format premamba reads, streams it through the Derainer chunk by chunk (so a file
larger than memory works), writes the background events to OUT (format by extension) and a PNG
of one 33 ms slice: the input, the kept events and the removed events side by side.
"""

import argparse
import time

import numpy as np

import premamba


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("input")
    ap.add_argument("output")
    ap.add_argument("picture")
    ap.add_argument("--model", default=None, help="a checkpoint (default: the shipped model)")
    ap.add_argument("--at", type=float, default=0.5, help="slice time, share of the recording")
    args = ap.parse_args()

    derainer = premamba.Derainer(model=args.model)
    start = time.perf_counter()
    labelled = []  # every event with its prediction, for the picture
    with premamba.open(args.input) as reader:
        size = reader.info["sensor_size"]
        if size is None:
            raise SystemExit(f"{args.input}: the file does not say its sensor size")
        with premamba.Writer(args.output, size) as writer:
            for chunk in reader:
                done = derainer.push(chunk, size)
                writer.write(done[done["label"] == 0][["x", "y", "t", "p"]])
                labelled.append(done)
            done = derainer.finish()
            writer.write(done[done["label"] == 0][["x", "y", "t", "p"]])
            labelled.append(done)
    events = np.concatenate(labelled)
    seconds = time.perf_counter() - start
    rain = events["label"] == 1
    print(f"{len(events)} events in {seconds:.1f} s ({len(events) / seconds:,.0f} events/s): "
          f"{rain.sum()} removed as rain ({100 * rain.mean():.1f} %), "
          f"{len(events) - rain.sum()} kept -> {args.output}")

    t0 = events["t"][0] + args.at * (events["t"][-1] - events["t"][0])
    part = events[(events["t"] >= t0) & (events["t"] < t0 + 33_000)]
    scale = 2 if size[0] <= 640 else 1  # a 1280x720 sensor is wide enough as it is
    frames = [premamba.render(part[mask], size, scale=scale)
              for mask in (np.ones(len(part), bool), part["label"] == 0, part["label"] == 1)]
    gap = np.full((frames[0].shape[0], 8, 3), 128, np.uint8)
    premamba.write_png(args.picture, np.hstack([frames[0], gap, frames[1], gap, frames[2]]))
    print(f"input | kept | removed, 33 ms at {(t0 - events['t'][0]) / 1e6:.2f} s -> {args.picture}")


if __name__ == "__main__":
    main()
