// MultiScaleStateSpaceModelBlock against the official golden arrays (the `attn` output of the
// blocks that have one recorded), its index layout against the golden masks and a literal
// transcription of PRE_Mamba.py:101-143, and the layout's argument checks.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <chrono>
#include <random>

#include "golden_support.hpp"
#include "premamba/checkpoint.hpp"
#include "premamba/mssm.hpp"

namespace {

using namespace premamba;
using premamba::testing::all_close;
using premamba::testing::golden_arrays;
using premamba::testing::golden_cases;
using premamba::testing::synthetic_checkpoint;

torch::Tensor inverse_of(const torch::Tensor& order) {  // [n] -> [n], inverse[order] = arange
  torch::Tensor inv = torch::empty_like(order);
  inv.index_put_({order}, torch::arange(order.size(0), order.options()));
  return inv;
}

/// One recorded block: its input x (before norm1) is `residual + cpe_out`, as Block.forward
/// (PRE_Mamba.py:292-299) computes it.
struct GoldenBlock {
  const char* part;      // golden file part
  const char* name;      // array prefix, e.g. "enc0.block0"
  const char* residual;  // the array holding the block's input feat
  const char* key;       // checkpoint prefix of the block
  int64_t order_row;     // block i of a stage uses row i % 4
};

const GoldenBlock kBlocks[] = {
    {"single_stage0", "enc0.block0", "stdf_out", "backbone.enc.enc0.block0", 0},
    {"single_dec", "dec0.block0", "dec0.up__feat", "backbone.dec.dec0.block0", 0},
};

void check_golden_block(const std::string& c, const GoldenBlock& g, bool* ran) {
  const auto arrays = golden_arrays(c, g.part);
  const std::string p = std::string(g.name) + "__";
  if (!arrays.count(p + "attn_out") || !arrays.count(g.residual)) return;  // not recorded here
  *ran = true;
  SCOPED_TRACE(c + " " + g.name);
  const auto in = golden_arrays(c, "single_in");
  const Checkpoint& ck = synthetic_checkpoint();

  // Block input and norm1 (PRE_Mamba.py:293-297).
  const torch::Tensor x = arrays.at(g.residual) + arrays.at(p + "cpe_out");  // [n, 16]
  const int64_t C = x.size(1);
  const torch::Tensor* w1 = ck.find(std::string(g.key) + ".norm1.0.weight");
  const torch::Tensor* b1 = ck.find(std::string(g.key) + ".norm1.0.bias");
  ASSERT_TRUE(w1 && b1);
  const torch::Tensor x_norm = torch::layer_norm(x, {C}, *w1, *b1, 1e-5);

  // Layout of order row k.
  const torch::Tensor order = in.at("serialized_order")[g.order_row].to(torch::kInt64);
  const torch::Tensor bt = in.at("bt").to(torch::kInt64);  // float in the official code, .int()
  const torch::Tensor offset = in.at("offset").to(torch::kInt64);
  const MssmSequences seq = mssm_sequences(order, inverse_of(order), bt, offset, 5);
  EXPECT_TRUE(torch::equal(seq.multi_mask.to(torch::kUInt8), arrays.at(p + "mssm_multi_mask")))
      << "multi_mask";
  EXPECT_TRUE(torch::equal(seq.single_mask.to(torch::kUInt8), arrays.at(p + "mssm_single_mask")))
      << "single_mask";
  EXPECT_TRUE(torch::equal(seq.tn_inverse, arrays.at(p + "mssm_tn_inverse").to(torch::kInt64)))
      << "tn_inverse";
  // single_shape is the padded single tensor's (BT, BT_L, C).
  const torch::Tensor shape = arrays.at(p + "mssm_single_shape");
  EXPECT_EQ(shape[0].item<int64_t>(), seq.BT);
  EXPECT_EQ(shape[1].item<int64_t>(), seq.BT_L);
  EXPECT_EQ(shape[2].item<int64_t>(), C);

  MultiScaleStateSpaceModelBlock block(C, 5, g.order_row);
  load_into(*block, ck, std::string(g.key) + ".attn.");  // strict: every mamba.* key used
  torch::NoGradGuard no_grad;
  const auto t0 = std::chrono::steady_clock::now();
  const torch::Tensor out = block->forward(x_norm, seq);
  const double ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  const torch::Tensor want = arrays.at(p + "attn_out");
  EXPECT_TRUE(all_close(out, want, 1e-4, 1e-4));
  const double err = (out - want).abs().max().item<double>();
  std::cout << "[ mssm     ] " << c << " " << g.name << ": n " << seq.n << ", B " << seq.B << ", L "
            << seq.L << ", BT_L " << seq.BT_L << ", max abs err " << err << " (max |want| "
            << want.abs().max().item<double>() << "), " << ms << " ms\n";

  // The convenience overload builds the same layout.
  const torch::Tensor out2 = block->forward(x_norm, order, inverse_of(order), bt, offset);
  EXPECT_TRUE(torch::equal(out, out2));
}

TEST(MssmGolden, BlockOutputsMatchOfficial) {
  bool any = false;
  for (const auto& c : golden_cases())
    for (const auto& g : kBlocks) check_golden_block(c, g, &any);
  if (!any) GTEST_SKIP() << "no golden case records an MSSM block output";
}

/// The official layout code (PRE_Mamba.py:101-143), transcribed literally with tensor ops.
struct LiteralLayout {
  torch::Tensor multi_mask, single_mask, sptn_inds, tn_inverse;
};
LiteralLayout literal_layout(const torch::Tensor& order, const torch::Tensor& bt,
                             const torch::Tensor& offset) {
  LiteralLayout r;
  const torch::Tensor bt_count = torch::bincount(bt);
  const torch::Tensor b_count = torch::diff(offset, 1, 0, torch::zeros({1}, torch::kInt64));
  const int64_t B = b_count.size(0), BT = bt_count.size(0);
  const int64_t L = b_count.max().item<int64_t>(), BT_L = bt_count.max().item<int64_t>();
  r.multi_mask = (torch::arange(L).unsqueeze(0).expand({B, -1}) < b_count.unsqueeze(1)).reshape(-1);
  r.single_mask =
      (torch::arange(BT_L).unsqueeze(0).expand({BT, -1}) < bt_count.unsqueeze(1)).reshape(-1);
  const torch::Tensor space_bt = bt.index_select(0, order);
  std::vector<torch::Tensor> parts;
  for (int64_t w = 0; w < BT; ++w) parts.push_back(torch::nonzero(space_bt == w).squeeze(1));
  r.sptn_inds = torch::cat(parts);
  r.tn_inverse = torch::argsort(r.sptn_inds);
  return r;
}

/// A random batch: B elements of random sizes, G windows each (all present), a random
/// serialized order that keeps batch elements contiguous.
struct RandomBatch {
  torch::Tensor order, bt, offset;
};
RandomBatch random_batch(int64_t B, int64_t G, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::vector<int64_t> order, bt, offset;
  int64_t start = 0;
  for (int64_t b = 0; b < B; ++b) {
    const int64_t m = G + int64_t(rng() % 40);
    std::vector<int64_t> perm(static_cast<size_t>(m));
    for (int64_t i = 0; i < m; ++i) perm[size_t(i)] = start + i;
    std::shuffle(perm.begin(), perm.end(), rng);
    order.insert(order.end(), perm.begin(), perm.end());
    for (int64_t i = 0; i < m; ++i) bt.push_back(b * G + (i < G ? i : int64_t(rng() % G)));
    start += m;
    offset.push_back(start);
  }
  auto t = [](const std::vector<int64_t>& v) { return torch::tensor(v, torch::kInt64); };
  return {t(order), t(bt), t(offset)};
}

TEST(MssmLayout, MatchesLiteralTranscription) {
  for (uint64_t seed = 0; seed < 20; ++seed) {
    const int64_t B = 1 + int64_t(seed % 3), G = 5;
    const RandomBatch r = random_batch(B, G, seed);
    const MssmSequences s = mssm_sequences(r.order, inverse_of(r.order), r.bt, r.offset, G);
    const LiteralLayout lit = literal_layout(r.order, r.bt, r.offset);
    EXPECT_TRUE(torch::equal(s.multi_mask, lit.multi_mask)) << seed;
    EXPECT_TRUE(torch::equal(s.single_mask, lit.single_mask)) << seed;
    EXPECT_TRUE(torch::equal(s.sptn_inds, lit.sptn_inds)) << seed;
    EXPECT_TRUE(torch::equal(s.tn_inverse, lit.tn_inverse)) << seed;
    // The composed gathers agree with the official chain of masks and permutations:
    // multi rows = nonzero(multi_mask)[sp_inverse], single rows =
    // nonzero(single_mask)[tn_inverse][sp_inverse].
    const torch::Tensor inv = inverse_of(r.order);
    const torch::Tensor mrows = torch::nonzero(lit.multi_mask).squeeze(1);
    const torch::Tensor srows = torch::nonzero(lit.single_mask).squeeze(1);
    EXPECT_TRUE(torch::equal(s.multi_row_of_point, mrows.index_select(0, inv))) << seed;
    EXPECT_TRUE(torch::equal(s.single_row_of_point,
                             srows.index_select(0, lit.tn_inverse).index_select(0, inv)))
        << seed;
  }
}

TEST(MssmLayout, EmptyWindowIsAPaddingSequence) {
  // Window 4 of the only batch element is empty: the official code would size the masks for 4
  // windows and fail to reshape into 5; here window 4 is an all-padding single sequence.
  const torch::Tensor order = torch::tensor({2, 0, 3, 1}, torch::kInt64);
  const torch::Tensor bt = torch::tensor({0, 1, 1, 3}, torch::kInt64);
  const MssmSequences s =
      mssm_sequences(order, inverse_of(order), bt, torch::tensor({4}, torch::kInt64), 5);
  EXPECT_EQ(s.BT, 5);
  EXPECT_EQ(s.BT_L, 2);
  EXPECT_TRUE(torch::equal(s.single_mask.to(torch::kInt64),
                           torch::tensor({1, 0, 1, 1, 0, 0, 1, 0, 0, 0}, torch::kInt64)));
  // space_bt = bt[order] = (1, 0, 3, 1): window 0 -> position 1, window 1 -> 0, 3, window 3 -> 2.
  EXPECT_TRUE(torch::equal(s.sptn_inds, torch::tensor({1, 0, 3, 2}, torch::kInt64)));
  EXPECT_TRUE(torch::equal(s.tn_inverse, torch::tensor({1, 0, 3, 2}, torch::kInt64)));
}

TEST(MssmLayout, RejectsInconsistentArguments) {
  const torch::Tensor order = torch::tensor({1, 0, 3, 2}, torch::kInt64);
  const torch::Tensor inv = inverse_of(order);
  const torch::Tensor bt = torch::tensor({0, 1, 5, 6}, torch::kInt64);
  const torch::Tensor off = torch::tensor({2, 4}, torch::kInt64);
  EXPECT_NO_THROW(mssm_sequences(order, inv, bt, off, 5));
  EXPECT_THROW(mssm_sequences(order, order.flip(0), bt, off, 5), c10::Error);  // not the inverse
  EXPECT_THROW(mssm_sequences(order, inv, bt, torch::tensor({4}, torch::kInt64), 5),
               c10::Error);  // bt >= B*G
  EXPECT_THROW(mssm_sequences(order, inv, bt, torch::tensor({2, 5}, torch::kInt64), 5),
               c10::Error);  // n mismatch
  EXPECT_THROW(mssm_sequences(order, inv, bt, torch::tensor({3, 4}, torch::kInt64), 5),
               c10::Error);  // mixes batches
  EXPECT_THROW(mssm_sequences(order, inv, bt.narrow(0, 0, 3), off, 5), c10::Error);
  EXPECT_THROW(mssm_sequences(order, inv, -bt, off, 5), c10::Error);
}

TEST(MssmBlock, PaddingRowsReachTheLastRealRowsOnly) {
  // B = 2 of unequal size: the shorter element's multi padding (LN(0) = beta after the norm) is
  // seen by its last 2 real rows through the k5 convolution, so running it alone changes exactly
  // those rows (README "The batch case"). The largest window lies in the shorter element, so the
  // single sequences are padded alike in both runs.
  const int64_t C = 16, G = 5;
  const std::vector<std::vector<int64_t>> windows = {{12, 2, 2, 2, 2}, {5, 5, 5, 5, 5}};
  std::mt19937_64 rng(5);
  std::vector<int64_t> order_v, bt_v, offset_v;
  for (int64_t b = 0; b < 2; ++b) {
    const int64_t start = offset_v.empty() ? 0 : offset_v.back();
    std::vector<int64_t> perm;
    for (int64_t w = 0; w < G; ++w)
      for (int64_t i = 0; i < windows[size_t(b)][size_t(w)]; ++i) {
        perm.push_back(start + int64_t(perm.size()));
        bt_v.push_back(b * G + w);
      }
    offset_v.push_back(start + int64_t(perm.size()));
    std::shuffle(perm.begin(), perm.end(), rng);
    order_v.insert(order_v.end(), perm.begin(), perm.end());
  }
  const torch::Tensor order = torch::tensor(order_v, torch::kInt64),
                      bt = torch::tensor(bt_v, torch::kInt64);
  const int64_t m = offset_v[0], n = offset_v[1];  // m = 20 < n - m = 25

  torch::manual_seed(3);
  MultiScaleStateSpaceModelBlock block(C, G, 0);
  torch::NoGradGuard no_grad;
  for (auto& p : block->parameters()) p.uniform_(-0.5, 0.5);
  block->mamba->norm->bias.fill_(0.3);  // a visible beta
  const torch::Tensor feat = torch::randn({n, C});
  const torch::Tensor both =
      block->forward(feat, order, inverse_of(order), bt, torch::tensor(offset_v, torch::kInt64));
  const torch::Tensor sub_order = order.narrow(0, 0, m);
  const torch::Tensor alone = block->forward(feat.narrow(0, 0, m), sub_order, inverse_of(sub_order),
                                             bt.narrow(0, 0, m), torch::tensor({m}, torch::kInt64));
  const torch::Tensor diff = (both.narrow(0, 0, m) - alone).abs().amax(1);  // [m] per point
  const torch::Tensor diff_by_pos = diff.index_select(0, sub_order);  // [m] by serialized position
  EXPECT_GT(diff_by_pos[m - 1].item<float>(), 1e-4);
  EXPECT_GT(diff_by_pos[m - 2].item<float>(), 1e-4);
  EXPECT_LT(diff_by_pos.narrow(0, 0, m - 2).max().item<float>(), 1e-5);  // summation order only
}

}  // namespace
