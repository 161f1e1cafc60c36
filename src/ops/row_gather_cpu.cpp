// gather_rows / scatter_rows on CPU: parallel over rows, one memcpy per row (any dtype; the
// index is validated by the caller, see row_gather.hpp).
#include <ATen/Parallel.h>

#include <cstring>

#include "premamba/ops/row_gather.hpp"

namespace premamba::ops {

namespace {
constexpr int64_t kGrain = 1024;  // rows per task: a row is a short memcpy
}

torch::Tensor gather_rows_cpu(const torch::Tensor& x, const torch::Tensor& index) {
  const torch::Tensor xc = x.detach().contiguous(), ic = index.contiguous();
  const int64_t m = ic.size(0);
  torch::Tensor out = torch::empty({m, xc.size(1)}, xc.options());  // [m, C]
  const size_t row = size_t(xc.size(1)) * xc.element_size();
  const char* px = static_cast<const char*>(xc.data_ptr());
  char* po = static_cast<char*>(out.data_ptr());
  const int64_t* pi = ic.data_ptr<int64_t>();
  if (row == 0) return out;
  at::parallel_for(0, m, kGrain, [&](int64_t begin, int64_t end) {
    for (int64_t j = begin; j < end; ++j) std::memcpy(po + j * row, px + pi[j] * row, row);
  });
  return out;
}

torch::Tensor scatter_rows_cpu(const torch::Tensor& x, const torch::Tensor& index, int64_t rows) {
  const torch::Tensor xc = x.detach().contiguous(), ic = index.contiguous();
  const int64_t n = xc.size(0);
  torch::Tensor out = torch::zeros({rows, xc.size(1)}, xc.options());  // [rows, C]
  const size_t row = size_t(xc.size(1)) * xc.element_size();
  const char* px = static_cast<const char*>(xc.data_ptr());
  char* po = static_cast<char*>(out.data_ptr());
  const int64_t* pi = ic.data_ptr<int64_t>();
  if (row == 0) return out;
  // Injective index: every destination row is written by one source row.
  at::parallel_for(0, n, kGrain, [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) std::memcpy(po + pi[i] * row, px + i * row, row);
  });
  return out;
}

}  // namespace premamba::ops
