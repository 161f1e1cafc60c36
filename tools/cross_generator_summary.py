#!/usr/bin/env python3
"""The cross-generator matrix of scripts/cross_generator_eval.sh as markdown (stdout).

  tools/cross_generator_summary.py RESULTS_DIR [--min-sr 0.95]

RESULTS_DIR holds <set>/<model>/results.json (premamba eval, the model at its own threshold
first, then 0.1 ... 0.9), <set>/filters/roc.json (every classic filter's parameter sweep) and
dry.json ("recording|model": [kept, events]). val_streak is the validation set: the model's
second threshold and the filters' parameters are chosen on it (the best DA with SR >= min-sr,
else the best DA), then read off the test sets. Model figures are the official ones (SR, NR, DA
per window, averaged); the filters' sweep is pooled over the set's events (the only form the
sweep is kept in), so the filter rows are pooled and the model's pooled DA is given beside them.
"""
import argparse
import json
import os
import sys

VAL = "val_streak"
TESTS = ["test_streak_real", "test_streak_snow", "test_physics_real"]
SHIP_DRY = ["dvxplorer_320x240.aedat4", "evt3_1280x720.raw", "evt3_pedestrians.raw",
            "ncars_sample.dat", "dvs128_building.npy", "atis_rotating.aedat4"]


def load(path):
    with open(path) as f:
        return json.load(f)


def model_rows(results_dir, set_name, model):
    path = os.path.join(results_dir, set_name, model, "results.json")
    if not os.path.exists(path):
        return None
    out = []
    for m in load(path)["methods"]:
        a = m["groups"]["all"]
        out.append({"threshold": m.get("threshold"), "SR": a["SR"], "NR": a["NR"], "DA": a["DA"],
                    "pooled_DA": a.get("pooled_DA")})
    return out


def choose(points, min_sr, sr_key="SR", da_key="DA"):
    ok = [p for p in points if p[sr_key] >= min_sr]
    return max(ok or points, key=lambda p: p[da_key])


def filter_points(results_dir, set_name):
    path = os.path.join(results_dir, set_name, "filters", "roc.json")
    if not os.path.exists(path):
        return {}
    out = {}
    for name, pts in load(path).items():
        if name == "model":
            continue
        rows = []
        for p in pts:
            sr, nr = 1 - p["removed_background"], p["removed_rain"]
            params = {k: v for k, v in p.items() if k not in ("removed_background", "removed_rain")}
            rows.append({"params": params, "SR": sr, "NR": nr, "DA": (sr + nr) / 2})
        out[name] = rows
    return out


