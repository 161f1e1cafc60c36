#!/usr/bin/env bash
# The share of each rain-free recording's events a model keeps at fixed thresholds (issue 33's
# dry rows): the recordings of scripts/cross_generator_eval.sh, one derain per (threshold,
# recording), printed as "threshold recording kept events share".
# Usage: MODEL=path/to/model.pth [THRESHOLDS="0.8 0.9"] bash scripts/dry_kept.sh
set -euo pipefail
S=${PREMAMBA:-build/premamba}
REAL=${REAL:-../shared/data/real}
THREADS=${THREADS:-2}
MODEL=${MODEL:?set MODEL to the checkpoint}
source "$(dirname "$0")/real_extra.sh"
dry=("$REAL"/{dvxplorer_320x240.aedat4,evt3_1280x720.raw,evt3_pedestrians.raw,ncars_sample.dat})
dry+=("${extra_train[@]/#/$EXTRA/}" "${extra_test[@]/#/$EXTRA/}")
count() { $S info "$1" | awk '/^events/ {print $2}'; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for t in ${THRESHOLDS:-0.8 0.9}; do
  for path in "${dry[@]}"; do
    $S --threads "$THREADS" derain "$path" "$tmp/kept.npz" --model "$MODEL" --threshold "$t" \
      --threshold-rule fixed -q
    n=$(count "$path")
    k=$(count "$tmp/kept.npz")
    awk -v t="$t" -v r="$(basename "$path")" -v k="$k" -v n="$n" \
      'BEGIN {printf "%s %s %d %d %.4f\n", t, r, k, n, k / n}'
  done
done
