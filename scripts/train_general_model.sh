#!/usr/bin/env bash
# Trains (or continues training) the general default model of issue 12 with configs/$RUN.json
# (RUN: general_model_phase2 by default, the fine-tune with fast motion and the slide val set;
# general_model_phase3 adds rain over six more real recordings, see general_model_data.sh;
# general_model is phase 1): simulates the data sets that data/general lacks
# (scripts/general_model_data.sh), restores the run's last checkpoint from results/$RUN/ when
# exp/$RUN has none (a fresh machine), trains with --resume when a checkpoint exists, and copies
# the log, curves, config and checkpoints back into results/$RUN/ after every checkpoint, so that
# the next session can go on. Stop it any time (an epoch is 15-20 min on 2 cores; model_last.pth
# is also saved every 40 steps, checkpoint_steps, so a stop loses at most those 3 min: --resume
# continues inside the epoch).
# Edit this file only while no instance runs, or replace it (mv): bash reads a running script as
# it goes.
set -euo pipefail
S=${PREMAMBA:-build/premamba}
THREADS=${PREMAMBA_THREADS:-2}
RUN=${RUN:-general_model_phase2}
EXP=exp/$RUN
KEEP=results/$RUN
bash scripts/general_model_data.sh  # simulates only the sets that are missing
mkdir -p "$EXP/model" "$KEEP"
if [ ! -f "$EXP/model/model_last.pth" ] && [ -f "$KEEP/model_last.pth" ]; then
  cp "$KEEP/model_last.pth" "$EXP/model/model_last.pth"
  [ -f "$KEEP/model_best.pth" ] && cp "$KEEP/model_best.pth" "$EXP/model/model_best.pth"
  cp "$KEEP/log.jsonl" "$EXP/log.jsonl"
fi
resume=()
[ -f "$EXP/model/model_last.pth" ] && resume=(--resume)
keep() {
  for f in log.jsonl curves.png config.json; do [ -f "$EXP/$f" ] && cp "$EXP/$f" "$KEEP/$f"; done
  for f in model_last.pth model_best.pth; do
    [ -f "$EXP/model/$f" ] && cp "$EXP/model/$f" "$KEEP/$f"
  done
  return 0
}
$S --threads "$THREADS" train --config "configs/$RUN.json" "${resume[@]}" &
pid=$!
# On a signal: stop the trainer, keep what it saved and exit (the script does not linger: the
# sleep below is waited for in the background, so the trap runs at once).
stop() {
  kill "$pid" 2>/dev/null
  wait "$pid" || true
  keep
  exit 143
}
trap stop INT TERM
last=""
while kill -0 $pid 2>/dev/null; do
  sleep 30 &
  wait $! || true
  now=$(stat -c %Y "$EXP/model/model_last.pth" 2>/dev/null || true)
  if [ "$now" != "$last" ]; then
    keep
    last=$now
  fi
done
wait $pid
keep
echo "run in $EXP, kept in $KEEP"
