#!/usr/bin/env bash
# Training throughput of the two engines on the same data and config, alternated in one run
# (docs/benchmarks.md, "Training through the fused MS3M"). Prints a markdown table: network
# points/s of the epoch line of log.jsonl, the mean wall time per step of each phase (steps 2..,
# the first one warms up) and the peak RSS.
# Usage: bash scripts/bench_train_engines.sh [STEPS] [REPEATS]   (needs build/premamba)
# BASELINE=path/to/an/older/premamba adds its rows (engine "baseline", its default engine).
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${1:-8}
REPEATS=${2:-2}
DATA=${BENCH_DATA:-/tmp/premamba_bench_train_data}
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
if [ ! -d "$DATA" ]; then  # 32 windows of the drive scene, 20 and 80 mm/h
  build/premamba --threads 2 simulate --out "$DATA" --rain 20,80 --scene drive --duration 1.6 -q
fi
echo "| engine | threads | crop | network points/s | data / forward / backward / optimiser s per step | peak RSS MiB |"
echo "|---|---|---|---|---|---|"
for rep in $(seq "$REPEATS"); do
  for crop in 12000 24000; do
    for threads in 2 1; do
      for engine in ${BASELINE:+baseline} reference fast; do
        dir="$OUT/$engine-$threads-$crop-$rep"
        bin=build/premamba
        engine_flag=(--engine "$engine")
        if [ "$engine" = baseline ]; then bin=$BASELINE; engine_flag=(); fi
        "$bin" --threads "$threads" "${engine_flag[@]}" train --data "$DATA" --split all \
          --set batch_size=2 --set augment.point_max="$crop" --set max_steps="$STEPS" \
          --set epochs=1 --set eval_every=0 --seed 1 --out "$dir" -q >/dev/null
        /usr/bin/python3 - "$dir/log.jsonl" "$engine" "$threads" "$crop" <<'EOF'
import json, sys
steps, epoch = [], None
for line in open(sys.argv[1]):
    j = json.loads(line)
    if j["type"] == "step":
        steps.append(j)
    else:
        epoch = j
late = steps[1:] or steps
keys = ("t_data", "t_forward", "t_backward", "t_optim")
phase = " / ".join(f"{sum(s[k] for s in late) / len(late):.3f}" for k in keys) \
    if all(k in late[0] for k in keys) else "-"
print(f"| {sys.argv[2]} | {sys.argv[3]} | {sys.argv[4]} | {epoch['points_per_s']:,.0f} | {phase} "
      f"| {epoch['peak_rss_mib']:,.0f} |")
EOF
      done
    done
  done
done
