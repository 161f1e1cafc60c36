#!/usr/bin/env python3
"""The held-out comparison of issue 12 from the files scripts/general_model_eval.sh writes.

For every held-out set in RESULTS/<set>/{new,shipped,official}/results.json (and the filters'
roc.json beside the new model's) it prints one markdown row: the new model at its calibrated
threshold (and at 0.5 where that was scored too), the shipped and the official models, the best
classic filter at its default parameters (per-sample means, as the table) and over its ROC sweep
(pooled DA, the best parameter picked on the set itself), the new model's pooled DA at its
threshold (from the same roc.json), its margins like for like (per-sample means against the
filters' defaults, pooled against the sweeps), and whether the new model beats the shipped one.
Then the issue's targets, each with the figure it is judged on, and the dry recordings
(RESULTS/dry.md). Standard library only.

--filters DIR takes the filters' rows and sweeps, and the shipped and official models' results,
from DIR/<set>/ where RESULTS/<set>/ lacks them: the filters do not depend on the model, so a
later model is scored alone (`eval --methods model`) on the same sets.

Usage: tools/general_model_summary.py RESULTS [--filters DIR] [--out FILE]
"""
import argparse
import json
import pathlib
import sys

PROCEDURAL = ("test_drive", "test_slide", "test_street", "test_night", "test_fast")
REAL = ("test_real", "test_real_extra")


def load(path):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None


def model_rows(doc):
    """The model's rows of a results.json: {threshold: scores of the group 'all'}."""
    return {m["threshold"]: m["groups"]["all"] for m in doc["methods"] if "threshold" in m}


def calibrated(doc, threshold):
    """The scores at `threshold`, else the one model row (a single, unnamed threshold)."""
    rows = model_rows(doc)
    if threshold is not None:
        for t, s in rows.items():
            if abs(t - threshold) < 1e-9:
                return t, s
    if len(rows) == 1:
        return next(iter(rows.items()))
    raise SystemExit(f"no model row at threshold {threshold} among {sorted(rows)}")


def point_da(p):
    """Pooled DA of one ROC point of roc.json."""
    return (1 - p["removed_background"] + p["removed_rain"]) / 2


def best_filter(doc, roc):
    """(name, DA) of the best filter at its defaults, and (name, param, DA) over the sweeps."""
    default = max(((m["method"], m["groups"]["all"]["DA"]) for m in doc["methods"]
                   if "threshold" not in m), key=lambda x: x[1], default=(None, float("nan")))
    swept = (None, None, float("nan"))
    for name, points in (roc or {}).items():
        if name == "model":
            continue
        for p in points:
            da = point_da(p)
            if not da <= swept[2]:
                param = next(k for k in p if k not in ("removed_background", "removed_rain"))
                swept = (name, f"{param}={p[param]:g}", da)
    return default, swept


def pooled_da(roc, threshold):
    """The new model's pooled DA at the threshold, from its point in roc.json (None without)."""
    for p in (roc or {}).get("model", []):
        if abs(p["threshold"] - threshold) < 1e-9:
            return point_da(p)
    return None


def with_filters(new, roc, base):
    """The new model's results.json and roc.json completed by the filters' of `base` (the
    same set's <set>/new/ of another run) where the new ones have none."""
    if base is None:
        return new, roc
    has_filters = any("threshold" not in m for m in new["methods"])
    if not has_filters:
        base_doc = load(base / "results.json")
        if base_doc:
            new = dict(new, methods=new["methods"] +
                       [m for m in base_doc["methods"] if "threshold" not in m])
    base_roc = load(base / "roc.json") or {}
    roc = dict(roc or {})
    for name, points in base_roc.items():
        if name != "model":
            roc.setdefault(name, points)
    return new, roc


