// The official training transforms (pointcept/datasets/transform.py) on a 4D sample, and the
// offset-concatenating collate.
#include <algorithm>
#include <cmath>
#include <numeric>

#include "common/xoshiro.hpp"
#include "common/ziggurat.hpp"
#include "premamba/cloud.hpp"
#include "premamba/tensors.hpp"
#include "premamba/train.hpp"

namespace premamba {

TrainSample make_train_sample(const Sample& input, const AugmentOptions& opt,
                              std::mt19937_64& rng) {
  TORCH_CHECK(input.size() > 0, "make_train_sample: the sample has no events (window ",
              input.window_index, ")");
  TORCH_CHECK(opt.dry_p >= 0 && opt.dry_p <= 1, "make_train_sample: dry_p must be in [0, 1], got ",
              opt.dry_p);
  std::uniform_real_distribution<double> uni(0.0, 1.0);
  // A sample of rain only stays as it is: its dry version would have no event.
  Sample dry;
  if (opt.augment && opt.dry_p > 0 && uni(rng) < opt.dry_p) dry = without_rain(input);
  const Sample& s = dry.size() > 0 ? dry : input;
  const int64_t n = int64_t(s.size());
  std::vector<double> c(static_cast<size_t>(3 * n));  // [n, 3] x, y, z
  if (opt.augment) {
    // The transforms' parameters in the official order, then every event through all of them
    // in one pass (the same arithmetic per coordinate as one pass per transform).
    // RandomRotate(angle=[-1, 1], axis="z", center=[0, 0, 0], p=0.5): z is the time axis, so the
    // rotation turns the image plane about pixel (0, 0).
    double ca = 1, sa = 0;
    const bool rotate = uni(rng) <= opt.rotate_p;
    if (rotate) {
      const double a = (2 * uni(rng) - 1) * opt.rotate_angle * M_PI;
      ca = std::cos(a);
      sa = std::sin(a);
    }
    // RandomScale([0.9, 1.1]), one factor for all three axes.
    const double scale = opt.scale_lo + (opt.scale_hi - opt.scale_lo) * uni(rng);
    // RandomFlip(p=0.5): x, then y.
    bool flip[2];
    for (bool& f : flip) f = uni(rng) < opt.flip_p;
    // RandomJitter(sigma, clip) on every coordinate, in event order: its 3 n normal draws from
    // a xoshiro256++ stream seeded by one draw of `rng` (mt19937_64's refills had cost a third
    // of the augmentation).
    static const ZigguratNormal normal;  // its tables, built once
    Xoshiro256pp jitter_rng(rng());
    const auto jitter = [&] {
      return std::clamp(opt.jitter_sigma * normal(jitter_rng), -opt.jitter_clip, opt.jitter_clip);
    };
    for (int64_t i = 0; i < n; ++i) {
      double x = s.x[size_t(i)], y = s.y[size_t(i)], z = s.z[size_t(i)];
      if (rotate) {
        const double xr = ca * x - sa * y, yr = sa * x + ca * y;
        x = xr;
        y = yr;
      }
      x *= scale;
      y *= scale;
      z *= scale;
      if (flip[0]) x = -x;
      if (flip[1]) y = -y;
      x += jitter();
      y += jitter();
      z += jitter();
      c[size_t(3 * i)] = x;
      c[size_t(3 * i + 1)] = y;
      c[size_t(3 * i + 2)] = z;
    }
  } else {
    for (int64_t i = 0; i < n; ++i) {
      c[size_t(3 * i)] = s.x[size_t(i)];
      c[size_t(3 * i + 1)] = s.y[size_t(i)];
      c[size_t(3 * i + 2)] = s.z[size_t(i)];
    }
  }
  // GridSample(grid_size, mode="train"): one random point per cell.
  const torch::Tensor coord = torch::from_blob(c.data(), {n, 3}, torch::kFloat64);  // [n, 3]
  const VoxelCells cells = voxel_cells(coord, opt.grid_size);
  torch::Tensor rows = grid_sample_train(cells, rng);  // [m]
  // SphereCrop(sample_rate, mode="random"): the nearest points to a random kept point.
  int64_t m = rows.size(0);
  int64_t keep = m;
  if (opt.crop_rate > 0 && opt.crop_rate < 1) keep = int64_t(opt.crop_rate * double(m));
  if (opt.point_max > 0) keep = std::min(keep, opt.point_max);
  if (keep < m && keep > 0) {
    const int64_t* pr = rows.data_ptr<int64_t>();
    const int64_t centre = pr[std::uniform_int_distribution<int64_t>(0, m - 1)(rng)];
    // Squared distances of every event in event order (a stream), then those of the kept rows
    // (in hash order: one gather each instead of three from the coordinates).
    const double cx = c[size_t(3 * centre)], cy = c[size_t(3 * centre + 1)],
                 cz = c[size_t(3 * centre + 2)];
    std::vector<double> d2_event(static_cast<size_t>(n));
    for (int64_t i = 0; i < n; ++i) {
      const double ex = c[size_t(3 * i)] - cx, ey = c[size_t(3 * i + 1)] - cy,
                   ez = c[size_t(3 * i + 2)] - cz;
      d2_event[size_t(i)] = ex * ex + ey * ey + ez * ez;
    }
    std::vector<double> d2(static_cast<size_t>(m));
    for (int64_t j = 0; j < m; ++j) d2[size_t(j)] = d2_event[size_t(pr[j])];
    // The `keep` nearest in the order of a stable sort by distance (ties by index): selected
    // first, then only they sorted (O(m + keep log keep) instead of sorting all m).
    std::vector<int64_t> idx(static_cast<size_t>(m));
    std::iota(idx.begin(), idx.end(), 0);
    const auto nearer = [&](int64_t a, int64_t b) {
      return d2[size_t(a)] < d2[size_t(b)] || (d2[size_t(a)] == d2[size_t(b)] && a < b);
    };
    std::nth_element(idx.begin(), idx.begin() + keep, idx.end(), nearer);
    idx.resize(size_t(keep));
    std::sort(idx.begin(), idx.end(), nearer);
    rows = rows.index_select(
        0, torch::from_blob(idx.data(), {keep}, torch::kInt64).clone());  // argsort order
    m = keep;
  }
  TrainSample out;
  out.events = n;
  out.grid_coord = cells.grid_coord.index_select(0, rows);  // [m, 3]
  // The crop does not re-minimise the grid (the official SphereCrop keeps grid_coord as is).
  out.feat = torch::empty({m, 5}, torch::kFloat32);  // [m, 5]
  out.tn = torch::empty({m}, torch::kInt64);
  out.segment = torch::empty({m}, torch::kInt64);
  const int64_t* pr = rows.data_ptr<int64_t>();
  float* pf = out.feat.data_ptr<float>();
  int64_t* pt = out.tn.data_ptr<int64_t>();
  int64_t* ps = out.segment.data_ptr<int64_t>();
  for (int64_t j = 0; j < m; ++j) {
    const size_t i = size_t(pr[j]);
    for (int k = 0; k < 3; ++k) pf[5 * j + k] = float(c[3 * i + size_t(k)]);
    pf[5 * j + 3] = polarity_strength(s.p[i]);
    pf[5 * j + 4] = float(s.tn[i]);
    pt[j] = s.tn[i];
    ps[j] = s.label.empty() ? -1 : s.label[i];
  }
  return out;
}

TrainBatch collate(const std::vector<TrainSample>& samples) {
  TORCH_CHECK(!samples.empty(), "collate: empty batch");
  TrainBatch b;
  std::vector<torch::Tensor> f, g, t, s;
  std::vector<int64_t> off;
  int64_t total = 0;
  for (const TrainSample& x : samples) {
    f.push_back(x.feat);
    g.push_back(x.grid_coord);
    t.push_back(x.tn);
    s.push_back(x.segment);
    total += x.feat.size(0);
    off.push_back(total);
    b.events += x.events;
  }
  b.feat = torch::cat(f);
  b.grid_coord = torch::cat(g);
  b.tn = torch::cat(t);
  b.segment = torch::cat(s);
  b.offset = torch::tensor(off, torch::kInt64);
  return b;
}

}  // namespace premamba
