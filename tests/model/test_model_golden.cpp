// The whole network against the official model's golden single pass, end to end: every block's
// output, pooling and unpooling state, and the logits, for every case in the golden folder.
#include "golden_support.hpp"
#include "premamba/model.hpp"

using namespace premamba;
using namespace premamba::testing;

namespace {
PreMamba official_model() {
  PreMamba m;
  load_into(*m, synthetic_checkpoint());
  m->eval();
  return m;
}
}  // namespace

TEST(ModelGolden, LoadsTheOfficialCheckpointStrictly) {
  PreMamba m = official_model();
  int64_t n = 0;
  for (const auto& p : m->parameters()) n += p.numel();
  EXPECT_EQ(n, 264632);
}

TEST(ModelGolden, SinglePassEndToEnd) {
  torch::NoGradGuard no_grad;
  PreMamba model = official_model();
  for (const auto& c : golden_cases()) {
    SCOPED_TRACE(c);
    const auto in = golden_arrays(c, "single_in");
    const auto s0 = golden_arrays(c, "single_stage0");
    const auto s1 = golden_arrays(c, "single_stage1");
    const auto dec = golden_arrays(c, "single_dec");
    OrderPermutation perm;
    const torch::Tensor want_perm = s1.at("enc1.down__order_perm").to(torch::kInt64);
    perm.fixed =
        std::vector<int64_t>(want_perm.data_ptr<int64_t>(), want_perm.data_ptr<int64_t>() + 4);
    ForwardTrace tr;
    const torch::Tensor logits =
        model->forward(in.at("feat"), in.at("grid_coord"), in.at("tn"), in.at("offset"), perm, &tr);
    EXPECT_TRUE(all_close(tr.stdf_out, s0.at("stdf_out"))) << "stdf";
    ASSERT_EQ(tr.block_out.size(), 8u);
    EXPECT_TRUE(all_close(tr.block_out[0], s0.at("enc0.block0__out"))) << "enc0.block0";
    EXPECT_TRUE(all_close(tr.block_out[1], s0.at("enc0.block1__out"))) << "enc0.block1";
    // Pooling state: exact integers, features within tolerance.
    EXPECT_TRUE(
        torch::equal(tr.pooling_inverse, s1.at("enc1.down__pooling_inverse").to(torch::kInt64)));
    EXPECT_TRUE(
        torch::equal(tr.stage1.grid_coord, s1.at("enc1.down__grid_coord").to(torch::kInt64)));
    EXPECT_TRUE(
        torch::equal(tr.stage1.serial.code, s1.at("enc1.down__serialized_code").to(torch::kInt64)));
    EXPECT_TRUE(torch::equal(tr.stage1.serial.order,
                             s1.at("enc1.down__serialized_order").to(torch::kInt64)));
    EXPECT_TRUE(torch::equal(tr.stage1.bt, s1.at("enc1.down__bt").to(torch::kInt64)));
    EXPECT_EQ(tr.stage1.serial.depth, s1.at("enc1.down__serialized_depth").item<int64_t>());
    EXPECT_TRUE(all_close(tr.pooled_feat, s1.at("enc1.down__feat"))) << "pooled feat";
    for (int i = 0; i < 4; ++i)
      EXPECT_TRUE(
          all_close(tr.block_out[2 + size_t(i)], s1.at("enc1.block" + std::to_string(i) + "__out")))
          << "enc1.block" << i;
    EXPECT_TRUE(all_close(tr.unpool_feat, dec.at("dec0.up__feat"))) << "unpool feat";
    EXPECT_TRUE(all_close(tr.unpool_sparse, dec.at("dec0.up__sparse_conv_features")))
        << "unpool sparse";
    EXPECT_TRUE(all_close(tr.block_out[6], dec.at("dec0.block0__out"))) << "dec0.block0";
    EXPECT_TRUE(all_close(tr.block_out[7], dec.at("dec0.block1__out"))) << "dec0.block1";
    EXPECT_TRUE(all_close(logits, dec.at("seg_logits"))) << "logits";
  }
}
