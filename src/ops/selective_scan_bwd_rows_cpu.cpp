// selective_scan_bwd_rows_with: the scan's backward over the fused MS3M's point-major rows (the
// definition is selective_scan_bwd_ref; the kernel is engine::KernelTable::scan_bwd_rows).
//
// Tasks are (channel vector, sequence) pairs, the channel vector outermost so that the two
// halves of a step's tasks hold every sequence (sequences differ in length). Each task writes
// its own [len, 32] dB | dC rows and [16, W] dA sums; these are added afterwards in task order
// (dB, dC over the channel vectors, in parallel over rows; dA, dD, dbias over the sequences),
// so the result does not depend on the thread count.
#include <ATen/Parallel.h>

#include <algorithm>
#include <memory>
#include <vector>

#include "engine/kernels.hpp"
#include "ops/with_kernels.hpp"

namespace premamba::ops {

void selective_scan_bwd_rows_with(const engine::KernelTable& kt, const engine::ScanBwdRows& rows,
                                  const int64_t* batch_begin, int64_t B, int64_t Di, float* dBC,
                                  int64_t ld_bc, double* dA, double* dD, double* dbias,
                                  const float* ckpt, const int64_t* ckpt_begin) {
  using engine::kScanStates;
  const int64_t W = kt.width, NS = kScanStates;
  TORCH_CHECK(Di % W == 0, "selective_scan_bwd_rows: channels ", Di,
              " must be a multiple of the vector width ", W);
  const int64_t vecs = Di / W, tasks = vecs * B, n = batch_begin[B] - batch_begin[0];
  int64_t longest = 0;
  for (int64_t b = 0; b < B; ++b) longest = std::max(longest, batch_begin[b + 1] - batch_begin[b]);
  // Task i = (vector i / B, sequence i % B); its dB | dC rows start at row offset of the
  // sequence in the vector's [n, 32] slab.
  // [vecs, n, 32], every element written by its task (no zero fill: 12 MB at 24 K rows)
  const std::unique_ptr<float[]> part(new float[size_t(vecs * n * 2 * NS)]);
  std::vector<double> pA(size_t(tasks * NS * W)), pD(size_t(tasks * W)), pbias(size_t(tasks * W));
  const int64_t first = batch_begin[0];
  // No exceptions inside: plain arithmetic on preallocated buffers.
  at::parallel_for(0, tasks, 1, [&](int64_t begin, int64_t end) {
    std::vector<float> work(size_t(engine::scan_bwd_rows_work(longest, W)));
    for (int64_t i = begin; i < end; ++i) {
      const int64_t v = i / B, b = i % B, lo = batch_begin[b], hi = batch_begin[b + 1];
      engine::ScanBwdRowsTask t;
      t.dBC = part.get() + (v * n + (lo - first)) * 2 * NS;
      t.dA = pA.data() + i * NS * W;
      t.dD = pD.data() + i * W;
      t.dbias = pbias.data() + i * W;
      t.work = work.data();
      if (ckpt) {
        t.ckpt = ckpt + ckpt_begin[b] * NS * Di + v * W;
        t.ld_ckpt = Di;
      }
      if (hi > lo)
        kt.scan_bwd_rows(rows, lo, hi, v * W, t);
      else {
        std::fill(t.dA, t.dA + NS * W, 0.0);
        std::fill(t.dD, t.dD + W, 0.0);
        std::fill(t.dbias, t.dbias + W, 0.0);
      }
    }
  });
  at::parallel_for(0, n, 256, [&](int64_t j0, int64_t j1) {
    for (int64_t j = j0; j < j1; ++j)
      for (int64_t k = 0; k < 2 * NS; ++k) {
        float acc = 0.f;
        for (int64_t v = 0; v < vecs; ++v) acc += part[size_t((v * n + j) * 2 * NS + k)];
        dBC[(first + j) * ld_bc + k] = acc;
      }
  });
  std::fill(dA, dA + Di * NS, 0.0);
  std::fill(dD, dD + Di, 0.0);
  std::fill(dbias, dbias + Di, 0.0);
  for (int64_t b = 0; b < B; ++b)
    for (int64_t v = 0; v < vecs; ++v) {
      const int64_t i = v * B + b;
      for (int64_t l = 0; l < W; ++l) {
        const int64_t d = v * W + l;
        for (int64_t q = 0; q < NS; ++q) dA[d * NS + q] += pA[size_t((i * NS + q) * W + l)];
        dD[d] += pD[size_t(i * W + l)];
        dbias[d] += pbias[size_t(i * W + l)];
      }
    }
}

}  // namespace premamba::ops
