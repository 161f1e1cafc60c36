// The official test protocol on runtime::Network (network.hpp): the LibTorch-free twin of
// src/model/test_protocol.cpp, drawing the same random numbers in the same order.
#include <algorithm>
#include <cmath>
#include <optional>
#include <random>

#include "premamba/flops.hpp"
#include "premamba/network.hpp"
#include "premamba/profile.hpp"

namespace premamba::runtime {

namespace {
/// The official strength of a polarity (tensors.hpp polarity_strength).
constexpr float strength(uint8_t p) {
  return p ? 1.0f : -1.0f;
}
template <class T>
void release(std::vector<T>& v) {
  std::vector<T>().swap(v);
}
}  // namespace

SampleProbabilities predict_sample(const Network& net, const Sample& s,
                                   const TestProtocolOptions& opt, std::mt19937_64& rng,
                                   OrderPermutation& perm) {
  SampleProbabilities out;
  const int64_t n = int64_t(s.size());
  if (n == 0) return out;
  std::vector<double> coord(size_t(3 * n));  // [n, 3] x, y, t_norm
  for (int64_t i = 0; i < n; ++i) {
    coord[size_t(3 * i)] = s.x[size_t(i)];
    coord[size_t(3 * i + 1)] = s.y[size_t(i)];
    coord[size_t(3 * i + 2)] = s.z[size_t(i)];
  }
  // Pre-sample: one event per half-grid cell, drawn as the official 'train' mode draws it
  // (r uniform below the largest count, sorted[start + r % count]).
  std::optional<StageTimer> voxelize(std::in_place, &StageProfile::voxelize);
  std::vector<int64_t> grid(size_t(3 * n));  // [n, 3]
  geometry::grid_coordinates(coord.data(), n, opt.presample_grid, grid.data());
  geometry::Cells pre = geometry::voxel_cells(grid.data(), n);
  const int64_t m = int64_t(pre.start.size());
  std::vector<int64_t> kept(static_cast<size_t>(m));  // [m] event rows, cell order
  {
    std::uniform_int_distribution<int64_t> draw(0, pre.max_count() - 1);
    for (int64_t c = 0; c < m; ++c)
      kept[size_t(c)] = pre.sorted[size_t(pre.start[size_t(c)] + draw(rng) % pre.count[size_t(c)])];
  }
  // Test-mode voxelization of the kept events: fragment i takes every cell's (i % count)-th
  // point; the grid is that of all kept points (its own minimum).
  std::vector<double> kept_coord(size_t(3 * m));
  for (int64_t j = 0; j < m; ++j)
    for (int d = 0; d < 3; ++d)
      kept_coord[size_t(3 * j + d)] = coord[size_t(3 * kept[size_t(j)] + d)];
  // What the fragments do not read goes now: the per-event arrays are a good part of a large
  // sample's memory (the events' cells stay, for the answer at the end).
  release(coord);
  release(grid);
  release(pre.sorted);
  release(pre.start);
  release(pre.count);
  std::vector<int64_t> kept_grid(size_t(3 * m));  // [m, 3]
  geometry::grid_coordinates(kept_coord.data(), m, opt.grid_size, kept_grid.data());
  const geometry::Cells cells = geometry::voxel_cells(kept_grid.data(), m);
  const int64_t fragments = cells.max_count(), mc = int64_t(cells.start.size());
  voxelize.reset();
  std::vector<float> prob_sum(size_t(2 * m), 0.f);  // [m, 2]
  std::vector<float> feat(size_t(5 * mc));          // [mc, 5]
  std::vector<int64_t> frag_grid(size_t(3 * mc)), frag_tn(static_cast<size_t>(mc)),
      rows(static_cast<size_t>(mc));
  for (int64_t f = 0; f < fragments; ++f) {
    for (int64_t c = 0; c < mc; ++c) {
      const int64_t j = cells.sorted[size_t(cells.start[size_t(c)] + f % cells.count[size_t(c)])];
      const int64_t e = kept[size_t(j)];
      rows[size_t(c)] = j;
      // Collect(feat_keys=(coord, strength, tn)): x, y, t_norm, p, tn as float32.
      feat[size_t(5 * c)] = float(kept_coord[size_t(3 * j)]);
      feat[size_t(5 * c + 1)] = float(kept_coord[size_t(3 * j + 1)]);
      feat[size_t(5 * c + 2)] = float(kept_coord[size_t(3 * j + 2)]);
      feat[size_t(5 * c + 3)] = strength(s.p[size_t(e)]);
      feat[size_t(5 * c + 4)] = float(s.tn[size_t(e)]);
      for (int d = 0; d < 3; ++d) frag_grid[size_t(3 * c + d)] = kept_grid[size_t(3 * j + d)];
      frag_tn[size_t(c)] = s.tn[size_t(e)];
    }
    const std::vector<float> logits =
        net.forward(NetworkInput{mc, feat.data(), frag_grid.data(), frag_tn.data()}, perm);
    out.network_points += mc;
    flops::elementwise(double(2 * mc), 4);  // softmax and the sum
    for (int64_t c = 0; c < mc; ++c) {      // softmax over the two classes, summed per kept point
      const float a = logits[size_t(2 * c)], b = logits[size_t(2 * c + 1)];
      const float hi = std::max(a, b), ea = std::exp(a - hi), eb = std::exp(b - hi);
      prob_sum[size_t(2 * rows[size_t(c)])] += ea / (ea + eb);
      prob_sum[size_t(2 * rows[size_t(c)] + 1)] += eb / (ea + eb);
    }
  }
  // Every event takes the result of its pre-sample cell (the kept point of cell c is point c).
  out.rain_probability.resize(size_t(n));
  out.predicted.resize(size_t(n));
  for (int64_t i = 0; i < n; ++i) {
    const int64_t c = pre.inverse[size_t(i)];
    const float bg = prob_sum[size_t(2 * c)], rain = prob_sum[size_t(2 * c + 1)];
    out.rain_probability[size_t(i)] = rain / std::max(bg + rain, 1e-12f);
    out.predicted[size_t(i)] = rain > bg ? 1 : 0;  // argmax: ties to the first class
  }
  out.fragments = int(fragments);
  out.presampled = m;
  return out;
}

}  // namespace premamba::runtime
