// Space-filling-curve serialization (pointcept/models/utils/serialization: default.py,
// z_order.py, hilbert.py; structure.py:61-117).
#include <ATen/Parallel.h>

#include <algorithm>
#include <numeric>
#include <stdexcept>

#include "premamba/cloud.hpp"

namespace premamba {

void sort_code_rows(const torch::Tensor& code_in, torch::Tensor& order, torch::Tensor& inverse) {
  TORCH_CHECK(code_in.dim() == 2 && code_in.scalar_type() == torch::kInt64,
              "sort_code_rows: code must be [k, n] int64, got ", code_in.sizes());
  const torch::Tensor code = code_in.contiguous();
  const int64_t k = code.size(0), n = code.size(1);
  TORCH_CHECK(n < (int64_t(1) << 32), "sort_code_rows: ", n, " points (at most 2^32 - 1)");
  TORCH_CHECK(code.numel() == 0 || code.min().item<int64_t>() >= 0,
              "sort_code_rows: codes must be non-negative (batch << 3 depth | key)");
  order = torch::empty({k, n}, torch::kInt64);
  inverse = torch::empty({k, n}, torch::kInt64);
  const int64_t* code_base = code.data_ptr<int64_t>();  // [k, n]
  int64_t* order_base = order.data_ptr<int64_t>();      // [k, n]
  int64_t* inv_base = inverse.data_ptr<int64_t>();      // [k, n]
  at::parallel_for(0, k, 1, [&](int64_t r0, int64_t r1) {
    for (int64_t r = r0; r < r1; ++r)
      geometry::sort_codes(code_base + r * n, n, order_base + r * n, inv_base + r * n);
  });
}

Serialization serialize(const torch::Tensor& grid_coord, const torch::Tensor& batch,
                        const std::vector<CurveOrder>& orders) {
  TORCH_CHECK(
      grid_coord.dim() == 2 && grid_coord.size(1) == 3 && grid_coord.dtype() == torch::kInt64,
      "grid_coord must be [n, 3] int64, got ", grid_coord.sizes());
  TORCH_CHECK(batch.numel() == grid_coord.size(0), "batch has ", batch.numel(),
              " entries, grid_coord ", grid_coord.size(0));
  const torch::Tensor g = grid_coord.contiguous();
  const torch::Tensor b = batch.to(torch::kInt64).contiguous();
  const int64_t n = g.size(0);
  const int64_t* pg = g.data_ptr<int64_t>();
  const int64_t* pb = b.data_ptr<int64_t>();
  Serialization s;
  TORCH_CHECK(n == 0 || g.min().item<int64_t>() >= 0, "grid coordinates must be non-negative");
  s.depth = geometry::serialization_depth(pg, n);  // throws std::invalid_argument when > 16
  const int64_t bmax = n ? b.max().item<int64_t>() : 0;
  int batch_bits = 0;
  while (((bmax + 1) >> batch_bits) != 0) ++batch_bits;  // bit_length(len(offset))
  if (3 * s.depth + batch_bits > 63)
    throw std::invalid_argument("serialization codes need " +
                                std::to_string(3 * s.depth + batch_bits) + " bits (> 63)");
  const int64_t k = int64_t(orders.size());
  s.code = torch::empty({k, n}, torch::kInt64);
  int64_t* code_base = s.code.data_ptr<int64_t>();  // [k, n]
  const int depth = s.depth;
  // The curves are independent: one task each.
  at::parallel_for(0, k, 1, [&](int64_t r0, int64_t r1) {
    for (int64_t r = r0; r < r1; ++r) {
      geometry::curve_codes(orders[size_t(r)], pg, pb, n, depth, code_base + r * n);
    }
  });
  sort_code_rows(s.code, s.order, s.inverse);
  return s;
}

}  // namespace premamba
