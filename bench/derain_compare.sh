#!/usr/bin/env bash
# Before / after table of `premamba derain`: the reference engine (the LibTorch modules: the code
# path main ran before the fast engine) against the fast engine, same binary, same run, same
# inputs, side by side. Prints one markdown row per (input, mode, engine): wall time, events/s,
# the speed-up over the reference, peak RSS.
#
#   bash bench/derain_compare.sh [THREADS] [CASES]
#
# THREADS defaults to 2. CASES (comma-separated, default davis346,hd) picks the inputs, made once
# under $BENCH_DIR (default /tmp/premamba_bench) by `premamba simulate` (labelled, so derain also
# prints SR / NR / DA):
#   davis346  346x260 drive scene, 50 mm/h, 0.6 s (a DAVIS346-sized stream)
#   hd        1280x720 drive scene, 50 mm/h, 0.4 s (>= 2 M events)
#   long      346x260 drive scene, 50 mm/h, 3.2 s (cost against length)
# MODES (environment, default "chunked sliding stride2": sliding is the official --stride 1,
# strideK is sliding with --stride K, derain's default being stride2) and ENGINES (default
# "reference fast") narrow the runs. BEFORE=/path/to/an/older/premamba adds a first row per mode, "before": that binary
# with --engine reference (e.g. a build of an older commit), the speed-ups are relative to it.
set -euo pipefail
cd "$(dirname "$0")/.."
T=${1:-2}
CASES=${2:-davis346,hd}
D=${BENCH_DIR:-/tmp/premamba_bench}
B=build/premamba
MODES=${MODES:-chunked sliding stride2}
ENGINES=${ENGINES:-reference fast}
[ -n "${BEFORE:-}" ] && ENGINES="before $ENGINES"
mkdir -p "$D"

make_case() {  # name size duration
  local f="$D/$1/recordings/50mm.raw"
  if [ ! -f "$f" ]; then
    "$B" --threads "$T" simulate --out "$D/$1" --size "$2" --scene drive --rain 50 \
      --duration "$3" --recordings raw --seed 3 -q >&2
  fi
  echo "$f"
}

echo "| input | events | mode | engine | wall s | events/s | speed-up | peak RSS MiB | DA |"
echo "|---|---|---|---|---|---|---|---|---|"
IFS=, read -ra cases <<<"$CASES"
for c in "${cases[@]}"; do
  case $c in
    davis346) in=$(make_case davis346 346x260 0.6) ;;
    hd) in=$(make_case hd 1280x720 0.4) ;;
    long) in=$(make_case long 346x260 3.2) ;;
    *) echo "unknown case $c" >&2; exit 2 ;;
  esac
  events=$("$B" info --json "$in" | sed -n 's/.*"events": *\([0-9]*\).*/\1/p' | head -1)
  for mode in $MODES; do
    ref_wall=""
    for engine in $ENGINES; do
      log="$D/run_${c}_${mode}_${engine}.log"
      bin=$B eng=$engine
      [ "$engine" = before ] && bin=$BEFORE eng=reference
      # sliding is the official --stride 1 (older builds without --stride: their only sliding);
      # strideK is sliding with --stride K (the default is stride2), which older builds lack.
      case $mode in
        sliding) opts=(--mode sliding); [ "$engine" = before ] || opts+=(--stride 1) ;;
        stride*) [ "$engine" = before ] && continue; opts=(--mode sliding --stride "${mode#stride}") ;;
        *) opts=(--mode "$mode") ;;
      esac
      /usr/bin/time -f "TIME %e %M" "$bin" --threads "$T" --engine "$eng" derain "$in" \
        "$D/out.raw" "${opts[@]}" >"$log" 2>&1
      wall=$(sed -n 's/^TIME \([0-9.]*\) .*/\1/p' "$log")
      rss=$(sed -n 's/^TIME [0-9.]* \([0-9]*\)/\1/p' "$log")
      da=$(sed -n 's/.*DA \([0-9.]*\).*/\1/p' "$log" | head -1)
      [ -z "$ref_wall" ] && ref_wall=$wall
      awk -v c="$c" -v n="$events" -v m="$mode" -v e="$engine" -v w="$wall" -v r="$ref_wall" \
        -v rss="$rss" -v da="$da" 'BEGIN {
          printf "| %s | %d | %s | %s | %.2f | %.0f | %.1fx | %.0f | %s |\n",
                 c, n, m, e, w, n / w, r / w, rss / 1024, da }'
    done
  done
done
