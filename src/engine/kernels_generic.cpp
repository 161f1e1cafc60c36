// The engine's kernels (kernels.inc) for generic: 4 floats per vector. Baseline x86-64 (SSE2) or
// any other target: the vector extension lowers to what the target has. No standard-library
// templates are instantiated in these files (see scratch() in kernels.inc).
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>

#include "common/fast_math.hpp"
#include "engine/kernels.hpp"

namespace premamba::engine {
namespace generic {
#define PM_W 4
#define PM_NAME "generic"
#include "engine/kernels.inc"
#undef PM_W
#undef PM_NAME
}  // namespace generic

const KernelTable kernels_generic = generic::table;

}  // namespace premamba::engine
