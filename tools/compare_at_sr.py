#!/usr/bin/env python3
"""DA of candidate models at the shipped model's SR on each held-out set (issue 12).

Each candidate's (SR, DA) points come from the threshold rows of
results/<RUN>/<set>/new/results.json (scripts/general_model_eval.sh; read with
general_model_summary's load and model_rows). The DA at the shipped
model's SR (results/general/<set>/shipped/results.json) is interpolated linearly between the two
rows around it; a set whose shipped SR lies outside a candidate's rows says so. It compares what
the models separate, not where one global threshold falls.

Usage: python3 tools/compare_at_sr.py RUN [RUN...]   (e.g. general_phase3c general_phase3d)
"""
import pathlib
import sys

from general_model_summary import load, model_rows

SETS = ["test_drive", "test_fast", "test_night", "test_real", "test_real_extra", "test_slide",
        "test_snow", "test_street"]


def threshold_rows(doc):
    """The (SR, DA) points of the model's threshold rows, by SR."""
    return sorted({(s["SR"], s["DA"]) for s in model_rows(doc).values()})


def da_at(rows, sr):
    for (s0, d0), (s1, d1) in zip(rows, rows[1:]):
        if s0 <= sr <= s1:
            return max(d0, d1) if s1 == s0 else d0 + (d1 - d0) * (sr - s0) / (s1 - s0)
    return None


def main(runs):
    if not runs:
        sys.exit(__doc__)
    print("| set | shipped SR / DA | " + " | ".join(f"{r}: DA at that SR" for r in runs) + " |")
    print("|---" * (2 + len(runs)) + "|")
    for s in SETS:
        shipped = load(pathlib.Path(f"results/general/{s}/shipped/results.json"))
        if shipped is None:
            continue
        a = shipped["methods"][0]["groups"]["all"]
        cells = []
        for r in runs:
            doc = load(pathlib.Path(f"results/{r}/{s}/new/results.json"))
            v = da_at(threshold_rows(doc), a["SR"]) if doc else None
            cells.append("-" if v is None else f"{v:.3f}")
        print(f"| {s} | {a['SR']:.3f} / {a['DA']:.3f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(sys.argv[1:])
