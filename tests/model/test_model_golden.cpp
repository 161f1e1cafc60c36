// The whole network against the official model's golden single pass, end to end: every block's
// output, pooling and unpooling state, and the logits, for every case in the golden folder.
#include <fstream>
#include <nlohmann/json.hpp>

#include "golden_support.hpp"
#include "premamba/pre_mamba.hpp"
#include "premamba/train.hpp"

using namespace premamba;
using namespace premamba::testing;

namespace {
/// The golden arrays of one case's single pass, by stage.
struct SinglePassArrays {
  explicit SinglePassArrays(const std::string& c)
      : in(golden_arrays(c, "single_in")),
        stage0(golden_arrays(c, "single_stage0")),
        stage1(golden_arrays(c, "single_stage1")),
        dec(golden_arrays(c, "single_dec")) {}
  std::map<std::string, torch::Tensor> in, stage0, stage1, dec;
};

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
    const SinglePassArrays g(c);
    const auto &in = g.in, &s0 = g.stage0, &s1 = g.stage1, &dec = g.dec;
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
    // The official objective on these logits and the golden labels: the loss terms the meta
    // records (issue 14, item 26: never compared). The official frequency term is the error rate
    // (FrequencyMode::Official); CE is the mean over the labelled points.
    const nlohmann::json meta =
        nlohmann::json::parse(std::ifstream(golden_dir() + "/" + c + "_meta.json"));
    const torch::Tensor target = in.at("segment").to(torch::kInt64);
    LossOptions lo;
    lo.frequency = FrequencyMode::Official;
    const LossTerms lt =
        training_loss(logits, target, in.at("serialized_order")[0].to(torch::kInt64),
                      in.at("offset").to(torch::kInt64), lo, (target >= 0).sum().item<int64_t>(),
                      in.at("offset").numel());
    const auto& want = meta["single"];
    EXPECT_NEAR(lt.ce, want["ce_loss"].get<double>(), 1e-5);
    EXPECT_NEAR(lt.frequency_official, want["frequency_loss"].get<double>(), 1e-6);
    // The official total is CE + the (constant) frequency value; our `total` carries only the
    // differentiable terms, so the official frequency term adds nothing to it.
    EXPECT_NEAR(lt.ce + lt.frequency_official, want["loss"].get<double>(), 1e-5);
    EXPECT_NEAR(lt.total.item<double>(), lt.ce, 1e-6);
  }
}

namespace {
/// A stage's PointState from golden arrays (geometry only; features are set per test).
PointState stage_state(const torch::Tensor& grid, const torch::Tensor& batch,
                       const torch::Tensor& tn, const torch::Tensor& code,
                       const torch::Tensor& order) {
  PointState p;
  p.grid_coord = grid.to(torch::kInt64);
  p.batch = batch.to(torch::kInt64);
  p.tn = tn.flatten().to(torch::kInt64);
  p.bt = window_major_index(p.tn, p.batch);
  p.offset = torch::bincount(p.batch).cumsum(0);
  p.serial.code = code.to(torch::kInt64);
  p.serial.order = order.to(torch::kInt64);
  p.serial.inverse = torch::empty_like(p.serial.order);
  for (int64_t r = 0; r < p.serial.order.size(0); ++r)
    p.serial.inverse[r].index_put_({p.serial.order[r]}, torch::arange(p.serial.order.size(1)));
  return p;
}
}  // namespace

// Each block fed the golden input of its stage (the previous block's golden output), so that an
// error is pinned to one block instead of accumulating through the network.
TEST(ModelGolden, EveryBlockFedTheGoldenInputOfItsStage) {
  torch::NoGradGuard no_grad;
  PreMamba model = official_model();
  for (const auto& c : golden_cases()) {
    SCOPED_TRACE(c);
    const SinglePassArrays g(c);
    const auto &in = g.in, &s0 = g.stage0, &s1 = g.stage1, &dec = g.dec;
    PointState p0 = stage_state(in.at("grid_coord"), in.at("batch"), in.at("tn"),
                                in.at("serialized_code"), in.at("serialized_order"));
    auto run_block = [&](Block& b, PointState& p, const torch::Tensor& feat,
                         const torch::Tensor& sparse, const torch::Tensor& want,
                         const std::string& name) {
      p.feat = feat;
      p.sparse_feat = sparse;
      b->forward(p);
      EXPECT_TRUE(all_close(p.feat, want)) << name;
    };
    run_block(model->enc0[0], p0, s0.at("stdf_out"), s0.at("stdf_out"), s0.at("enc0.block0__out"),
              "enc0.block0");
    run_block(model->enc0[1], p0, s0.at("enc0.block0__out"), s0.at("enc0.block0__out"),
              s0.at("enc0.block1__out"), "enc0.block1");
    PointState p1 = stage_state(s1.at("enc1.down__grid_coord"), s1.at("enc1.down__batch"),
                                s1.at("enc1.down__tn"), s1.at("enc1.down__serialized_code"),
                                s1.at("enc1.down__serialized_order"));
    torch::Tensor prev = s1.at("enc1.down__feat");
    for (int i = 0; i < 4; ++i) {
      const torch::Tensor want = s1.at("enc1.block" + std::to_string(i) + "__out");
      run_block(model->enc1[size_t(i)], p1, prev, prev, want, "enc1.block" + std::to_string(i));
      prev = want;
    }
    run_block(model->dec0[0], p0, dec.at("dec0.up__feat"), dec.at("dec0.up__sparse_conv_features"),
              dec.at("dec0.block0__out"), "dec0.block0");
    run_block(model->dec0[1], p0, dec.at("dec0.block0__out"), dec.at("dec0.block0__out"),
              dec.at("dec0.block1__out"), "dec0.block1");
    EXPECT_TRUE(
        all_close(model->seg_head->forward(dec.at("dec0.block1__out")), dec.at("seg_logits")))
        << "head";
  }
}
