#!/usr/bin/env bash
# Evaluates a model against the shipped and official weights and the classic filters on the
# held-out sets of scripts/general_model_data.sh (issue 12), and the dry real recordings (SR only:
# share of a rain-free recording's events kept). Writes results/general/<set>/<model>/ (table.md,
# results.csv, results.json; the filters' ROC in the filters' run) and results/general/dry.md.
# Usage: MODEL=exp/general_model/model/model_best.pth bash scripts/general_model_eval.sh
# LIMIT=N scores at most N windows per intensity (evenly spaced) for a quick look at a run in
# progress (write it to another OUT: its figures are a sample, not the held-out sets).
set -euo pipefail
S=${PREMAMBA:-build/premamba}
D=${DATA:-data/general}
REAL=${REAL:-../shared/data/real}
R=${OUT:-results/general}
MODEL=${MODEL:-exp/general_model/model/model_best.pth}
THREADS=${THREADS:-2}
SETS=${SETS:-"test_drive test_slide test_street test_night test_fast test_snow test_real"}
THRESHOLD=${THRESHOLD:-0.5}
LIMIT=${LIMIT:-0}
ROC=${ROC:-1}  # 0: skip the filters' parameter sweeps (roc.png), the slow part of a quick look
roc=(); [ "$ROC" = 0 ] && roc=(--no-roc)
declare -A MODELS=([new]=$MODEL [shipped]=models/premamba_sim.pth
  [official]=../shared/weights/premamba_synthetic_official.pth)
mkdir -p "$R"
for set in $SETS; do
  for name in new shipped official; do
    out="$R/$set/$name"
    [ -f "$out/results.json" ] && continue
    methods=model
    [ "$name" = new ] && methods=all  # the filters once, beside the new model
    echo "eval $set $name"
    $S --threads "$THREADS" eval "$D/$set" --split all --methods "$methods" \
      --model "${MODELS[$name]}" --limit "$LIMIT" "${roc[@]}" --out "$out" -q
  done
done
# Dry recordings: nothing should be removed. SR = events kept / events.
count() { $S info "$1" | awk '/^events/ {print $2}'; }
{
  echo "| recording | events | new SR | shipped SR | official SR |"
  echo "|---|---|---|---|---|"
  for rec in dvxplorer_320x240.aedat4 evt3_1280x720.raw evt3_pedestrians.raw ncars_sample.dat; do
    n=$(count "$REAL/$rec")
    line="| $rec | $n"
    for name in new shipped official; do
      tmp=$(mktemp -d)
      $S --threads "$THREADS" derain "$REAL/$rec" "$tmp/kept.npz" --model "${MODELS[$name]}" \
        --threshold "$THRESHOLD" -q
      line="$line | $(awk -v k="$(count "$tmp/kept.npz")" -v n="$n" 'BEGIN {printf "%.4f", k / n}')"
      rm -rf "$tmp"
    done
    echo "$line |"
  done
} > "$R/dry.md.tmp"
mv "$R/dry.md.tmp" "$R/dry.md"
cat "$R/dry.md"
