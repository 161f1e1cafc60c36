// FLOP counting (premamba/flops.hpp): the ops count what they compute, and the whole network's
// measured multiply-adds equal an independent count from the architecture's shapes.
#include <gtest/gtest.h>

#include "golden_support.hpp"
#include "premamba/cloud.hpp"
#include "premamba/engine.hpp"
#include "premamba/flops.hpp"
#include "premamba/ops/selective_scan.hpp"
#include "premamba/ops/submanifold_conv.hpp"
#include "premamba/pre_mamba.hpp"

using namespace premamba;
using namespace premamba::testing;

TEST(Flops, CountOnlyInsideAScopeAndRestoreTheOuterOne) {
  EXPECT_EQ(active_flop_count(), nullptr);
  flops::linear(10, 4, 8, true);  // nobody listens: no effect, no crash
  FlopCount outer, inner;
  {
    FlopScope a(outer);
    flops::linear(10, 4, 8, true);
    {
      FlopScope b(inner);
      flops::elementwise(100, 3);
    }
    flops::layer_norm(7);
  }
  EXPECT_EQ(active_flop_count(), nullptr);
  EXPECT_DOUBLE_EQ(outer.linear, 2 * 10 * 4 * 8 + 10 * 8);
  EXPECT_DOUBLE_EQ(outer.macs, 10 * 4 * 8);
  EXPECT_DOUBLE_EQ(outer.norm, 35);
  EXPECT_DOUBLE_EQ(outer.elementwise, 0);
  EXPECT_DOUBLE_EQ(inner.elementwise, 300);
  EXPECT_DOUBLE_EQ(outer.total(), outer.linear + outer.norm);
}

TEST(Flops, SubmanifoldConvCountsItsActivePairs) {
  // A 3-site line plus an isolated site: pairs = 4 centres + 2 * 2 neighbours along x.
  const torch::Tensor coord =
      torch::tensor({0, 0, 0, 1, 0, 0, 2, 0, 0, 9, 9, 9}, torch::kInt64).view({4, 3});
  const torch::Tensor batch = torch::zeros({4}, torch::kInt64);
  const KernelMap kmap(batch, coord);
  ASSERT_EQ(kmap.pair_count(), 8);
  const torch::Tensor x = torch::randn({4, 3});
  const torch::Tensor w = torch::randn({5, 3, 3, 3, 3});
  const torch::Tensor b = torch::randn({5});
  FlopCount fc;
  {
    FlopScope scope(fc);
    ops::submanifold_conv3d(x, kmap, w, b);
  }
  EXPECT_DOUBLE_EQ(fc.macs, 8 * 3 * 5);
  EXPECT_DOUBLE_EQ(fc.sparse_conv, 2 * 8 * 3 * 5 + 4 * 5);
}

TEST(Flops, SelectiveScanCountsEveryStateAndStep) {
  const int64_t Bt = 2, D = 3, L = 7, N = 4;
  FlopCount fc;
  {
    FlopScope scope(fc);
    ops::selective_scan(torch::randn({Bt, D, L}), torch::randn({Bt, D, L}), -torch::rand({D, N}),
                        torch::randn({Bt, N, L}), torch::randn({Bt, N, L}), torch::randn({D}),
                        torch::randn({Bt, D, L}), torch::randn({D}), true);
  }
  EXPECT_DOUBLE_EQ(fc.macs, double(Bt * D * L * N * 2));
  EXPECT_DOUBLE_EQ(fc.scan, double(Bt * D * L * (7 * N + 6)));
}

