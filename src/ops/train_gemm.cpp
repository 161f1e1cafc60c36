// The fused training passes' matrix products over fixed row tiles (train_gemm.hpp).
#include "ops/train_gemm.hpp"

#include <ATen/Parallel.h>
#include <cblas.h>

#include <vector>

namespace premamba::ops::train_gemm {

namespace {

constexpr int64_t kRowTile = 1024;     // rows of a product tile (mm)
constexpr int64_t kReduceTile = 4096;  // rows of a partial product (mm_tn)

/// b as cblas reads it: transposed or not, with its leading dimension (a contiguous copy when
/// neither of its strides is 1).
struct Operand {
  torch::Tensor t;
  CBLAS_TRANSPOSE trans;
  int64_t ld;
};
Operand operand(const torch::Tensor& b) {
  if (b.stride(1) == 1 && b.stride(0) >= std::max<int64_t>(1, b.size(1)))
    return {b, CblasNoTrans, b.stride(0)};
  if (b.stride(0) == 1 && b.stride(1) >= std::max<int64_t>(1, b.size(0)))
    return {b, CblasTrans, b.stride(1)};
  const torch::Tensor c = b.contiguous();
  return {c, CblasNoTrans, std::max<int64_t>(1, c.size(1))};
}

void check_rows(const torch::Tensor& t, const char* what) {
  TORCH_CHECK(
      t.dim() == 2 && t.scalar_type() == torch::kFloat32 && (t.size(1) <= 1 || t.stride(1) == 1),
      "train_gemm: ", what, " must be a float32 matrix with unit column stride, got ", t.sizes(),
      " strides ", t.strides());
}
/// An input as cblas reads its rows: itself when its columns are contiguous, else a copy.
torch::Tensor input_rows(const torch::Tensor& t, const char* what) {
  const torch::Tensor r = t.dim() == 2 && t.size(1) > 1 && t.stride(1) != 1 ? t.contiguous() : t;
  check_rows(r, what);
  return r;
}

}  // namespace

void mm_rows_into_f32(const torch::Tensor& out, const torch::Tensor& a_in, const torch::Tensor& b,
                      float beta) {
  const torch::Tensor a = input_rows(a_in, "a");
  check_rows(out, "out");
  TORCH_CHECK(b.dim() == 2 && b.scalar_type() == torch::kFloat32 && b.size(0) == a.size(1) &&
                  out.size(0) == a.size(0) && out.size(1) == b.size(1),
              "train_gemm: shapes ", a.sizes(), " x ", b.sizes(), " -> ", out.sizes());
  const int64_t m = a.size(0), K = a.size(1), N = b.size(1);
  if (m == 0 || N == 0) return;
  if (K == 0) {
    if (beta == 0.f) out.zero_();
    return;
  }
  const Operand ob = operand(b);
  const float* pa = a.data_ptr<float>();
  const float* pb = ob.t.data_ptr<float>();
  float* pc = out.data_ptr<float>();
  const int64_t lda = std::max<int64_t>(1, a.stride(0)), ldc = std::max<int64_t>(1, out.stride(0));
  const int64_t tiles = (m + kRowTile - 1) / kRowTile;
  // No exceptions inside: the BLAS call only. OpenBLAS runs single-threaded inside the region.
  at::parallel_for(0, tiles, 1, [&](int64_t t0, int64_t t1) {
    for (int64_t t = t0; t < t1; ++t) {
      const int64_t r0 = t * kRowTile, rows = std::min(kRowTile, m - r0);
      cblas_sgemm(CblasRowMajor, CblasNoTrans, ob.trans, int(rows), int(N), int(K), 1.f,
                  pa + r0 * lda, int(lda), pb, int(ob.ld), beta, pc + r0 * ldc, int(ldc));
    }
  });
}

torch::Tensor mm_tn_f32(const torch::Tensor& a_in, const torch::Tensor& b_in) {
  const torch::Tensor a = input_rows(a_in, "a"), b = input_rows(b_in, "b");
  TORCH_CHECK(a.size(0) == b.size(0), "train_gemm: a^T b needs equal rows, got ", a.sizes(),
              " and ", b.sizes());
  const int64_t n = a.size(0), M = a.size(1), N = b.size(1);
  torch::Tensor out = torch::zeros({M, N}, a.options());
  if (n == 0 || M == 0 || N == 0) return out;
  const int64_t tiles = (n + kReduceTile - 1) / kReduceTile;
  std::vector<float> part(size_t(tiles * M * N));  // [tiles, M, N]
  const float* pa = a.data_ptr<float>();
  const float* pb = b.data_ptr<float>();
  const int64_t lda = std::max<int64_t>(1, a.stride(0)), ldb = std::max<int64_t>(1, b.stride(0));
  at::parallel_for(0, tiles, 1, [&](int64_t t0, int64_t t1) {
    for (int64_t t = t0; t < t1; ++t) {
      const int64_t r0 = t * kReduceTile, rows = std::min(kReduceTile, n - r0);
      cblas_sgemm(CblasRowMajor, CblasTrans, CblasNoTrans, int(M), int(N), int(rows), 1.f,
                  pa + r0 * lda, int(lda), pb + r0 * ldb, int(ldb), 0.f, part.data() + t * M * N,
                  int(N));
    }
  });
  float* po = out.data_ptr<float>();
  for (int64_t t = 0; t < tiles; ++t)
    for (int64_t i = 0; i < M * N; ++i) po[i] += part[size_t(t * M * N + i)];
  return out;
}

}  // namespace premamba::ops::train_gemm
