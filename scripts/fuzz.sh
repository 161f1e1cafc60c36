#!/usr/bin/env bash
# Coverage-guided fuzzing of every binary reader with libFuzzer + ASan + UBSan (clang 14 from
# Debian: clang-14, libfuzzer-14-dev, installed by scripts/setup.sh). Only the I/O library is
# built, sanitized, into build-fuzz (-DPREMAMBA_IO_ONLY=ON: no LibTorch), so that a fresh build
# takes minutes; CI runs it for a few seconds per target (.ci/run).
#   bash scripts/fuzz.sh [SECONDS_PER_TARGET=60] [FORMATS...]
# Seeds come from our own writers and ../shared/data/real (build/fuzz/fuzz_<fmt> --write-seeds,
# from the normal build; with no normal build the sanitized targets start from an empty corpus).
# A crash, a sanitizer report or an exception other than our error types leaves crash-* files in
# fuzz/out-<fmt>/ and makes the script exit non-zero.
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_PER_TARGET=${1:-60}
shift || true
FORMATS=("$@")
[ ${#FORMATS[@]} -eq 0 ] && FORMATS=(npy npz text evt2 evt3 dat aedat4 hdf5)
targets=$(printf 'fuzz_%s ' "${FORMATS[@]}")

[ -d build ] && cmake --build build --target $targets >/dev/null
SAN="-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer"
cmake -S . -B build-fuzz -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DCMAKE_C_COMPILER=clang-14 -DCMAKE_CXX_COMPILER=clang++-14 \
  -DCMAKE_C_FLAGS="$SAN" -DCMAKE_CXX_FLAGS="$SAN" \
  -DPREMAMBA_FUZZ=ON -DPREMAMBA_IO_ONLY=ON >/dev/null
cmake --build build-fuzz --target $targets

status=0
for f in "${FORMATS[@]}"; do
  corpus="fuzz/corpus-$f"
  mkdir -p "$corpus" "fuzz/out-$f"
  [ -x "build/fuzz/fuzz_$f" ] && build/fuzz/fuzz_"$f" --write-seeds "$corpus" >/dev/null
  echo "== fuzz_$f for ${SECONDS_PER_TARGET}s"
  asan=""
  extra=()
  if [ "$f" = hdf5 ]; then
    # libhdf5 (not ours, not sanitized) asks malloc for sizes read from a corrupt file and turns
    # the NULL it gets into an error, as it does without ASan; let malloc fail the same way here
    # (our own readers never allocate from sizes in a file: the other targets keep the limit).
    asan="allocator_may_return_null=1"
    extra=(-malloc_limit_mb=100000000)
  fi
  if ! ASAN_OPTIONS=$asan UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
      LSAN_OPTIONS=suppressions=fuzz/lsan.supp \
      build-fuzz/fuzz/fuzz_"$f" "$corpus" -max_total_time="$SECONDS_PER_TARGET" \
        -max_len=1048576 -rss_limit_mb=4096 "${extra[@]}" -artifact_prefix="fuzz/out-$f/" \
        -print_final_stats=1 2>"fuzz/out-$f/log.txt"; then
    echo "fuzz_$f: FAILED (see fuzz/out-$f/)"
    tail -40 "fuzz/out-$f/log.txt"
    status=1
  else
    grep -E "stat::number_of_executed_units" "fuzz/out-$f/log.txt" | tail -1
  fi
done
exit $status
