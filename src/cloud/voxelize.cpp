// GridSample (transform.py:1160-1297 of the official code) and the Point bookkeeping.
#include <algorithm>
#include <cmath>
#include <numeric>
#include <stdexcept>
#include <utility>
#include <vector>

#include "premamba/cloud.hpp"

namespace premamba {

torch::Tensor grid_coordinates(const torch::Tensor& coord, double grid_size) {
  TORCH_CHECK(coord.dim() == 2 && coord.size(1) == 3, "coord must be [n, 3], got ", coord.sizes());
  const torch::Tensor c = coord.to(torch::kFloat64).contiguous();  // [n, 3]
  torch::Tensor g = torch::empty({c.size(0), 3}, torch::kInt64);   // [n, 3]
  try {
    geometry::grid_coordinates(c.data_ptr<double>(), c.size(0), grid_size, g.data_ptr<int64_t>());
  } catch (const std::invalid_argument& e) {
    TORCH_CHECK(false, e.what());
  }
  return g;
}

torch::Tensor fnv_hash(const torch::Tensor& grid_coord) {
  TORCH_CHECK(
      grid_coord.dim() == 2 && grid_coord.size(1) == 3 && grid_coord.dtype() == torch::kInt64,
      "grid_coord must be [n, 3] int64");
  const torch::Tensor g = grid_coord.contiguous();
  const int64_t n = g.size(0);
  torch::Tensor h = torch::empty({n}, torch::kInt64);
  const int64_t* pg = g.data_ptr<int64_t>();
  int64_t* ph = h.data_ptr<int64_t>();
  for (int64_t i = 0; i < n; ++i)
    ph[i] = int64_t(fnv_hash(pg[3 * i], pg[3 * i + 1], pg[3 * i + 2]));
  return h;
}

VoxelCells voxel_cells(const torch::Tensor& coord, double grid_size) {
  VoxelCells v;
  v.grid_coord = grid_coordinates(coord, grid_size);
  const int64_t n = v.grid_coord.size(0);
  TORCH_CHECK(n < (int64_t(1) << 32), "voxel_cells: ", n, " points (at most 2^32 - 1)");
  const geometry::Cells c = geometry::voxel_cells(v.grid_coord.data_ptr<int64_t>(), n);
  auto to_tensor = [](const std::vector<int64_t>& x) {
    return torch::from_blob(const_cast<int64_t*>(x.data()), {int64_t(x.size())}, torch::kInt64)
        .clone();
  };
  v.sorted = to_tensor(c.sorted);
  v.start = to_tensor(c.start);
  v.count = to_tensor(c.count);
  v.inverse = to_tensor(c.inverse);
  return v;
}

torch::Tensor grid_sample_train(const VoxelCells& cells, std::mt19937_64& rng) {
  const int64_t m = cells.start.size(0);
  torch::Tensor out = torch::empty({m}, torch::kInt64);
  if (m == 0) return out;
  const int64_t* st = cells.start.data_ptr<int64_t>();
  const int64_t* ct = cells.count.data_ptr<int64_t>();
  const int64_t* so = cells.sorted.data_ptr<int64_t>();
  const int64_t max_count = *std::max_element(ct, ct + m);
  std::uniform_int_distribution<int64_t> draw(0, max_count - 1);
  int64_t* po = out.data_ptr<int64_t>();
  for (int64_t c = 0; c < m; ++c) po[c] = so[st[c] + draw(rng) % ct[c]];
  return out;
}

std::vector<torch::Tensor> grid_sample_test(const VoxelCells& cells) {
  const int64_t m = cells.start.size(0);
  std::vector<torch::Tensor> frags;
  if (m == 0) return frags;
  const int64_t* st = cells.start.data_ptr<int64_t>();
  const int64_t* ct = cells.count.data_ptr<int64_t>();
  const int64_t* so = cells.sorted.data_ptr<int64_t>();
  const int64_t max_count = *std::max_element(ct, ct + m);
  for (int64_t i = 0; i < max_count; ++i) {
    torch::Tensor f = torch::empty({m}, torch::kInt64);
    int64_t* pf = f.data_ptr<int64_t>();
    for (int64_t c = 0; c < m; ++c) pf[c] = so[st[c] + i % ct[c]];
    frags.push_back(f);
  }
  return frags;
}

torch::Tensor batch_from_offset(const torch::Tensor& offset) {
  TORCH_CHECK(offset.dim() == 1 && offset.dtype() == torch::kInt64, "offset must be [B] int64");
  const torch::Tensor o = offset.contiguous();
  const int64_t B = o.size(0);
  const int64_t* po = o.data_ptr<int64_t>();
  const int64_t n = B ? po[B - 1] : 0;
  torch::Tensor batch = torch::empty({n}, torch::kInt64);
  int64_t* pb = batch.data_ptr<int64_t>();
  int64_t prev = 0;
  for (int64_t b = 0; b < B; ++b) {
    TORCH_CHECK(po[b] >= prev, "offsets must be non-decreasing, got ", po[b], " after ", prev);
    for (int64_t i = prev; i < po[b]; ++i) pb[i] = b;
    prev = po[b];
  }
  return batch;
}

torch::Tensor window_major_index(const torch::Tensor& tn, const torch::Tensor& batch) {
  TORCH_CHECK(tn.numel() == batch.numel(), "tn and batch differ in length");
  if (tn.numel() == 0) return tn.to(torch::kInt64).flatten();
  const torch::Tensor t = tn.to(torch::kInt64).flatten();
  const int64_t windows = t.max().item<int64_t>() + 1;  // len(bincount(tn))
  return windows * batch.to(torch::kInt64).flatten() + t;
}

}  // namespace premamba
