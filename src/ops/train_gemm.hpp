// Matrix products of the fused training passes (mssm_train_cpu.cpp, mlp_train_cpu.cpp), split
// over fixed tiles of rows in at::parallel_for with OpenBLAS single-threaded inside each tile:
// on these thin shapes (K, N of 16-512 against 10^4-10^5 rows) OpenBLAS's own threads were
// slower at two threads than at one (docs/benchmarks.md, "Training through the fused MS3M").
// The tile bounds depend on the shapes only, so results do not depend on the thread count.
// float32 runs cblas_sgemm; float64 (the gradient checks) LibTorch's mm. Internal.
#pragma once

#include <torch/torch.h>

namespace premamba::ops::train_gemm {

/// out [m, N] = beta out + a [m, K] b [K, N]: a and out with unit column stride, b any strides
/// (a weight's transpose is read in place). float32.
void mm_rows_into_f32(const torch::Tensor& out, const torch::Tensor& a, const torch::Tensor& b,
                      float beta);
/// a^T b for a [n, M], b [n, N] (unit column strides): per fixed tile of rows a partial
/// product, the partials added in tile order. float32, [M, N].
torch::Tensor mm_tn_f32(const torch::Tensor& a, const torch::Tensor& b);

/// a b (+ bias [N] on every row, when defined), [m, N].
inline torch::Tensor mm(const torch::Tensor& a, const torch::Tensor& b,
                        const torch::Tensor& bias = {}) {
  if (a.scalar_type() != torch::kFloat32)
    return bias.defined() ? torch::addmm(bias, a, b) : torch::mm(a, b);
  torch::Tensor out = bias.defined() ? bias.expand({a.size(0), b.size(1)}).contiguous()
                                     : torch::empty({a.size(0), b.size(1)}, a.options());
  mm_rows_into_f32(out, a, b, bias.defined() ? 1.f : 0.f);
  return out;
}
/// out = beta out + a b (out a view with unit column stride; beta 0 or 1).
inline void mm_into(const torch::Tensor& out, const torch::Tensor& a, const torch::Tensor& b,
                    float beta) {
  if (a.scalar_type() != torch::kFloat32) {
    if (beta == 0.f)
      out.copy_(torch::mm(a, b));
    else
      out.add_(torch::mm(a, b));
    return;
  }
  mm_rows_into_f32(out, a, b, beta);
}
/// a^T b, [M, N].
inline torch::Tensor mm_tn(const torch::Tensor& a, const torch::Tensor& b) {
  if (a.scalar_type() != torch::kFloat32) return a.t().mm(b);
  return mm_tn_f32(a, b);
}

}  // namespace premamba::ops::train_gemm
