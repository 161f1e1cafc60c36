#!/usr/bin/env bash
# Evaluates a model against the shipped and official weights and the classic filters on the
# held-out sets of scripts/general_model_data.sh (issue 12), and the dry real recordings (SR only:
# share of a rain-free recording's events kept). Writes results/general/<set>/<model>/ (table.md,
# results.csv, results.json; the filters' ROC in the filters' run) and results/general/dry.md.
# Usage: MODEL=exp/general_model_phase2/model/model_best.pth bash scripts/general_model_eval.sh
# LIMIT=N scores at most N windows per intensity (evenly spaced) for a quick look at a run in
# progress (write it to another OUT: its figures are a sample, not the held-out sets).
# First the new model's threshold is chosen on the validation sets, val_real among them
# (premamba calibrate, mean SR >= MIN_SR, and DRY_MIN_SR of each rain-free training recording
# kept; CALIBRATE=0 keeps the model as it is):
# $OUT/model_calibrated.pth, $OUT/threshold.md.
# The new model is scored at that threshold and at 0.1 ... 0.9 (its ROC curve); the last steps
# draw before/after pictures of a held-out real recording with simulated rain ($OUT/pictures)
# and write $OUT/summary.md (tools/general_model_summary.py: the comparison and the targets).
# FILTERS=DIR (an earlier run's OUT on the same data) scores a later model alone where DIR has
# the set: the filters, shipped and official results are taken from DIR (they do not depend on
# the new model).
set -euo pipefail
S=${PREMAMBA:-build/premamba}
D=${DATA:-data/general}
REAL=${REAL:-../shared/data/real}
R=${OUT:-results/general}
MODEL=${MODEL:-exp/general_model_phase2/model/model_best.pth}
THREADS=${THREADS:-2}
source "$(dirname "$0")/real_extra.sh"  # phase 3's recordings, when present
# An earlier run's results for the set and model (FILTERS=DIR), which this run then need not score.
in_filters() { [ -n "${FILTERS:-}" ] && [ -f "$FILTERS/$1/$2/results.json" ]; }
SETS=${SETS:-"test_drive test_slide test_street test_night test_fast test_snow test_real"}
[ -d "$D/test_real_extra" ] && [[ " $SETS " != *" test_real_extra "* ]] && SETS="$SETS test_real_extra"
LIMIT=${LIMIT:-0}
ROC=${ROC:-1}  # 0: skip the filters' parameter sweeps (roc.png), the slow part of a quick look
roc=(); [ "$ROC" = 0 ] && roc=(--no-roc)
declare -A MODELS=([new]=$MODEL [shipped]=models/premamba_sim.pth
  [official]=../shared/weights/premamba_synthetic_official.pth)
CALIBRATE=${CALIBRATE:-1}
MIN_SR=${MIN_SR:-0.95}
RULE=${RULE:-auto}  # calibrate --rule: fixed, adaptive (the threshold is the rule's floor) or auto
# The validation sets of the threshold: those of the phase-2 run (configs/general_model_phase2.json).
VAL=${VAL:-"val_drive val_street val_night val_real val_slide val_street_fast"}
val=()
for v in $VAL; do val+=("$D/$v"); done
# Dry validation: phase 3's training recordings without rain (never the held-out dry ones below);
# the threshold must keep DRY_MIN_SR of each one's events. DRY_VAL="" turns it off.
DRY_MIN_SR=${DRY_MIN_SR:-0.98}
if [ -z "${DRY_VAL+set}" ]; then
  DRY_VAL=""
  for rec in "${extra_train[@]}"; do [ -f "$EXTRA/$rec" ] && DRY_VAL="$DRY_VAL $EXTRA/$rec"; done
