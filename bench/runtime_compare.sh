#!/usr/bin/env bash
# Before / after table of the LibTorch-free runtime (issue 34): a baseline binary (a build of an
# older commit, one program that loads LibTorch for every command) against build/premamba (which
# links no LibTorch), alternated in one run on the same inputs. Prints markdown rows: median wall
# time of the start-up commands, then derain's wall time, events/s and peak RSS per input and mode.
#
#   BASELINE=/path/to/old/premamba bash bench/runtime_compare.sh [THREADS] [REPEATS]
#
# Inputs (made once under $BENCH_DIR, default /tmp/premamba_bench, by `premamba simulate`):
# `long` 346x260 drive scene, 50 mm/h, 6.4 s; `hd` 1280x720, 0.4 s; and a 1,000-event text file
# cut from the shipped sample. CASES (default long,hd) and MODES (default "chunked sliding")
# narrow the derain runs.
set -euo pipefail
cd "$(dirname "$0")/.."
T=${1:-2}
R=${2:-5}
NEW=build/premamba
OLD=${BASELINE:?set BASELINE to the binary to compare with}
D=${BENCH_DIR:-/tmp/premamba_bench}
CASES=${CASES:-long,hd}
MODES=${MODES:-chunked sliding}
mkdir -p "$D"

make_case() {  # name size duration
  local f="$D/$1/recordings/50mm.raw"
  if [ ! -f "$f" ]; then
    "$NEW" --threads "$T" simulate --out "$D/$1" --size "$2" --scene drive --rain 50 \
      --duration "$3" --recordings raw --seed 3 -q >&2
  fi
  echo "$f"
}
small="$D/small_1000.txt"
if [ ! -f "$small" ]; then
  "$NEW" convert samples/rainy_street.raw "$D/sample.txt" >/dev/null
  head -n 1000 "$D/sample.txt" >"$small"
fi

wall() {  # prints the wall seconds of one run of "$@" (output discarded)
  local s e
  s=$(date +%s.%N)
  "$@" >/dev/null 2>&1
  e=$(date +%s.%N)
  echo "$e - $s" | bc
}
median() { sort -g | awk '{a[NR]=$1} END {print a[int((NR + 1) / 2)]}'; }

echo "| command | baseline ms | runtime ms | ratio |"
echo "|---|---|---|---|"
startup() {  # label args...
  local label=$1
  shift
  local o n
  o=$(for _ in $(seq "$R"); do wall "$OLD" "$@"; wall "$NEW" "$@" >/dev/null; done | median)
  n=$(for _ in $(seq "$R"); do wall "$NEW" "$@"; done | median)
  awk -v l="$label" -v o="$o" -v n="$n" \
    'BEGIN {printf "| %s | %.0f | %.0f | %.1fx |\n", l, o * 1000, n * 1000, o / n}'
}
startup "--version" --version
startup "info (5,000-event EVT3)" info ../shared/data/real/evt3_pedestrians.raw
startup "derain (1,000 events, text)" --threads "$T" derain "$small" "$D/small_out.txt"

echo
echo "| input | events | mode | binary | wall s | events/s | speed-up | peak RSS MiB |"
echo "|---|---|---|---|---|---|---|---|"
IFS=, read -ra cases <<<"$CASES"
for c in "${cases[@]}"; do
  case $c in
    long) in=$(make_case long6 346x260 6.4) ;;
    hd) in=$(make_case hd 1280x720 0.4) ;;
    *) echo "unknown case $c" >&2; exit 2 ;;
  esac
  events=$("$NEW" info --json "$in" | sed -n 's/.*"events": *\([0-9]*\).*/\1/p' | head -1)
  for mode in $MODES; do
    base=""
    for which in baseline runtime; do
      bin=$NEW
      [ $which = baseline ] && bin=$OLD
      log="$D/rt_${c}_${mode}_${which}.log"
      /usr/bin/time -f "%e %M" -o "$log.time" "$bin" --threads "$T" derain "$in" "$D/out_$which.raw" \
        --mode "$mode" -q >"$log" 2>&1
      read -r s kb <"$log.time"
      [ -z "$base" ] && base=$s
      awk -v c="$c" -v e="$events" -v m="$mode" -v w="$which" -v s="$s" -v kb="$kb" -v b="$base" \
        'BEGIN {printf "| %s | %d | %s | %s | %.2f | %.0f | %.2fx | %.0f |\n", c, e, m, w, s, e / s, b / s, kb / 1024}'
    done
    if cmp -s "$D/out_baseline.raw" "$D/out_runtime.raw"; then same=identical; else same=differ; fi
    echo "<!-- $c $mode outputs: $same -->"
  done
done