def fmt(s):
    return f"{s['SR']:.3f} / {s['NR']:.3f} / {s['DA']:.3f}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=pathlib.Path)
    ap.add_argument("--threshold", type=float, help="the new model's calibrated threshold")
    ap.add_argument("--filters", type=pathlib.Path,
                    help="results root supplying the filters, shipped and official results")
    ap.add_argument("--limit", type=int, default=0,
                    help="the windows per intensity each set was scored on (eval --limit; 0: all)")
    ap.add_argument("--out", type=pathlib.Path)
    a = ap.parse_args()
    sets = sorted(p.name for p in a.results.iterdir() if (p / "new" / "results.json").is_file())
    if not sets:
        raise SystemExit(f"{a.results}: no <set>/new/results.json")
    lines = [
        "| held-out set | new @T SR / NR / DA | new @0.5 DA | shipped SR / NR / DA | "
        "official SR / NR / DA | best filter DA (default) | best filter DA (swept, pooled) | "
        "new pooled DA @T | new - best filter (default; swept) | new beats shipped |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    verdict = {}
    for name in sets:
        new = load(a.results / name / "new" / "results.json")
        t, s_new = calibrated(new, a.threshold)
        at_half = model_rows(new).get(0.5)
        other = [a.results / name] + ([a.filters / name] if a.filters else [])
        shipped = next(filter(None, (load(d / "shipped" / "results.json") for d in other)), None)
        official = next(filter(None, (load(d / "official" / "results.json") for d in other)), None)
        s_ship = calibrated(shipped, None)[1] if shipped else None
        s_off = calibrated(official, None)[1] if official else None
        roc = load(a.results / name / "new" / "roc.json")
        new, roc = with_filters(new, roc, a.filters / name / "new" if a.filters else None)
        (fd_name, fd), (fs_name, fs_param, fs) = best_filter(new, roc)
        pooled = pooled_da(roc, t)
        # Like for like: per-sample means against the defaults, pooled against the sweeps.
        margins = [s_new["DA"] - fd]
        if fs == fs and pooled is not None:
            margins.append(pooled - fs)
        margin = min(margins)
        beats = s_ship is not None and s_new["DA"] > s_ship["DA"]
        verdict[name] = (s_new, margin, beats)
        rule = next((m.get("threshold_rule") for m in new["methods"]
                     if "threshold" in m and abs(m["threshold"] - t) < 1e-9), None)
        at_t = f"T = {t:g}" + (", adaptive" if rule == "adaptive" else "")
        half = f"{at_half['DA']:.3f}" if at_half else "-"
        swept = f"{fs:.3f} ({fs_name} {fs_param})" if fs_name else "-"
        pooled_txt = f"{pooled:.3f}" if pooled is not None else "-"
        margin_txt = "; ".join(f"{m:+.3f}" for m in margins)
        lines.append(
            f"| {name} | {fmt(s_new)} ({at_t}) | {half} | "
            f"{fmt(s_ship) if s_ship else '-'} | {fmt(s_off) if s_off else '-'} | "
            f"{fd:.3f} ({fd_name}) | {swept} | {pooled_txt} | {margin_txt} | "
            f"{'yes' if beats else 'NO'} |")
    out = lines + ["", "Targets (issue 12):", ""]
    if a.limit > 0:
        # A subset's mean can clear a target that the whole set misses (test_real_extra: 0.861
        # on 60 windows, 0.842 on all 132; docs/results.md).
        out += [f"(Scored on at most {a.limit} windows per intensity: confirm a target met here "
                "with LIMIT=0.)", ""]
    for name in sets:
        s_new, margin, _ = verdict[name]
        n = f" on {s_new['samples']} windows" if "samples" in s_new else ""
        if name in REAL:
            ok = s_new["DA"] >= 0.85 and s_new["SR"] >= 0.95
            out.append(f"- {name}: DA >= 0.85 with SR >= 0.95: DA {s_new['DA']:.3f}, SR "
                       f"{s_new['SR']:.3f}{n}: {'met' if ok else 'NOT met'}")
        elif name in PROCEDURAL:
            ok = s_new["DA"] >= 0.90
            out.append(f"- {name}: DA >= 0.90: {s_new['DA']:.3f}{n}: "
                       f"{'met' if ok else 'NOT met'}")
        out.append(f"- {name}: >= 0.2 DA over the best filter (the smaller margin): {margin:+.3f}: "
                   f"{'met' if margin >= 0.2 else 'NOT met'}")
    ship = all(b for _, _, b in verdict.values())
    out += ["", f"Better than the shipped model on every held-out set: {'yes' if ship else 'NO'} "
            f"({sum(b for _, _, b in verdict.values())} of {len(verdict)})"]
    dry = a.results / "dry.md"
    if dry.is_file():
        out += ["", "Dry recordings (SR = events kept / events; target SR >= 0.98):", "",
                dry.read_text().rstrip()]
    text = "\n".join(out) + "\n"
    sys.stdout.write(text)
    if a.out:
        tmp = a.out.with_suffix(a.out.suffix + ".tmp")
        tmp.write_text(text)
        tmp.replace(a.out)
    return 0 if ship else 3


if __name__ == "__main__":
    sys.exit(main())
