// The training transforms: GridSample keeps one point per cell, SphereCrop keeps the nearest
// share, rotation/scale/flip act on the image plane as the official ones, rows stay traceable.
#include <gtest/gtest.h>

#include <cmath>
#include <set>
#include <tuple>

#include "premamba/cloud.hpp"
#include "premamba/train.hpp"

namespace premamba {
namespace {

Sample random_sample(int64_t n, uint64_t seed) {
  std::mt19937_64 rng(seed);
  Sample s;
  for (int64_t i = 0; i < n; ++i) {
    s.x.push_back(float(rng() % 64));
    s.y.push_back(float(rng() % 48));
    s.z.push_back(double(rng() % 1000) / 999.0);
    s.p.push_back(uint8_t(rng() % 2));
    s.tn.push_back(int32_t(rng() % 5));
    s.label.push_back(int8_t(rng() % 3) - 1);
  }
  return s;
}

TEST(Augment, ValPipelineKeepsOnePointPerCellWithItsAttributes) {
  const Sample s = random_sample(3000, 1);
  AugmentOptions opt;
  opt.augment = false;
  opt.crop_rate = 0;
  std::mt19937_64 rng(7);
  const TrainSample t = make_train_sample(s, opt, rng);
  // Distinct cells of (x, y, floor(z / 0.1)) over all windows (tn is not part of the cell).
  std::set<std::tuple<int, int, int>> cells;
  for (size_t i = 0; i < s.size(); ++i)
    cells.insert({int(s.x[i]), int(s.y[i]), int(std::floor(s.z[i] / 0.1))});
  ASSERT_EQ(t.feat.size(0), int64_t(cells.size()));
  EXPECT_EQ(t.events, 3000);
  std::set<std::tuple<int, int, int>> seen;
  for (int64_t j = 0; j < t.feat.size(0); ++j) {
    const float x = t.feat[j][0].item<float>(), y = t.feat[j][1].item<float>();
    const float z = t.feat[j][2].item<float>();
    // The row is one of the input events, with its polarity, window and label.
    bool found = false;
    for (size_t i = 0; i < s.size() && !found; ++i)
      found = s.x[i] == x && s.y[i] == y && float(s.z[i]) == z &&
              (s.p[i] ? 1.f : -1.f) == t.feat[j][3].item<float>() &&
              s.tn[i] == t.tn[j].item<int64_t>() && s.label[i] == t.segment[j].item<int64_t>() &&
              float(s.tn[i]) == t.feat[j][4].item<float>();
    EXPECT_TRUE(found) << j;
    seen.insert({int(x), int(y), int(t.grid_coord[j][2].item<int64_t>())});
  }
  EXPECT_EQ(seen.size(), cells.size());  // one point per cell
}

TEST(Augment, SphereCropKeepsTheNearestShare) {
  const Sample s = random_sample(2000, 2);
  AugmentOptions opt;
  opt.augment = false;
  opt.crop_rate = 0.8;
  std::mt19937_64 rng(3);
  AugmentOptions nocrop = opt;
  nocrop.crop_rate = 0;
  std::mt19937_64 rng2(3);
  const int64_t m = make_train_sample(s, nocrop, rng2).feat.size(0);
  const TrainSample t = make_train_sample(s, opt, rng);
  EXPECT_EQ(t.feat.size(0), int64_t(0.8 * double(m)));
  opt.point_max = 100;
  const TrainSample capped = make_train_sample(s, opt, rng);
  ASSERT_EQ(capped.feat.size(0), 100);
  // Kept rows are sorted by distance to the first (the centre, distance 0).
  const torch::Tensor c = capped.feat.slice(1, 0, 3).to(torch::kFloat64);
  const torch::Tensor d = (c - c[0]).pow(2).sum(1);
  EXPECT_EQ(d[0].item<double>(), 0.0);
  for (int64_t j = 1; j < 100; ++j) EXPECT_GE(d[j].item<double>(), d[j - 1].item<double>() - 1e-6);
}

TEST(Augment, GeometricTransformsActOnTheImagePlane) {
  Sample s = random_sample(500, 4);
  for (size_t i = 0; i < s.size(); ++i) s.z[i] = double(i) / 499.0;  // distinct time bins
  AugmentOptions opt;
  opt.crop_rate = 0;
  opt.grid_size = 1e-6;  // every event its own cell: rows map 1:1 (up to order)
  opt.jitter_sigma = 0;
  opt.jitter_clip = 1e-9;
  opt.scale_lo = opt.scale_hi = 1.0;
  opt.rotate_p = 1.0;  // always rotate: |(x, y)| and z are preserved
  std::mt19937_64 rng(5);
  const TrainSample t = make_train_sample(s, opt, rng);
  ASSERT_EQ(t.feat.size(0), 500);
  std::multiset<std::pair<long, long>> in, out;  // (radius, z) rounded
  for (size_t i = 0; i < s.size(); ++i)
    in.insert({std::lround(std::hypot(s.x[i], s.y[i]) * 100), std::lround(s.z[i] * 1e5)});
  for (int64_t j = 0; j < 500; ++j)
    out.insert(
        {std::lround(std::hypot(t.feat[j][0].item<float>(), t.feat[j][1].item<float>()) * 100),
         std::lround(t.feat[j][2].item<float>() * 1e5)});
  EXPECT_EQ(in, out);
  // The same seed gives the same sample; another seed another.
  std::mt19937_64 a(9), b(9), c(10);
  AugmentOptions full;
  const TrainSample ta = make_train_sample(s, full, a), tb = make_train_sample(s, full, b),
                    tc = make_train_sample(s, full, c);
  EXPECT_TRUE(torch::equal(ta.feat, tb.feat));
  EXPECT_FALSE(ta.feat.sizes() == tc.feat.sizes() && torch::equal(ta.feat, tc.feat));
  // Grid coordinates are non-negative after flips and rotations.
  EXPECT_GE(ta.grid_coord.min().item<int64_t>(), 0);
}

TEST(Augment, DryShareShowsSamplesWithoutTheirRain) {
  Sample s = random_sample(400, 5);
  // Pixels 3 apart: after the rotation, a 0.9 scale and the jitter (clip 0.02) still farther
  // apart than a unit cell's diagonal, so every event keeps a cell of its own (GridSample's
  // cells are 1 pixel wide; only time is scaled by grid_size).
  for (size_t i = 0; i < s.size(); ++i) {
    s.x[i] = float(3 * (i % 64));
    s.y[i] = float(3 * (i / 64));
  }
  s.t.resize(s.size());
  s.offsets = {0, int64_t(s.size())};  // one window
  s.source_window = {0};
  std::fill(s.tn.begin(), s.tn.end(), 0);
  for (size_t i = 0; i < s.size(); ++i) s.t[i] = int64_t(i);
  int64_t rain = 0;
  for (int8_t l : s.label) rain += l == kLabelRain;
  ASSERT_GT(rain, 50);
  AugmentOptions opt;
  opt.crop_rate = 0;
  opt.grid_size = 0.001;  // every event its own cell: the labels of all events are seen
  opt.dry_p = 0.3;
  int dry = 0;
  const int draws = 400;
  for (int k = 0; k < draws; ++k) {
    std::mt19937_64 rng(1000 + uint64_t(k));
    const TrainSample t = make_train_sample(s, opt, rng);
    const int64_t rain_rows = (t.segment == kLabelRain).sum().item<int64_t>();
    if (rain_rows == 0) {
      ++dry;
      EXPECT_EQ(t.events, int64_t(s.size()) - rain);  // the input events without the rain
    } else {
      EXPECT_EQ(t.events, int64_t(s.size()));
      EXPECT_EQ(rain_rows, rain);
    }
  }
  EXPECT_NEAR(double(dry) / draws, 0.3, 0.07);  // binomial sd 0.023
  // A sample of rain only keeps its rain (its dry version would be empty).
  Sample all_rain = s;
  std::fill(all_rain.label.begin(), all_rain.label.end(), kLabelRain);
  opt.dry_p = 1;
  std::mt19937_64 rng(3);
  EXPECT_EQ(make_train_sample(all_rain, opt, rng).events, int64_t(s.size()));
  opt.dry_p = 1.5;
  EXPECT_THROW(make_train_sample(s, opt, rng), c10::Error);
}

TEST(Augment, CollateConcatenatesWithOffsets) {
  std::mt19937_64 rng(1);
  AugmentOptions opt;
  const TrainSample a = make_train_sample(random_sample(300, 5), opt, rng);
  const TrainSample b = make_train_sample(random_sample(200, 6), opt, rng);
  const TrainBatch batch = collate({a, b});
  ASSERT_EQ(batch.size(), 2);
  EXPECT_EQ(batch.offset[0].item<int64_t>(), a.feat.size(0));
  EXPECT_EQ(batch.offset[1].item<int64_t>(), a.feat.size(0) + b.feat.size(0));
  EXPECT_EQ(batch.events, 500);
  EXPECT_TRUE(torch::equal(batch.feat.slice(0, a.feat.size(0)), b.feat));
}

}  // namespace
}  // namespace premamba
