#!/usr/bin/env bash
# Sliding against strided and chunked context (issue 11, item 7): DA and cost of `derain` modes on
# simulated recordings of >= 30 windows at several intensities, for the shipped model and the
# official weights. Prints a markdown table (docs/results.md keeps the measured one).
#
#   bash scripts/context_mode_study.sh            # THREADS=2, STUDY_DIR=/tmp/premamba_context
#
# The recordings: `premamba simulate` drive and slide scenes, 346x260, 3.2 s (32 windows of
# 100 ms), 10 / 50 / 150 mm/h, labelled (membership rule), seed 11 (scenes the shipped model did
# not train on: its training used seeds 1-3). MODES (default "sliding chunked") may also name
# strideK: sliding mode with --stride K (one pass every K windows); "sliding" is --stride 1.
set -euo pipefail
cd "$(dirname "$0")/.."
T=${THREADS:-2}
D=${STUDY_DIR:-/tmp/premamba_context}
B=build/premamba
SCENES=${SCENES:-drive slide}
RAIN=${RAIN:-10,50,150}
MODELS=${MODELS:-models/premamba_sim.pth ../shared/weights/premamba_synthetic_official.pth}
MODES=${MODES:-sliding chunked}
for s in $SCENES; do
  [ -f "$D/$s/recordings/$(echo "$RAIN" | cut -d, -f1)mm.npz" ] || "$B" --threads "$T" simulate --out "$D/$s" --size 346x260 \
    --scene "$s" --rain "$RAIN" --duration 3.2 --recordings npz --seed 11 -q
done
echo "| model | scene | mm/h | mode | SR | NR | DA | wall s | events/s |"
echo "|---|---|---|---|---|---|---|---|---|"
for m in $MODELS; do
  for s in $SCENES; do
    IFS=, read -ra rs <<<"$RAIN"
    for r in "${rs[@]}"; do
      in="$D/$s/recordings/${r}mm.npz"
      for mode in $MODES; do
        log="$D/${s}_${r}_${mode}_$(basename "$m" .pth).log"
        start=$(date +%s.%N)
        case $mode in
          stride*) opts=(--mode sliding --stride "${mode#stride}") ;;  # stride2: --stride 2
          sliding) opts=(--mode sliding --stride 1) ;;  # the official evaluation
          *) opts=(--mode "$mode") ;;
        esac
        "$B" --threads "$T" derain "$in" "$D/out.raw" --model "$m" "${opts[@]}" >"$log" 2>&1
        end=$(date +%s.%N)
        events=$(sed -n 's/^\([0-9]*\) events in.*/\1/p' "$log")
        sed -n 's/.*SR \([0-9.]*\) .*NR \([0-9.]*\) .*DA \([0-9.]*\).*/\1 \2 \3/p' "$log" |
          awk -v m="$(basename "$m")" -v s="$s" -v r="$r" -v mode="$mode" -v t0="$start" \
            -v t1="$end" -v n="$events" '{
              printf "| %s | %s | %s | %s | %s | %s | %s | %.1f | %.0f |\n",
                     m, s, r, mode, $1, $2, $3, t1 - t0, n / (t1 - t0) }'
      done
    done
  done
done
