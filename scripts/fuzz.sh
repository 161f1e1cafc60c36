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

# The innermost frame of a stack in a sanitizer report, skipping the sanitizer runtime's own: its
# functions, and the C library calls it intercepts (strdup, memcpy, malloc, ...), which are frames
# of the fuzz executable without a source line (our own code has one).
innermost_frame() {
  grep -E '^ *#[0-9]+ ' | grep -vE ' in (__interceptor_|__asan|__sanitizer|__ubsan|__lsan)' |
    grep -vE '\(/[^ ]*/fuzz_[a-z0-9]+\+0x[0-9a-f]+\)' | head -1
}
# True when the crash of report $1 is libhdf5's own: it happens inside libhdf5, and the memory
# involved (if the report names an allocation) was allocated by libhdf5 for itself, not handed
# over by a filter of ours (Blosc) or allocated by our reader.
is_libhdf5_crash() {
  local alloc
  [[ "$(sed -n '/^==[0-9]*==ERROR/,/^$/p' "$1" | innermost_frame)" == *libhdf5* ]] || return 1
  alloc=$(sed -n '/allocated by/,/^$/p' "$1")
  [ -z "$alloc" ] && return 0
  [[ "$(innermost_frame <<<"$alloc")" == *libhdf5* ]] && ! grep -qi blosc <<<"$alloc"
}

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
  # A crash whose innermost frame is inside libhdf5 itself is a defect of Debian's libhdf5
  # 1.10.8 in decoding a corrupt file's metadata (a division by a zero chunk dimension, say),
  # before any caller can look at what it decoded: it is listed (fuzz/out-hdf5/upstream/) and
  # fuzzing goes on for the rest of the time. Any other crash, report, leak, hang or
  # out-of-memory fails. (A crash in libhdf5 caused by what a filter of ours returned would show
  # the filter's frames or its ASan allocation site in the report, read below.)
  deadline=$((SECONDS + SECONDS_PER_TARGET))
  upstream=0
  while :; do
    left=$((deadline - SECONDS))
    [ "$left" -lt 1 ] && left=1
    log="fuzz/out-$f/log.txt"
    if ASAN_OPTIONS=$asan UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
        LSAN_OPTIONS=suppressions=fuzz/lsan.supp \
        build-fuzz/fuzz/fuzz_"$f" "$corpus" -max_total_time="$left" \
          -max_len=1048576 -rss_limit_mb=4096 "${extra[@]}" -artifact_prefix="fuzz/out-$f/" \
          -print_final_stats=1 2>"$log"; then
      grep -E "stat::number_of_executed_units" "$log" | tail -1
      break
    fi
    crash=$(grep -oE "Test unit written to [^ ]+" "$log" | tail -1 | cut -d' ' -f5)
    if [ "$f" = hdf5 ] && [ -n "$crash" ] && [[ "$(basename "$crash")" == crash-* ]] &&
        is_libhdf5_crash "$log" && [ "$upstream" -lt 20 ]; then
      upstream=$((upstream + 1))
      mkdir -p "fuzz/out-$f/upstream"
      mv "$crash" "fuzz/out-$f/upstream/"
      cp "$log" "fuzz/out-$f/upstream/$(basename "$crash").log"
      # A corpus file that crashes (a seed, or one kept from an older libhdf5) would crash again.
      for c in "$corpus"/*; do
        if cmp -s "$c" "fuzz/out-$f/upstream/$(basename "$crash")"; then rm -f "$c"; fi
      done
      echo "   libhdf5's own crash ($(grep -m1 -oE 'AddressSanitizer: [A-Za-z-]+' "$log")) at" \
        "$(sed -n '/^==[0-9]*==ERROR/,/^$/p' "$log" | innermost_frame |
          sed -E 's/^ *#[0-9]+ 0x[0-9a-f]+ +//; s/ \(BuildId.*//')," \
        "listed in fuzz/out-$f/upstream/"
      [ "$SECONDS" -ge "$deadline" ] && break
      continue
    fi
    echo "fuzz_$f: FAILED (see fuzz/out-$f/)"
    grep -E '^==[0-9]+==ERROR|^SUMMARY|^ *#[0-9]+ |allocated by|freed by|located' "$log" | head -60
    tail -8 "$log"
    status=1
    break
  done
done
exit $status
