// Voxelization and serialization against the official model's golden files: grid coordinates,
// hash order, serialization codes and orders, bt, exactly (for every case found).
#include <array>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>

#include "golden_support.hpp"
#include "premamba/cloud.hpp"

using namespace premamba;
using namespace premamba::testing;

TEST(CloudGolden, GridCoordinatesHashOrderAndSerialization) {
  const auto cases = golden_cases();
  ASSERT_FALSE(cases.empty()) << "no golden cases in " << golden_dir();
  for (const auto& c : cases) {
    SCOPED_TRACE(c);
    const auto in = golden_arrays(c, "input");
    const auto g = golden_arrays(c, "single_in");
    const torch::Tensor coord = official_coord(in);
    const torch::Tensor event_id = g.at("event_id").to(torch::kInt64);
    const torch::Tensor want_grid = g.at("grid_coord").to(torch::kInt64);
    // Grid minimum per sample (GridSample runs on each sample before collation).
    const auto sample = in.count("sample") ? in.at("sample").to(torch::kInt64)
                                           : torch::zeros({coord.size(0)}, torch::kInt64);
    torch::Tensor grid = torch::empty({coord.size(0), 3}, torch::kInt64);
    for (int64_t s = 0; s <= sample.max().item<int64_t>(); ++s) {
      const auto rows = (sample == s).nonzero().flatten();
      grid.index_copy_(0, rows, grid_coordinates(coord.index_select(0, rows), 0.1));
    }
    EXPECT_TRUE(torch::equal(grid.index_select(0, event_id), want_grid));
    EXPECT_TRUE(all_close(coord.index_select(0, event_id), g.at("coord"), 1e-6, 1e-6));

    const torch::Tensor batch = g.at("batch").to(torch::kInt64);
    EXPECT_TRUE(torch::equal(batch, batch_from_offset(g.at("offset").to(torch::kInt64))));
    // GridSample emits points in increasing (unsigned) hash order, per sample.
    const torch::Tensor h = fnv_hash(want_grid);
    const uint64_t* ph = reinterpret_cast<const uint64_t*>(h.data_ptr<int64_t>());
    const int64_t* pb = batch.data_ptr<int64_t>();
    for (int64_t i = 1; i < h.size(0); ++i) {
      if (pb[i] == pb[i - 1]) {
        ASSERT_LT(ph[i - 1], ph[i]) << "point " << i;
      }
    }

    const Serialization s = serialize(want_grid, batch, default_curve_orders());
    EXPECT_EQ(s.depth, g.at("serialized_depth").item<int64_t>());
    EXPECT_TRUE(torch::equal(s.code, g.at("serialized_code").to(torch::kInt64)));
    EXPECT_TRUE(torch::equal(s.order, g.at("serialized_order").to(torch::kInt64)));
    const torch::Tensor ar = torch::arange(s.order.size(1), torch::kInt64);
    for (int64_t r = 0; r < 4; ++r)
      EXPECT_TRUE(torch::equal(s.inverse[r].index_select(0, s.order[r]), ar));

    const torch::Tensor bt = window_major_index(g.at("tn").flatten().to(torch::kInt64), batch);
    EXPECT_TRUE(torch::equal(bt, g.at("bt").to(torch::kInt64)));
  }
}

