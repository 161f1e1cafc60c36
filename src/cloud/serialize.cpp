// Space-filling-curve serialization (pointcept/models/utils/serialization: default.py,
// z_order.py, hilbert.py; structure.py:61-117).
#include <ATen/Parallel.h>

#include <algorithm>
#include <numeric>
#include <stdexcept>

#include "premamba/cloud.hpp"

namespace premamba {

CurveOrder parse_curve_order(const std::string& s) {
  if (s == "z") return CurveOrder::Z;
  if (s == "z-trans") return CurveOrder::ZTrans;
  if (s == "hilbert") return CurveOrder::Hilbert;
  if (s == "hilbert-trans") return CurveOrder::HilbertTrans;
  throw std::invalid_argument("unknown serialization order '" + s +
                              "' (expected z, z-trans, hilbert or hilbert-trans)");
}

std::string curve_order_name(CurveOrder o) {
  switch (o) {
    case CurveOrder::Z: return "z";
    case CurveOrder::ZTrans: return "z-trans";
    case CurveOrder::Hilbert: return "hilbert";
    case CurveOrder::HilbertTrans: return "hilbert-trans";
  }
  return "?";
}

const std::vector<CurveOrder>& default_curve_orders() {
  static const std::vector<CurveOrder> o = {CurveOrder::Z, CurveOrder::ZTrans, CurveOrder::Hilbert,
                                            CurveOrder::HilbertTrans};
  return o;
}

uint64_t z_order_key(uint64_t x, uint64_t y, uint64_t t, int depth) {
  uint64_t key = 0;
  for (int i = 0; i < depth; ++i)
    key |=
        ((x >> i) & 1) << (3 * i + 2) | ((y >> i) & 1) << (3 * i + 1) | ((t >> i) & 1) << (3 * i);
  return key;
}

uint64_t hilbert_key(uint64_t x, uint64_t y, uint64_t t, int depth) {
  // Skilling's inverse undo on whole words: for each bit plane q (MSB first) and dimension d,
  // invert the lower bits of x where bit q of d is set, else exchange the lower bits of x and
  // of d where they differ.
  uint64_t X[3] = {x, y, t};
  for (int j = depth - 1; j > 0; --j) {
    const uint64_t q = uint64_t(1) << j, lower = q - 1;
    for (int d = 0; d < 3; ++d) {
      if (X[d] & q) {
        X[0] ^= lower;
      } else {
        const uint64_t f = (X[0] ^ X[d]) & lower;
        X[0] ^= f;
        X[d] ^= f;
      }
    }
  }
  // Interleave MSB first (x, y, t per plane: the z-order layout), then Gray -> binary: every
  // bit becomes the XOR of itself and all bits above it.
  uint64_t key = z_order_key(X[0], X[1], X[2], depth);
  for (int s = 1; s < 64; s <<= 1) key ^= key >> s;
  return key;
}

void sort_code_rows(const torch::Tensor& code_in, torch::Tensor& order, torch::Tensor& inverse) {
  TORCH_CHECK(code_in.dim() == 2 && code_in.scalar_type() == torch::kInt64,
              "sort_code_rows: code must be [k, n] int64, got ", code_in.sizes());
  const torch::Tensor code = code_in.contiguous();
  const int64_t k = code.size(0), n = code.size(1);
  order = torch::empty({k, n}, torch::kInt64);
  inverse = torch::empty({k, n}, torch::kInt64);
  const int64_t* code_base = code.data_ptr<int64_t>();  // [k, n]
  int64_t* order_base = order.data_ptr<int64_t>();      // [k, n]
  int64_t* inv_base = inverse.data_ptr<int64_t>();      // [k, n]
  // Sorting (code, index) pairs is the stable argsort without an indirect comparison.
  at::parallel_for(0, k, 1, [&](int64_t r0, int64_t r1) {
    std::vector<std::pair<int64_t, int64_t>> keyed(static_cast<size_t>(n));
    for (int64_t r = r0; r < r1; ++r) {
      const int64_t* pc = code_base + r * n;
      for (int64_t i = 0; i < n; ++i) keyed[size_t(i)] = {pc[i], i};
      std::sort(keyed.begin(), keyed.end());
      int64_t* po = order_base + r * n;
      int64_t* pi = inv_base + r * n;
      for (int64_t j = 0; j < n; ++j) {
        po[j] = keyed[size_t(j)].second;
        pi[keyed[size_t(j)].second] = j;
      }
    }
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
  const int64_t gmax = n ? g.max().item<int64_t>() : 0;
  TORCH_CHECK(n == 0 || g.min().item<int64_t>() >= 0, "grid coordinates must be non-negative");
  while ((gmax >> s.depth) != 0) ++s.depth;  // int.bit_length()
  if (s.depth > 16)
    throw std::invalid_argument("serialization depth " + std::to_string(s.depth) + " > 16");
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
      int64_t* pc = code_base + r * n;
      const CurveOrder o = orders[size_t(r)];
      const bool trans = o == CurveOrder::ZTrans || o == CurveOrder::HilbertTrans;
      const bool hil = o == CurveOrder::Hilbert || o == CurveOrder::HilbertTrans;
      for (int64_t i = 0; i < n; ++i) {
        const uint64_t x = uint64_t(pg[3 * i + (trans ? 1 : 0)]),
                       y = uint64_t(pg[3 * i + (trans ? 0 : 1)]), t = uint64_t(pg[3 * i + 2]);
        const uint64_t key = hil ? hilbert_key(x, y, t, depth) : z_order_key(x, y, t, depth);
        pc[i] = int64_t(uint64_t(pb[i]) << (3 * depth) | key);
      }
    }
  });
  sort_code_rows(s.code, s.order, s.inverse);
  return s;
}

}  // namespace premamba
