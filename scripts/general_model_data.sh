#!/usr/bin/env bash
# Simulates the data of the general default model (issue 12) into data/general: training,
# validation and held-out test sets. Training: drive / slide / street / night scenes at sensor
# sizes 240x180 .. 1280x720, shake, wind, drop sizes, snow, both label rules, and rain over the
# real recordings dvxplorer_320x240.aedat4 and ncars_sample.dat, and (phase 2) sped-up scenes.
# Held out (never trained on): new seeds of every scene, the fast scene, snow at new seeds, and
# rain over the real recordings evt3_1280x720.raw and evt3_pedestrians.raw. Run from the repository root after
# scripts/setup.sh; JOBS=2 runs two simulations at once. Existing folders are kept.
set -euo pipefail
S=${PREMAMBA:-build/premamba}
D=${DATA:-data/general}
REAL=${REAL:-../shared/data/real}
JOBS=${JOBS:-2}
TRAIN_RATES=1,10,25,40,60,100,175,200  # the official training intensities
TEST_RATES=5,20,50,80,125,150          # the official test / validation ones and more
mkdir -p "$D"

source "$(dirname "$0")/sim_jobs.sh"

# Training (name, then options).
add train_drive --scene drive --seed 101 --size 346x260 --duration 1.5 --rain $TRAIN_RATES
add train_slide --scene slide --seed 102 --size 346x260 --duration 1.5 --rain $TRAIN_RATES
add train_street --scene street --seed 104 --size 346x260 --duration 1.5 --rain $TRAIN_RATES --shot-noise-hz 0.1
add train_night --scene night --seed 105 --size 346x260 --duration 1.5 --rain $TRAIN_RATES --shot-noise-hz 0.5
add train_drive_vga --scene drive --seed 106 --size 640x480 --duration 1 --rain $TRAIN_RATES --shake 2 --wind 3
add train_street_snow --scene street --seed 107 --size 240x180 --duration 1.5 --rain 1,10,25,40 --snow
add train_slide_hd --scene slide --seed 108 --size 1280x720 --duration 0.5 --rain 10,60,175 --drop-size 0.5,8
add train_slide_shake --scene slide --seed 110 --size 320x240 --duration 1.5 --rain $TRAIN_RATES --shake 1.5 --wind -4
add train_drive_composite --scene drive --seed 109 --size 346x260 --duration 1 --rain 10,40,100,200 --labels composite --shot-noise-hz 0.2
add train_real --background "$REAL/dvxplorer_320x240.aedat4" "$REAL/ncars_sample.dat" --seed 111 --rain $TRAIN_RATES
add train_real_snow --background "$REAL/dvxplorer_320x240.aedat4" --seed 112 --rain 10,60,175 --snow --background-level 0.4
# Phase 2 (configs/general_model_phase2.json): fast motion, played with --speed. The phase-1 model
# called half of the held-out fast scene's background rain: large objects crossing at 500-1500
# px/s, which no training scene had. These are other generators sped up (cars and pedestrians at
# race speeds, a panning rail, fast driving with shake); the fast scene itself stays unseen.
add train_street_fast --scene street --seed 121 --size 346x260 --duration 1.5 --rain $TRAIN_RATES --speed 6 --shot-noise-hz 0.1
add train_slide_fast --scene slide --seed 122 --size 346x260 --duration 1.5 --rain $TRAIN_RATES --speed 8
add train_drive_fast --scene drive --seed 123 --size 346x260 --duration 1 --rain $TRAIN_RATES --speed 2 --shake 3
add train_street_fast_vga --scene street --seed 124 --size 640x480 --duration 1 --rain 10,40,100,175 --speed 10 --wind 2
# Phase 3 (configs/general_model_phase3.json): rain over eight more real recordings (five sensors),
# when they are in $EXTRA (scripts/real_extra.sh). The two held out (test_real_extra: a DVS128
# and an ATIS) come from sensors no training recording comes from.
source "$(dirname "$0")/real_extra.sh"
have_extra=1
for f in "${extra_train[@]}" "${extra_test[@]}"; do [ -f "$EXTRA/$f" ] || have_extra=0; done
if [ "$have_extra" = 1 ]; then
  add train_real_extra --background "${extra_train[@]/#/$EXTRA/}" --seed 131 --rain $TRAIN_RATES
  add train_real_extra_snow --background "$EXTRA/prophesee_vga_person_evt3.raw" \
    "$EXTRA/dvs128_stripes.npy" --seed 132 --rain 10,60,175 --snow --background-level 0.4
  add test_real_extra --background "${extra_test[@]/#/$EXTRA/}" --seed 308 --rain $TEST_RATES
  # Phase 3b: rain at a new seed over the first 0.8 s of the training recordings, for the
  # checkpoint and threshold choices on the sensors of phase 3 (as val_real is for phase 1's).
  add val_real_extra --background "${extra_train[@]/#/$EXTRA/}" --seed 209 --rain 50 --duration 0.8
else
  echo "note: $EXTRA lacks the phase-3 recordings; train_real_extra and test_real_extra skipped" >&2
fi
# Validation (checkpoint choice, threshold).
add val_drive --scene drive --seed 201 --size 346x260 --duration 0.8 --rain 50
add val_street --scene street --seed 202 --size 346x260 --duration 0.8 --rain 50
add val_night --scene night --seed 203 --size 346x260 --duration 0.8 --rain 50 --shot-noise-hz 0.5
# Phase 2 adds a slide scene (it wants a lower threshold than the others) and fast motion.
add val_slide --scene slide --seed 205 --size 346x260 --duration 0.8 --rain 50
add val_street_fast --scene street --seed 206 --size 346x260 --duration 0.8 --rain 50 --speed 6
# Real sensor backgrounds for the threshold and the checkpoint choice (a val root of the trainer
# from epoch 20, and of premamba calibrate in general_model_eval.sh): rain at a new seed over the
# training recordings, the only real ones not held out for the tests. Not an unseen background: it
# brings real noise and geometry into the choices, which the procedural val sets alone pull too
# low for real recordings.
add val_real --background "$REAL/dvxplorer_320x240.aedat4" "$REAL/ncars_sample.dat" --seed 204 --rain 50
# Held-out tests.
add test_drive --scene drive --seed 301 --size 346x260 --duration 1 --rain $TEST_RATES
add test_slide --scene slide --seed 302 --size 346x260 --duration 1 --rain $TEST_RATES
add test_street --scene street --seed 303 --size 346x260 --duration 1 --rain $TEST_RATES --shot-noise-hz 0.1
add test_night --scene night --seed 304 --size 346x260 --duration 1 --rain $TEST_RATES --shot-noise-hz 0.5
add test_fast --scene fast --seed 305 --size 346x260 --duration 1 --rain $TEST_RATES
add test_snow --scene slide --seed 306 --size 346x260 --duration 1 --rain 5,20,50 --snow
add test_real --background "$REAL/evt3_1280x720.raw" "$REAL/evt3_pedestrians.raw" --seed 307 --rain $TEST_RATES

run_jobs
echo "data in $D"
