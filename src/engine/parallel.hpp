// The engine's one parallel loop, OpenMP without LibTorch: [begin, end) cut into at most
// omp_get_max_threads() contiguous ranges of at least `grain` items, one per thread, as
// at::parallel_for's OpenMP backend cuts it (LibTorch's set_num_threads sets the same OpenMP
// count). Inside a parallel region it runs serially (no nested regions). The bodies never throw.
#pragma once

#include <omp.h>

#include <algorithm>
#include <cstdint>

namespace premamba::engine {

template <class F>
void parallel_for(int64_t begin, int64_t end, int64_t grain, const F& f) {
  if (end <= begin) return;
  const int64_t n = end - begin;
  const int64_t most = omp_in_parallel() ? 1 : int64_t(omp_get_max_threads());
  const int64_t parts =
      std::max<int64_t>(1, std::min(most, (n + grain - 1) / std::max<int64_t>(grain, 1)));
  if (parts == 1) {
    f(begin, end);
    return;
  }
  const int64_t step = (n + parts - 1) / parts;
#pragma omp parallel num_threads(int(parts))
  {
    const int64_t b = begin + int64_t(omp_get_thread_num()) * step;
    const int64_t e = std::min(end, b + step);
    if (b < e) f(b, e);
  }
}

}  // namespace premamba::engine
