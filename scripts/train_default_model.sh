#!/usr/bin/env bash
# Reproduces the shipped default model models/premamba_sim.pth: simulates the training,
# validation and held-out test data with `premamba simulate` (346x260, membership labels), trains
# with configs/default_model.json and copies the best checkpoint. About 1 h 15 min on 2 cores.
# Run from the repository root after scripts/setup.sh; data goes to data/sim, the run to
# exp/default_model.
set -euo pipefail
S=build/premamba
D=data/sim
mkdir -p "$D"
for sc in drive:11 slide:12 fast:13; do  # training scenes and seeds
  name=${sc%%:*}; seed=${sc##*:}
  [ -d "$D/train_$name" ] || $S simulate -o "$D/train_$name" --scene "$name" --seed "$seed" \
    --size 346x260 --duration 2 --rain 1,10,25,40,60,100,175,200 -q
done
[ -d "$D/val_drive" ] || $S simulate -o "$D/val_drive" --scene drive --seed 21 --size 346x260 \
  --duration 1 --rain 50 -q
for sc in drive:31 slide:32; do  # held out: other seeds, test intensities
  name=${sc%%:*}; seed=${sc##*:}
  [ -d "$D/test_$name" ] || $S simulate -o "$D/test_$name" --scene "$name" --seed "$seed" \
    --size 346x260 --duration 1 --rain 5,20,50,80,125,150 -q
done
$S --threads "${PREMAMBA_THREADS:-2}" train --config configs/default_model.json
mkdir -p models
cp exp/default_model/model/model_best.pth models/premamba_sim.pth
echo "models/premamba_sim.pth written"