// The batch case runs the official test protocol per sample (the official tester is B = 1):
// its events, pre-sampled block and fragments are checked sample by sample (issue 14, item 22:
// this test skipped it).
TEST(CloudGolden, TestModeFragmentsHaveTheOfficialSizes) {
  for (const auto& c : golden_cases()) {
    SCOPED_TRACE(c);
    const auto in = golden_arrays(c, "input");
    const auto t = golden_arrays(c, "test");
    const nlohmann::json meta =
        nlohmann::json::parse(std::ifstream(golden_dir() + "/" + c + "_meta.json"));
    const torch::Tensor coord = official_coord(in);
    const torch::Tensor pre_all = t.at("presample_event_id").to(torch::kInt64);
    const torch::Tensor inv_all = t.at("inverse").to(torch::kInt64);
    const int64_t nf = t.at("n_fragments").item<int64_t>();
    // Per sample: [event rows), [pre-sampled rows) and its fragments (one sample for B = 1).
    std::vector<int64_t> event_end = {coord.size(0)}, block_end = {pre_all.size(0)},
                         frag_sample(size_t(nf), 0);
    if (in.count("sample_offset")) {
      const torch::Tensor so = in.at("sample_offset").to(torch::kInt64).contiguous();
      event_end.assign(so.data_ptr<int64_t>(), so.data_ptr<int64_t>() + so.size(0));
      block_end = meta["test"]["presample_offset"].get<std::vector<int64_t>>();
      frag_sample = meta["test"]["fragment_sample"].get<std::vector<int64_t>>();
    }
    ASSERT_EQ(event_end.size(), block_end.size());
    int64_t checked = 0;
    for (size_t smp = 0; smp < event_end.size(); ++smp) {
      SCOPED_TRACE("sample " + std::to_string(smp));
      const int64_t e0 = smp ? event_end[smp - 1] : 0, e1 = event_end[smp];
      const int64_t b0 = smp ? block_end[smp - 1] : 0, b1 = block_end[smp];
      const torch::Tensor xyz = coord.slice(0, e0, e1);
      // Step 1 keeps one event per 0.05 cell (the official random pick is given), step 2 splits
      // the kept points into count.max() fragments of one point per 0.1 cell each.
      const torch::Tensor pre = pre_all.slice(0, b0, b1) - e0;
      const VoxelCells presample = voxel_cells(xyz, 0.05);
      EXPECT_EQ(presample.start.size(0), pre.size(0));
      // Every event maps to the cell of its pre-sampled representative.
      const torch::Tensor inv = inv_all.slice(0, e0, e1) - b0;
      EXPECT_TRUE(torch::equal(presample.inverse,
                               presample.inverse.index_select(0, pre.index_select(0, inv))));
      const VoxelCells cells = voxel_cells(xyz.index_select(0, pre), 0.1);
      const auto frags = grid_sample_test(cells);
      std::vector<int64_t> mine;
      for (int64_t f = 0; f < nf; ++f)
        if (frag_sample[size_t(f)] == int64_t(smp)) mine.push_back(f);
      ASSERT_EQ(frags.size(), mine.size());
      for (size_t i = 0; i < frags.size(); ++i) {
        const std::string f = "frag" + std::to_string(mine[i]);
        EXPECT_EQ(frags[i].size(0), t.at(f + "_index").size(0));
        // Same cells, in the same (hash) order: grid coordinates agree row by row.
        EXPECT_TRUE(torch::equal(cells.grid_coord.index_select(0, frags[i]),
                                 t.at(f + "_grid_coord").to(torch::kInt64)));
        ++checked;
      }
    }
    EXPECT_EQ(checked, nf);
  }
}

TEST(Cloud, ZOrderAndHilbertKeysAreBijectiveOnSmallGrids) {
  for (int depth : {1, 2, 3}) {
    const int side = 1 << depth;
    std::set<uint64_t> z, h;
    for (int x = 0; x < side; ++x)
      for (int y = 0; y < side; ++y)
        for (int t = 0; t < side; ++t) {
          z.insert(z_order_key(x, y, t, depth));
          h.insert(hilbert_key(x, y, t, depth));
        }
    EXPECT_EQ(z.size(), size_t(side * side * side));
    EXPECT_EQ(h.size(), size_t(side * side * side));
    EXPECT_EQ(*h.rbegin(), uint64_t(side * side * side - 1));
  }
  // Hilbert neighbours: consecutive keys are adjacent cells (the curve's defining property).
  const int depth = 3, side = 8;
  std::map<uint64_t, std::array<int, 3>> at;
  for (int x = 0; x < side; ++x)
    for (int y = 0; y < side; ++y)
      for (int t = 0; t < side; ++t) at[hilbert_key(x, y, t, depth)] = {x, y, t};
  for (uint64_t k = 1; k < at.size(); ++k) {
    const auto a = at[k - 1], b = at[k];
    EXPECT_EQ(std::abs(a[0] - b[0]) + std::abs(a[1] - b[1]) + std::abs(a[2] - b[2]), 1) << k;
  }
  EXPECT_EQ(z_order_key(1, 0, 0, 1), 4u);
  EXPECT_EQ(z_order_key(0, 1, 0, 1), 2u);
  EXPECT_EQ(z_order_key(0, 0, 1, 1), 1u);
}
