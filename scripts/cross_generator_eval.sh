#!/usr/bin/env bash
# The cross-generator matrix (issue 33): models and classic filters on the sets of
# scripts/cross_generator_data.sh, then the dry recordings, then results/xgen/summary.md
# (tools/cross_generator_summary.py).
# Every model is scored at its own shipped threshold and at 0.1 ... 0.9, so the summary can also
# take the threshold chosen on val_streak (best DA with SR >= MIN_SR). The filters are swept once per
# set (roc.json); the summary takes their parameters from val_streak's sweep, and gives the best
# point of each test set's own sweep as an upper bound, named so.
# Usage: [NEW=path/to/model.pth] [LIMIT=N] bash scripts/cross_generator_eval.sh
set -euo pipefail
S=${PREMAMBA:-build/premamba}
D=${DATA:-data/xgen}
REAL=${REAL:-../shared/data/real}
R=${OUT:-results/xgen}
THREADS=${THREADS:-2}
LIMIT=${LIMIT:-4}
source "$(dirname "$0")/real_extra.sh"
# The default before issue 33 (git history; it is not kept as a file).
PREVIOUS=${PREVIOUS:-$D/previous_default.pth}
[ -f "$PREVIOUS" ] || git show 74ea0a5:models/premamba_sim.pth > "$PREVIOUS"
declare -A MODELS=([shipped]=models/premamba_sim.pth [previous]=$PREVIOUS
  [official]=../shared/weights/premamba_synthetic_official.pth)
[ -n "${NEW:-}" ] && MODELS[new]=$NEW
SETS=${SETS:-"val_streak test_streak_real test_streak_snow test_physics_real"}
mkdir -p "$R"
for set in $SETS; do
  for name in "${!MODELS[@]}"; do
    out="$R/$set/$name"
    [ -f "$out/results.json" ] && continue
    model=${MODELS[$name]}
    own=$($S model-info --no-flops "$model" | awk '/^threshold/ && $2 ~ /^[0-9.]+$/ {print $2}')
    thresholds=${own:-0.5}
    for t in 0.1 0.2 0.3 0.4 0.5 0.6 0.7 0.8 0.9; do
      [ "$t" = "${own:-0.5}" ] || thresholds="$thresholds,$t"
    done
    echo "eval $set $name (threshold ${own:-0.5})"
    $S --threads "$THREADS" eval "$D/$set" --split all --methods model --model "$model" \
      --threshold "$thresholds" --limit "$LIMIT" --no-roc --out "$out" -q
  done
  out="$R/$set/filters"
  if [ ! -f "$out/roc.json" ]; then
    echo "eval $set filters"
    $S --threads "$THREADS" eval "$D/$set" --split all --methods filters --limit "$LIMIT" \
      --out "$out" -q
  fi
done
# Dry recordings: the share of a rain-free recording's events each model keeps.
count() { $S info "$1" | awk '/^events/ {print $2}'; }
dry=("$REAL"/{dvxplorer_320x240.aedat4,evt3_1280x720.raw,evt3_pedestrians.raw,ncars_sample.dat})
dry+=("${extra_train[@]/#/$EXTRA/}" "${extra_test[@]/#/$EXTRA/}")
# One file per (model, recording), $R/dry/<model>/<recording>: "kept events"; dry.json from them.
for path in "${dry[@]}"; do
  rec=$(basename "$path")
  n=""  # the recording's events, counted once when some model needs them
  for name in "${!MODELS[@]}"; do
    f="$R/dry/$name/$rec"
    [ -f "$f" ] && continue
    [ -n "$n" ] || n=$(count "$path")
    mkdir -p "$R/dry/$name"
    tmp=$(mktemp -d)
    $S --threads "$THREADS" derain "$path" "$tmp/kept.npz" --model "${MODELS[$name]}" -q
    echo "$(count "$tmp/kept.npz") $n" > "$f.tmp"
    mv "$f.tmp" "$f"
    rm -rf "$tmp"
  done
done
/usr/bin/python3 - "$R" <<'PY'
import json, os, sys
root = os.path.join(sys.argv[1], "dry")
out = {}
for name in sorted(os.listdir(root)):
    for rec in sorted(os.listdir(os.path.join(root, name))):
        kept, events = open(os.path.join(root, name, rec)).read().split()
        out[f"{rec}|{name}"] = [int(kept), int(events)]
json.dump(out, open(os.path.join(sys.argv[1], "dry.json"), "w"), indent=1)
PY
/usr/bin/python3 tools/cross_generator_summary.py "$R" > "$R/summary.md.tmp"
mv "$R/summary.md.tmp" "$R/summary.md"
cat "$R/summary.md"
