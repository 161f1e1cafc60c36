#!/usr/bin/env bash
# Coverage-guided fuzzing of every binary reader with libFuzzer + ASan + UBSan (clang 14 from
# Debian: clang-14, libfuzzer-14-dev, installed by scripts/setup.sh).
#   bash scripts/fuzz.sh [SECONDS_PER_TARGET=60] [FORMATS...]
# Seeds come from our own writers and ../shared/data/real (build/fuzz/fuzz_<fmt> --write-seeds).
# A crash leaves crash-* files in fuzz/out-<fmt>/ and makes the script exit non-zero.
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_PER_TARGET=${1:-60}
shift || true
FORMATS=("$@")
[ ${#FORMATS[@]} -eq 0 ] && FORMATS=(npy npz text evt2 evt3 dat aedat4)

cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build build --target $(printf 'fuzz_%s ' "${FORMATS[@]}") >/dev/null
SAN="-fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer"
cmake -S . -B build-fuzz -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DCMAKE_C_COMPILER=clang-14 -DCMAKE_CXX_COMPILER=clang++-14 \
  -DCMAKE_C_FLAGS="$SAN" -DCMAKE_CXX_FLAGS="$SAN" \
  -DPREMAMBA_FUZZ=ON -DPREMAMBA_BUILD_TESTS=OFF -DPREMAMBA_BUILD_BENCH=OFF >/dev/null
cmake --build build-fuzz --target $(printf 'fuzz_%s ' "${FORMATS[@]}")

status=0
for f in "${FORMATS[@]}"; do
  corpus="fuzz/corpus-$f"
  mkdir -p "$corpus" "fuzz/out-$f"
  build/fuzz/fuzz_"$f" --write-seeds "$corpus" >/dev/null
  echo "== fuzz_$f for ${SECONDS_PER_TARGET}s"
  if ! build-fuzz/fuzz/fuzz_"$f" "$corpus" -max_total_time="$SECONDS_PER_TARGET" -max_len=1048576 \
        -rss_limit_mb=4096 -artifact_prefix="fuzz/out-$f/" -print_final_stats=1 2>"fuzz/out-$f/log.txt"; then
    echo "fuzz_$f: FAILED (see fuzz/out-$f/)"
    status=1
  else
    grep -E "stat::number_of_executed_units|cov:" "fuzz/out-$f/log.txt" | tail -2
  fi
done
exit $status