namespace {
/// Multiply-adds of one Block on n points of C channels from the architecture alone:
/// cpe (sparse conv over `pairs`, Linear), MS3M (PRE_Mamba.py / mssm.py shapes), MLP. The
/// single-sequence work runs on S rows: the reference's padded sequences (S = 5 x the largest
/// window for every single op, and the x half of in_proj recomputed on them), or the fast
/// engine's real rows (S = n, in_proj_single on the real rows, the x projection shared with the
/// multi sequence) with adapt_up on U rows (the real rows plus the halo it recomputes).
/// The multi sequence runs on M rows: the reference's B x L padded rows (L the longest sample),
/// the fast engine's n real ones.
struct SingleRows {
  double S, up;
  bool padded;
};
double block_macs(double n, double C, double pairs, const SingleRows& r, double M) {
  const double Di = 2 * C, R = std::ceil(C / 16), N = 16, k = 5;
  const double cpe = pairs * C * C + n * C * C;
  const double proj = r.padded ? M * C * 2 * Di + 2 * r.S * C * Di  // in_proj; x half + single
                               : n * C * 3 * Di;                    // one C -> 3 Di product
  const double mssm = proj + M * Di * k                             // conv1d (depthwise)
                      + r.S * Di * k                                // conv1d_single
                      + r.up * 2 * Di * k                  // adapt_up (Di -> 2 Di, groups Di)
                      + r.S * Di * 2 * k                   // adapt_down (2 Di -> Di, groups Di)
                      + M * Di * (R + 2 * N) + M * R * Di  // x_proj, dt_proj
                      + M * Di * N * 2                     // scan
                      + M * Di * C;                        // out_proj
  const double mlp = 2 * n * C * 4 * C;
  return cpe + mssm + mlp;
}
/// B x (points of the longest sample) of a stage with samples `batch`.
double padded_rows(const torch::Tensor& batch) {
  const torch::Tensor counts = torch::bincount(batch.flatten().to(torch::kInt64));
  return double(counts.size(0) * counts.max().item<int64_t>());
}
/// Single-sequence rows of a stage with windows `tn` of samples `batch` under either engine: one
/// sequence per (sample, window), the reference padding all B x 5 to the longest.
SingleRows single_rows(const torch::Tensor& tn, const torch::Tensor& batch, bool padded) {
  const int64_t B = batch.max().item<int64_t>() + 1;
  const torch::Tensor key = batch.flatten().to(torch::kInt64) * 5 + tn.flatten().to(torch::kInt64);
  const torch::Tensor counts = torch::bincount(key, {}, 5 * B);
  const int64_t BT_L = counts.max().item<int64_t>();
  if (padded) return {5.0 * double(B * BT_L), 5.0 * double(B * BT_L), true};
  double up = 0, n = 0;
  for (int64_t w = 0; w < 5 * B; ++w) {  // adapt_up on the ranks and the 2 padded ones after
    const int64_t cnt = counts[w].item<int64_t>();
    n += double(cnt);
    if (cnt > 0) up += double(std::min(cnt + 2, BT_L));
  }
  return {n, up, false};
}
}  // namespace

TEST(Flops, WholeNetworkMatchesTheArchitectureCount) {
  torch::NoGradGuard no_grad;
  PreMamba model = official_model();
  const InferenceEngine saved = inference_engine();
  for (const auto& c : golden_cases()) {
    const auto in = golden_arrays(c, "single_in");  // the batch case too (issue 14, item 22)
    const torch::Tensor offset = in.at("offset").to(torch::kInt64);
    const torch::Tensor batch0 = batch_from_offset(offset);
    // STDF convolves each sample's serialized sequence padded to the longest, in both engines:
    // B x L0 rows (n0 for B = 1).
    const double stdf_rows = padded_rows(batch0);
    for (const InferenceEngine e : {InferenceEngine::reference, InferenceEngine::fast}) {
      SCOPED_TRACE(c + " " + to_string(e));
      set_inference_engine(e);
      OrderPermutation perm;  // identity: the count does not depend on it
      ForwardTrace tr;
      FlopCount fc;
      {
        FlopScope scope(fc);
        model->forward(in.at("feat"), in.at("grid_coord"), in.at("tn"), in.at("offset"), perm, &tr);
      }
      const double n0 = double(in.at("feat").size(0)), n1 = double(tr.stage1.feat.size(0));
      const double pairs0 =
          double(KernelMap(batch0, in.at("grid_coord").to(torch::kInt64)).pair_count());
      const double pairs1 = double(KernelMap(tr.stage1.batch, tr.stage1.grid_coord).pair_count());
      const bool padded = e == InferenceEngine::reference;
      const SingleRows S0 = single_rows(in.at("tn"), batch0, padded),
                       S1 = single_rows(tr.stage1.tn, tr.stage1.batch, padded);
      const double stdf = stdf_rows * (16 * 4 * 3 + 3 + 16 * 3 + 3 + 16 * 16 * 3);
      const double M0 = padded ? padded_rows(batch0) : n0,
                   M1 = padded ? padded_rows(tr.stage1.batch) : n1;
      const double want = stdf + 4 * block_macs(n0, 16, pairs0, S0, M0) +
                          4 * block_macs(n1, 32, pairs1, S1, M1) + n0 * 16 * 32  // pooling proj
                          + n1 * 32 * 16 + n0 * 16 * 16  // unpooling proj, proj_skip
                          + n0 * 16 * 2;                 // head
      EXPECT_NEAR(fc.macs, want, 1e-9 * want);
      EXPECT_GT(fc.total(), 2 * fc.macs);  // element-wise work on top of the products
      EXPECT_GT(fc.scan, 0);
      EXPECT_GT(fc.sparse_conv, 0);
      EXPECT_GT(fc.conv1d, 0);
    }
  }
  set_inference_engine(saved);
}