fi
dry_val=()
for rec in $DRY_VAL; do dry_val+=(--dry "$rec"); done
[ ${#dry_val[@]} -gt 0 ] && dry_val+=(--dry-min-sr "$DRY_MIN_SR")
mkdir -p "$R"
T=""
if [ "$CALIBRATE" = 1 ]; then
  cal="$R/model_calibrated.pth"
  [ -f "$cal" ] || $S --threads "$THREADS" calibrate "${val[@]}" --model "$MODEL" \
    --min-sr "$MIN_SR" --rule "$RULE" "${dry_val[@]}" --out "$cal" --table "$R/threshold.md" -q
  MODEL=$cal
  MODELS[new]=$cal
  T=$($S model-info --no-flops "$cal" | awk '/^threshold/ {print $2}')
  echo "calibrated threshold $T"
fi
# The new model: its own threshold first, then the ROC points.
new_thresholds=${T:-0.5}
for t in 0.1 0.2 0.3 0.4 0.5 0.6 0.7 0.8 0.9; do
  [ "$t" = "$T" ] || new_thresholds="$new_thresholds,$t"
done
for set in $SETS; do
  for name in new shipped official; do
    out="$R/$set/$name"
    [ -f "$out/results.json" ] && continue
    [ "$name" != new ] && in_filters "$set" "$name" && continue
    methods=model
    thresholds=()  # the shipped and official models: their own (0.5)
    if [ "$name" = new ]; then
      methods=all  # the filters once, beside the new model
      in_filters "$set" new && methods=model
      thresholds=(--threshold "$new_thresholds")
    fi
    echo "eval $set $name"
    $S --threads "$THREADS" eval "$D/$set" --split all --methods "$methods" \
      --model "${MODELS[$name]}" --limit "$LIMIT" "${roc[@]}" "${thresholds[@]}" --out "$out" -q
  done
done
# Dry recordings: nothing should be removed. SR = events kept / events.
count() { $S info "$1" | awk '/^events/ {print $2}'; }
{
  echo "| recording | events | new SR | shipped SR | official SR |"
  echo "|---|---|---|---|---|"
  dry=("$REAL"/{dvxplorer_320x240.aedat4,evt3_1280x720.raw,evt3_pedestrians.raw,ncars_sample.dat})
  for rec in "${extra_test[@]/#/$EXTRA/}"; do  # held out of phase 3
    [ -f "$rec" ] && dry+=("$rec")
  done
  for path in "${dry[@]}"; do
    rec=$(basename "$path")
    n=$(count "$path")
    line="| $rec | $n"
    for name in new shipped official; do
      tmp=$(mktemp -d)
      $S --threads "$THREADS" derain "$path" "$tmp/kept.npz" --model "${MODELS[$name]}" -q
      line="$line | $(awk -v k="$(count "$tmp/kept.npz")" -v n="$n" 'BEGIN {printf "%.4f", k / n}')"
      rm -rf "$tmp"
    done
    echo "$line |"
  done
} > "$R/dry.md.tmp"
mv "$R/dry.md.tmp" "$R/dry.md"
cat "$R/dry.md"
# Before / after: rain at 50 mm/h over a held-out real recording (evt3_1280x720, not a training
# background), derained by the new and the shipped models; input, kept and removed side by side.
pics="$R/pictures"
if [ ! -f "$pics/rainy_evt3_1280x720_shipped.png" ]; then
  mkdir -p "$pics"
  tmp=$(mktemp -d)
  $S --threads "$THREADS" simulate --background "$REAL/evt3_1280x720.raw" --rain 50 --seed 11 \
    --recordings npz --out "$tmp/sim" -q
  for name in new shipped; do
    PYTHONPATH=${PYTHONPATH:-build/python} /usr/bin/python3 examples/derain_recording.py \
      "$tmp/sim/recordings/50mm.npz" "$tmp/$name.npz" "$pics/rainy_evt3_1280x720_$name.png" \
      --model "${MODELS[$name]}"
  done
  rm -rf "$tmp"
fi
summary=(/usr/bin/python3 tools/general_model_summary.py "$R" --out "$R/summary.md")
[ -n "${FILTERS:-}" ] && summary+=(--filters "$FILTERS")
[ -n "$T" ] && summary+=(--threshold "$T")
summary+=(--limit "$LIMIT")
"${summary[@]}" || echo "the new model is not better on every held-out set (summary.md)"
