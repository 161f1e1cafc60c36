// The engine's kernels (kernels.inc) for avx512: 16 floats per vector. Compiled with
// -mavx512f/dq/bw/vl (CMakeLists.txt); run only where the CPU reports them (isa.cpp).
#include <immintrin.h>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>

#include "common/fast_math.hpp"
#include "engine/kernels.hpp"

namespace premamba::engine {
namespace avx512 {
#define PM_W 16
#define PM_NAME "avx512"
#include "engine/kernels.inc"
#undef PM_W
#undef PM_NAME
}  // namespace avx512

const KernelTable kernels_avx512 = avx512::table;

}  // namespace premamba::engine
