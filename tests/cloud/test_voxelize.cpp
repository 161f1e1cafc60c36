// GridSample's bookkeeping (src/cloud/voxelize.cpp) against plain definitions: cell indices by
// floor(coord / [1, 1, grid]) shifted to start at 0, and the cells in unsigned-hash order with
// their rows in input order (numpy's stable argsort of the uint64 keys).
// Breaks they catch: floor by truncation without the step down (negative coordinates), the time
// axis multiplied by 1 / grid (points on a bin edge), a radix pass whose histogram is taken from
// the wrong digit or reused across passes (the order against std::stable_sort), a lost check for
// coordinates that are not finite.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <random>
#include <vector>

#include "premamba/cloud.hpp"

using namespace premamba;

TEST(Voxelize, GridCoordinatesFloorDivideAndShift) {
  // x: floors -2, -1, 0, 0, 2 (shifted by 2); t / 0.1: 0.3 / 0.1 = 2.9999999999999996 -> 2,
  // where 0.3 * (1 / 0.1) = 3.0000000000000004 would give 3.
  const torch::Tensor coord = torch::tensor({-1.5, 7.0, 0.0, -1.0, 7.5, 0.3, -0.0, 8.0, 0.25, 0.3,
                                             9.99, 0.1, 2.0, 7.0, -0.05},
                                            torch::kFloat64)
                                  .view({5, 3});
  const torch::Tensor g = grid_coordinates(coord, 0.1);
  const std::vector<int64_t> want = {0, 0, 1, 1, 0, 3, 2, 1, 3, 2, 2, 2, 4, 0, 0};
  ASSERT_EQ(g.numel(), 15);
  for (int i = 0; i < 15; ++i) EXPECT_EQ(g.data_ptr<int64_t>()[i], want[size_t(i)]) << i;
}

TEST(Voxelize, CoordinatesThatAreNotFiniteAreNamed) {
  for (double bad : {std::nan(""), std::numeric_limits<double>::infinity(), -1e300}) {
    torch::Tensor coord = torch::zeros({4, 3}, torch::kFloat64);
    coord[2][1] = bad;
    try {
      grid_coordinates(coord, 0.1);
      ADD_FAILURE() << bad << " accepted";
    } catch (const c10::Error& e) {
      EXPECT_NE(std::string(e.what()).find("of point 2"), std::string::npos) << e.what();
    }
  }
}

TEST(Voxelize, CellsInStableUnsignedHashOrder) {
  // 30,000 points on a small grid (many per cell), negative coordinates included.
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> xy(-20.0, 40.0), t(0.0, 1.0);
  const int64_t n = 30000;
  torch::Tensor coord = torch::empty({n, 3}, torch::kFloat64);
  double* pc = coord.data_ptr<double>();
  for (int64_t i = 0; i < n; ++i)
    pc[3 * i] = xy(rng), pc[3 * i + 1] = xy(rng), pc[3 * i + 2] = t(rng);
  const VoxelCells v = voxel_cells(coord, 0.1);
  const torch::Tensor h = fnv_hash(grid_coordinates(coord, 0.1));
  const uint64_t* ph = reinterpret_cast<const uint64_t*>(h.data_ptr<int64_t>());
  std::vector<int64_t> order(static_cast<size_t>(n));
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](int64_t a, int64_t b) { return ph[a] < ph[b]; });
  ASSERT_EQ(v.sorted.numel(), n);
  for (int64_t k = 0; k < n; ++k) ASSERT_EQ(v.sorted.data_ptr<int64_t>()[k], order[size_t(k)]) << k;
  const int64_t m = v.start.numel();
  ASSERT_GT(m, 100);
  ASSERT_LT(m, n);  // cells hold several points
  int64_t covered = 0;
  for (int64_t c = 0; c < m; ++c) {
    const int64_t s = v.start.data_ptr<int64_t>()[c], cnt = v.count.data_ptr<int64_t>()[c];
    ASSERT_EQ(s, covered);
    for (int64_t k = s; k < s + cnt; ++k) {
      ASSERT_EQ(ph[order[size_t(k)]], ph[order[size_t(s)]]);
      ASSERT_EQ(v.inverse.data_ptr<int64_t>()[order[size_t(k)]], c);
    }
    if (c > 0) ASSERT_LT(ph[order[size_t(s - 1)]], ph[order[size_t(s)]]);
    covered += cnt;
  }
  EXPECT_EQ(covered, n);
}
