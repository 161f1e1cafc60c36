#!/usr/bin/env bash
# Install everything premamba needs to build and test on Debian 12, then configure and build.
# Idempotent: safe to run again; apt only installs what is missing, cmake only rebuilds what changed.
# Usage: sudo bash scripts/setup.sh [--no-build]
set -euo pipefail
cd "$(dirname "$0")/.."

PACKAGES=(
  build-essential cmake ninja-build pkg-config git
  libtorch-dev libopenblas0-openmp          # tensors + fast BLAS (without openmp BLAS matmul is ~30x slower)
  libblas-dev                                # cblas.h / libblas.so (the training products call cblas_sgemm)
  libgloo-dev                                # c10d Gloo headers (data-parallel training)
  libcli11-dev libfmt-dev nlohmann-json3-dev # CLI, formatting, JSON
  zlib1g-dev libdeflate-dev                  # .npz (deflate; libdeflate reads 2-3x faster)
  liblz4-dev libzstd-dev libflatbuffers-dev flatbuffers-compiler # AEDAT 4.0
  libhdf5-dev hdf5-filter-plugin hdf5-filter-plugin-blosc-serial libblosc-dev # DSEC HDF5 (+ Blosc, the codec DSEC files use)
  libpng-dev                                 # pictures
  libgtest-dev libgmock-dev libbenchmark-dev # tests and benchmarks
  clang-14 libfuzzer-14-dev                  # fuzz targets (scripts/fuzz.sh)
  python3-dev python3-numpy pybind11-dev python3-pybind11 python3-pytest # `import premamba`
)

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

[ "${1:-}" = "--no-build" ] && exit 0
cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release
cmake --build build -j"$(nproc)"

# `import premamba` for Debian's python3: a path file in its site-packages pointing at the
# package the build assembled (build/python/premamba); rebuilding updates it in place.
PY=/usr/bin/python3
site=$("$PY" -c 'import sysconfig; print(sysconfig.get_path("purelib"))')
mkdir -p "$site"
echo "$PWD/build/python" > "$site/premamba.pth"
