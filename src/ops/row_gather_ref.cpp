// gather_rows / scatter_rows, the definitions in plain loops, and the index check.
#include <vector>

#include "premamba/ops/row_gather.hpp"

namespace premamba::ops {

void check_row_index(const char* op, const torch::Tensor& x, const torch::Tensor& index,
                     int64_t range) {
  TORCH_CHECK(x.defined() && x.dim() == 2, op, ": x must be [n, C], got ",
              x.defined() ? x.sizes() : c10::IntArrayRef{});
  TORCH_CHECK(x.scalar_type() == torch::kFloat32 || x.scalar_type() == torch::kFloat64, op,
              ": x must be float32 or float64, got ", x.scalar_type());
  TORCH_CHECK(index.defined() && index.dim() == 1 && index.scalar_type() == torch::kInt64, op,
              ": index must be a 1-d int64 tensor, got ",
              index.defined() ? index.sizes() : c10::IntArrayRef{}, " ",
              index.defined() ? toString(index.scalar_type()) : "undefined");
  TORCH_CHECK(x.device().is_cpu() && index.device().is_cpu(), op, ": CPU tensors only");
  TORCH_CHECK(range >= 0, op, ": row count must be >= 0, got ", range);
  const torch::Tensor ic = index.contiguous();
  const int64_t* pi = ic.data_ptr<int64_t>();
  std::vector<int64_t> seen(size_t(range), -1);  // entry that took the row
  for (int64_t k = 0; k < ic.size(0); ++k) {
    TORCH_CHECK(pi[k] >= 0 && pi[k] < range, op, ": index[", k, "] = ", pi[k], " is outside [0, ",
                range, ")");
    TORCH_CHECK(seen[size_t(pi[k])] < 0, op, ": index[", k, "] = ", pi[k], " repeats index[",
                seen[size_t(pi[k])], "] (the index must be injective)");
    seen[size_t(pi[k])] = k;
  }
}

torch::Tensor gather_rows_ref(const torch::Tensor& x, const torch::Tensor& index) {
  check_row_index("gather_rows_ref", x, index, x.size(0));
  const torch::Tensor xc = x.detach().contiguous(), ic = index.contiguous();
  const int64_t m = ic.size(0), C = xc.size(1);
  torch::Tensor out = torch::empty({m, C}, xc.options());  // [m, C]
  const int64_t* pi = ic.data_ptr<int64_t>();
  AT_DISPATCH_FLOATING_TYPES(xc.scalar_type(), "gather_rows_ref", [&] {
    const scalar_t* px = xc.data_ptr<scalar_t>();
    scalar_t* po = out.data_ptr<scalar_t>();
    for (int64_t j = 0; j < m; ++j)
      for (int64_t c = 0; c < C; ++c) po[j * C + c] = px[pi[j] * C + c];
  });
  return out;
}

torch::Tensor scatter_rows_ref(const torch::Tensor& x, const torch::Tensor& index, int64_t rows) {
  check_row_index("scatter_rows_ref", x, index, rows);
  TORCH_CHECK(index.size(0) == x.size(0), "scatter_rows_ref: index ", index.sizes(),
              " must have one entry per row of x ", x.sizes());
  const torch::Tensor xc = x.detach().contiguous(), ic = index.contiguous();
  const int64_t n = xc.size(0), C = xc.size(1);
  torch::Tensor out = torch::zeros({rows, C}, xc.options());  // [rows, C]
  const int64_t* pi = ic.data_ptr<int64_t>();
  AT_DISPATCH_FLOATING_TYPES(xc.scalar_type(), "scatter_rows_ref", [&] {
    const scalar_t* px = xc.data_ptr<scalar_t>();
    scalar_t* po = out.data_ptr<scalar_t>();
    for (int64_t i = 0; i < n; ++i)
      for (int64_t c = 0; c < C; ++c) po[pi[i] * C + c] = px[i * C + c];
  });
  return out;
}

}  // namespace premamba::ops
