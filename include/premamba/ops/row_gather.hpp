// Row gathers between the point order and the padded MS3M sequences (mssm.cpp):
//
//   gather_rows(x [n, C], index [m])         -> out [m, C],    out[j] = x[index[j]]
//   scatter_rows(x [n, C], index [n], rows)  -> out [rows, C], out[index[i]] = x[i], 0 elsewhere
//
// With an injective index (no two entries equal, checked at the boundary) each is the other's
// adjoint: the backward of gather_rows is scatter_rows(grad, index, n) and the backward of
// scatter_rows is gather_rows(grad, index). Results are bit-identical to
// x.index_select(0, index) and zeros().index_copy_(0, index, x).
//
// `_ref` plain loops (the definition), `_cpu` parallel over rows with a memcpy per row (float32
// or float64 alike; no accumulation, so deterministic), and the autograd Functions `gather_rows`
// / `scatter_rows` (without grad mode or a grad-requiring x they build no graph).
#pragma once

#include <torch/torch.h>

namespace premamba::ops {

/// x [n, C] float32/float64 on the CPU, index [k] int64 on the CPU, every value in [0, range)
/// and no value twice. Throws c10::Error naming the first offending entry.
void check_row_index(const char* op, const torch::Tensor& x, const torch::Tensor& index,
                     int64_t range);

torch::Tensor gather_rows_ref(const torch::Tensor& x,       // [n, C]
                              const torch::Tensor& index);  // [m] -> [m, C]
torch::Tensor gather_rows_cpu(const torch::Tensor& x,       // [n, C]
                              const torch::Tensor& index);  // [m] -> [m, C]
torch::Tensor scatter_rows_ref(const torch::Tensor& x,      // [n, C]
                               const torch::Tensor& index,  // [n]
                               int64_t rows);               // -> [rows, C]
torch::Tensor scatter_rows_cpu(const torch::Tensor& x,      // [n, C]
                               const torch::Tensor& index,  // [n]
                               int64_t rows);               // -> [rows, C]

/// With autograd; validates (index injective, in range) then runs the cpu kernels.
torch::Tensor gather_rows(const torch::Tensor& x, const torch::Tensor& index);
torch::Tensor scatter_rows(const torch::Tensor& x, const torch::Tensor& index, int64_t rows);

}  // namespace premamba::ops
