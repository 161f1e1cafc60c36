// The engine's kernels (kernels.inc) for avx2: 8 floats per vector. Compiled with -mavx2 -mfma
// (CMakeLists.txt); run only where the CPU reports both (isa.cpp).
#include <immintrin.h>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>

#include "common/fast_math.hpp"
#include "engine/kernels.hpp"

namespace premamba::engine {
namespace avx2 {
#define PM_W 8
#define PM_NAME "avx2"
#include "engine/kernels.inc"
#undef PM_W
#undef PM_NAME
}  // namespace avx2

const KernelTable kernels_avx2 = avx2::table;

}  // namespace premamba::engine
