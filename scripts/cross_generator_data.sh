#!/usr/bin/env bash
# The data of the cross-generator protocol (issue 33, docs/results.md "Cross-generator protocol"),
# into data/xgen. Two rain generators (docs/generators.md): physics (particles -> frames -> ESIM)
# and streak (event-space drop trajectories, every camera, rain and sensor property drawn per
# sequence). Sensors are split as in phase 3 (scripts/real_extra.sh):
#   training sensors:  dvxplorer_320x240, ncars_sample (ATIS), and data/real_extra's six
#                      (Prophesee VGA EVT3, two Gen3 EVT2, three DVS128 recordings);
#   held-out sensors:  evt3_1280x720 (Prophesee HD), evt3_pedestrians, atis_rotating (ATIS
#                      320x240); dvs128_building is a held-out recording of a training sensor.
# Sets:
#   train_streak*     streak rain over the training sensors and over procedural scenes (training);
#   val_streak        streak rain, new seed, training sensors (choices: threshold, filters);
#   test_streak_real  streak rain over the held-out sensors, the official test intensities;
#   test_streak_snow  streak snow over the held-out sensors;
#   test_physics_real physics rain over the held-out sensors (a generator the phase-3 models saw,
#                     on sensors they did not).
# Run from the repository root after scripts/setup.sh (and tools/fetch_real_extra.py for
# data/real_extra); JOBS=2 runs two simulations at once. Existing folders are kept.
set -euo pipefail
S=${PREMAMBA:-build/premamba}
D=${DATA:-data/xgen}
REAL=${REAL:-../shared/data/real}
JOBS=${JOBS:-2}
source "$(dirname "$0")/real_extra.sh"
TRAIN_RATES=1,10,25,40,60,100,175,200
TEST_RATES=5,20,50,80,125,150
for f in "${extra_train[@]}" "${extra_test[@]}"; do
  [ -f "$EXTRA/$f" ] || { echo "missing $EXTRA/$f (tools/fetch_real_extra.py)" >&2; exit 1; }
done
train_sensors=("$REAL/dvxplorer_320x240.aedat4" "$REAL/ncars_sample.dat" "${extra_train[@]/#/$EXTRA/}")
heldout_sensors=("$REAL/evt3_1280x720.raw" "$REAL/evt3_pedestrians.raw" "$EXTRA/atis_rotating.aedat4"
  "$EXTRA/dvs128_building.npy")
mkdir -p "$D"
source "$(dirname "$0")/sim_jobs.sh"
# Training (streak): every sequence draws its own camera, rain and sensor.
add train_streak_real --generator streak --background "${train_sensors[*]}" --seed 411 --rain $TRAIN_RATES
add train_streak_real_b --generator streak --background "${train_sensors[*]}" --seed 412 --rain 10,40,100,200
add train_streak_snow --generator streak --background "${train_sensors[*]}" --seed 413 --rain 10,60,175 --snow
add train_streak_drive --generator streak --scene drive --seed 414 --size 346x260 --duration 1.5 --rain $TRAIN_RATES
add train_streak_street --generator streak --scene street --seed 415 --size 346x260 --duration 1.5 --rain $TRAIN_RATES --shot-noise-hz 0.1
add train_streak_slide --generator streak --scene slide --seed 416 --size 640x480 --duration 1 --rain 10,40,100,175
# Validation and tests.
add val_streak --generator streak --background "${train_sensors[*]}" --seed 421 --rain 50 --duration 0.8
add test_streak_real --generator streak --background "${heldout_sensors[*]}" --seed 431 --rain $TEST_RATES
add test_streak_snow --generator streak --background "${heldout_sensors[*]}" --seed 432 --rain 5,20,50 --snow
add test_physics_real --background "${heldout_sensors[*]}" --seed 433 --rain $TEST_RATES

run_jobs
echo "data in $D"