def fmt(p):
    return f"{p['SR']:.3f} / {p['NR']:.3f} / {p['DA']:.3f}" if p else "-"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("results")
    ap.add_argument("--min-sr", type=float, default=0.95)
    a = ap.parse_args()
    R = a.results
    models = sorted({m for s in [VAL] + TESTS if os.path.isdir(os.path.join(R, s))
                     for m in os.listdir(os.path.join(R, s)) if m != "filters"})
    tests = [t for t in TESTS if os.path.isdir(os.path.join(R, t))]
    print("## Cross-generator matrix (SR / NR / DA, official per-window figures)\n")
    print(f"Validation set: {VAL} (streak rain over the training sensors). Test sets: "
          "streak rain and snow over held-out sensors (a generator family no phase-3 model was "
          "trained on), physics rain over the same held-out sensors.\n")
    print("| model | threshold | " + " | ".join(tests) + " | mean DA |")
    print("|---|---|" + "---|" * len(tests) + "---|")
    summary = {}
    for m in models:
        val = model_rows(R, VAL, m)
        rows = {t: model_rows(R, t, m) for t in tests}
        if not val or not all(rows.values()):
            continue
        own = val[0]["threshold"]
        chosen = choose(val, a.min_sr)["threshold"]
        for label, t in (("own", own), ("val-chosen", chosen)):
            cells, das = [], []
            for test in tests:
                p = next(r for r in rows[test] if r["threshold"] == t)
                cells.append(fmt(p))
                das.append(p["DA"])
            mean = sum(das) / len(das)
            summary.setdefault(m, {})[label] = (t, mean, das)
            print(f"| {m} | {t} ({label}) | " + " | ".join(cells) + f" | {mean:.3f} |")
    # Filters.
    val_f = filter_points(R, VAL)
    if val_f:
        print("\n## Classic filters (pooled SR / NR / DA)\n")
        print("Parameters chosen on val_streak (best pooled DA with SR >= "
              f"{a.min_sr}); the last rows sweep each test set itself (an upper bound, not a "
              "result).\n")
        print("| filter | parameters (from val_streak) | " + " | ".join(tests) + " |")
        print("|---|---|" + "---|" * len(tests))
        best = {t: None for t in tests}
        for name, pts in sorted(val_f.items()):
            c = choose(pts, a.min_sr)
            cells = []
            for t in tests:
                tp = filter_points(R, t).get(name, [])
                q = next((p for p in tp if p["params"] == c["params"]), None)
                cells.append(fmt(q))
                if q and (best[t] is None or q["DA"] > best[t][1]["DA"]):
                    best[t] = (name, q)
            params = ", ".join(f"{k}={v:g}" for k, v in c["params"].items())
            print(f"| {name} | {params} | " + " | ".join(cells) + " |")
        upper = []
        for t in tests:
            pts = [(n, p) for n, ps in filter_points(R, t).items() for p in ps]
            n, p = max(pts, key=lambda x: x[1]["DA"]) if pts else ("-", None)
            upper.append(f"{n}: {fmt(p)}")
        print("| best filter swept on the test set itself (upper bound) | | " + " | ".join(upper) +
              " |")
        print("\n| model (val-chosen threshold) | " +
              " | ".join(f"{t}: pooled DA, margin over the best val-chosen filter" for t in tests) +
              " |")
        print("|---|" + "---|" * len(tests))
        for m in models:
            if m not in summary:
                continue
            t_chosen = summary[m]["val-chosen"][0]
            cells = []
            for t in tests:
                p = next(r for r in model_rows(R, t, m) if r["threshold"] == t_chosen)
                b = best[t]
                margin = p["pooled_DA"] - b[1]["DA"] if b else float("nan")
                cells.append(f"{p['pooled_DA']:.3f}, {margin:+.3f} ({b[0] if b else '-'})")
            print(f"| {m} | " + " | ".join(cells) + " |")
    # Dry recordings and the ship rule.
    dry_path = os.path.join(R, "dry.json")
    if os.path.exists(dry_path):
        dry = load(dry_path)
        recs = sorted({k.split("|")[0] for k in dry})
        dms = sorted({k.split("|")[1] for k in dry})
        print("\n## Dry real recordings: share of events kept (at each model's own threshold)\n")
        print("| recording | " + " | ".join(dms) + " |")
        print("|---|" + "---|" * len(dms))
        worst = {m: 1.0 for m in dms}
        for r in recs:
            cells = []
            for m in dms:
                k, n = dry[f"{r}|{m}"]
                sr = k / n
                cells.append(f"{sr:.4f}")
                if r in SHIP_DRY:
                    worst[m] = min(worst[m], sr)
            tag = " (ship rule)" if r in SHIP_DRY else " (training recording)"
            print(f"| {r}{tag} | " + " | ".join(cells) + " |")
        print("\n## Ship rule\n")
        print("(a) counts the recordings marked (ship rule); (b) here is the mean over this "
              "matrix's test sets only: the full held-out list of issue 33 also has the test "
              "sets of scripts/general_model_data.sh. A model that deletes a training recording "
              "(rain-free too) is not shipped either (docs/results.md).\n")
        shipped_mean = summary.get("shipped", {}).get("val-chosen", (None, None))[1]
        for m in dms:
            a_ok = worst[m] >= 0.98
            mean = summary.get(m, {}).get("val-chosen", (None, None))[1]
            b_ok = mean is not None and shipped_mean is not None and mean > shipped_mean
            print(f"- {m}: (a) lowest dry SR {worst[m]:.4f} {'meets' if a_ok else 'misses'} 0.98; "
                  f"(b) mean held-out DA {mean if mean is None else round(mean, 3)} against the "
                  f"shipped model's {shipped_mean if shipped_mean is None else round(shipped_mean, 3)}"
                  f": {'beats' if b_ok else 'does not beat'} it")
    return 0


if __name__ == "__main__":
    sys.exit(main())
