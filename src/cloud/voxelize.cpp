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
  TORCH_CHECK(grid_size > 0, "grid size must be positive, got ", grid_size);
  const torch::Tensor c = coord.to(torch::kFloat64).contiguous();  // [n, 3]
  const int64_t n = c.size(0);
  torch::Tensor g = torch::empty({n, 3}, torch::kInt64);  // [n, 3]
  const double* pc = c.data_ptr<double>();
  int64_t* pg = g.data_ptr<int64_t>();
  // Division as the official code (coord / [1, 1, grid_size]): x / 1 is x exactly, and
  // multiplying t by 1 / grid_size would move points that sit on bin edges.
  const auto scaled = [&](int64_t i, int d) {
    return d == 2 ? pc[3 * i + 2] / grid_size : pc[3 * i + d];
  };
  // floor() by truncation and a step down (the build's baseline ISA has no rounding instruction,
  // and a libm call per coordinate was a tenth of the augmentation); exact for |v| < 2^63, the
  // range the cell indices need anyway.
  constexpr double kLimit = 9223372036854775808.0;  // 2^63
  int64_t lo[3] = {INT64_MAX, INT64_MAX, INT64_MAX};
  bool in_range = true;
  for (int64_t i = 0; i < n; ++i)
    for (int d = 0; d < 3; ++d) {
      const double v = scaled(i, d);
      const bool ok = v > -kLimit && v < kLimit;  // false for NaN too
      in_range &= ok;
      int64_t k = ok ? int64_t(v) : 0;
      k -= double(k) > v;
      pg[3 * i + d] = k;
      lo[d] = std::min(lo[d], k);
    }
  if (!in_range)  // the first bad coordinate named, found again outside the hot loop
    for (int64_t i = 0; i < n; ++i)
      for (int d = 0; d < 3; ++d) {
        const double v = scaled(i, d);
        TORCH_CHECK(v > -kLimit && v < kLimit, "coordinate ", pc[3 * i + d], " of point ", i,
                    std::isfinite(v) ? " is beyond the grid's int64 range" : " is not finite");
      }
  for (int64_t i = 0; i < n; ++i)
    for (int d = 0; d < 3; ++d) pg[3 * i + d] -= lo[d];
  return g;
}

uint64_t fnv_hash(int64_t gx, int64_t gy, int64_t gt) {
  uint64_t h = 14695981039346656037ull;
  for (int64_t v : {gx, gy, gt}) {
    h *= 1099511628211ull;
    h ^= uint64_t(v);
  }
  return h;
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
  const torch::Tensor h = fnv_hash(v.grid_coord);
  const int64_t n = h.size(0);
  const uint64_t* ph = reinterpret_cast<const uint64_t*>(h.data_ptr<int64_t>());
  // Unsigned hash order (numpy sorts the uint64 keys), ties by input row: a stable LSD radix
  // sort of the rows by key (6 passes of 11 bits; a pass whose digit is the same for every key
  // is skipped), the order of a stable comparison sort in O(n) (4x faster on 500 K rows).
  // The six digit histograms in one read of the keys; rows as uint32 (a sample has < 2^32).
  TORCH_CHECK(n < (int64_t(1) << 32), "voxel_cells: ", n, " points (at most 2^32 - 1)");
  constexpr int kBits = 11, kPasses = (64 + kBits - 1) / kBits;
  constexpr size_t kBuckets = size_t(1) << kBits;
  std::vector<int64_t> hist(kPasses * (kBuckets + 1), 0);  // [pass, bucket + 1]
  for (int64_t i = 0; i < n; ++i)
    for (int p = 0; p < kPasses; ++p)
      ++hist[size_t(p) * (kBuckets + 1) + ((ph[i] >> (p * kBits)) & (kBuckets - 1)) + 1];
  std::vector<uint32_t> idx(static_cast<size_t>(n)), idx_tmp(static_cast<size_t>(n));
  std::vector<uint64_t> key(ph, ph + n), key_tmp(static_cast<size_t>(n));
  std::iota(idx.begin(), idx.end(), 0u);
  for (int p = 0; p < kPasses; ++p) {
    int64_t* pos = hist.data() + size_t(p) * (kBuckets + 1);
    if (n == 0 || *std::max_element(pos, pos + kBuckets + 1) == n) continue;  // one digit value
    for (size_t b = 0; b < kBuckets; ++b) pos[b + 1] += pos[b];
    const int shift = p * kBits;
    for (int64_t i = 0; i < n; ++i) {
      const int64_t d = pos[(key[size_t(i)] >> shift) & (kBuckets - 1)]++;
      key_tmp[size_t(d)] = key[size_t(i)];
      idx_tmp[size_t(d)] = idx[size_t(i)];
    }
    key.swap(key_tmp);
    idx.swap(idx_tmp);
  }
  std::vector<int64_t> start, count;
  std::vector<int64_t> inverse(static_cast<size_t>(n));
  for (int64_t k = 0; k < n; ++k) {
    if (k == 0 || key[size_t(k)] != key[size_t(k - 1)]) {  // key: the sorted hashes
      start.push_back(k);
      count.push_back(0);
    }
    ++count.back();
    inverse[size_t(idx[size_t(k)])] = int64_t(start.size()) - 1;
  }
  auto to_tensor = [](const std::vector<int64_t>& x) {
    return torch::from_blob(const_cast<int64_t*>(x.data()), {int64_t(x.size())}, torch::kInt64)
        .clone();
  };
  v.sorted = torch::empty({n}, torch::kInt64);
  std::copy(idx.begin(), idx.end(), v.sorted.data_ptr<int64_t>());
  v.start = to_tensor(start);
  v.count = to_tensor(count);
  v.inverse = to_tensor(inverse);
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
