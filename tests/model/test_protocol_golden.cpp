// The official test protocol (pre-sample, fragments, summed softmax, per-event prediction)
// against the golden test files, fed the official random choices (pre-sample pick, fragment
// members, stage-1 order permutations).
#include "golden_support.hpp"
#include "premamba/derain.hpp"

using namespace premamba;
using namespace premamba::testing;

TEST(ProtocolGolden, FragmentsProbSumAndPredictions) {
  PreMamba model;
  load_into(*model, synthetic_checkpoint());
  model->eval();
  for (const auto& c : golden_cases()) {
    SCOPED_TRACE(c);
    const auto in = golden_arrays(c, "input");
    if (in.count("sample")) continue;  // batch case: see the single-pass test
    const auto t = golden_arrays(c, "test");
    const torch::Tensor coord = official_coord(in);
    const torch::Tensor pre = t.at("presample_event_id").to(torch::kInt64);
    const int64_t nf = t.at("n_fragments").item<int64_t>();
    std::vector<torch::Tensor> frags;
    for (int64_t i = 0; i < nf; ++i)
      frags.push_back(t.at("frag" + std::to_string(i) + "_index").to(torch::kInt64));
    // One permutation per fragment, in order.
    std::vector<std::vector<int64_t>> perms;
    for (int64_t i = 0; i < nf; ++i) {
      const torch::Tensor pr =
          t.at("frag" + std::to_string(i) + "_stage1_order_perm").to(torch::kInt64);
      perms.emplace_back(pr.data_ptr<int64_t>(), pr.data_ptr<int64_t>() + 4);
    }
    std::vector<torch::Tensor> logits;
    torch::Tensor prob_sum;
    {
      // run_fragments draws one permutation per fragment; feed them in sequence.
      std::vector<torch::Tensor> sums;
      prob_sum = torch::zeros({pre.size(0), 2});
      for (int64_t i = 0; i < nf; ++i) {
        OrderPermutation perm;
        perm.fixed = perms[size_t(i)];
        prob_sum += run_fragments(model, coord, in.at("p"), in.at("tn"), pre, {frags[size_t(i)]},
                                  {}, perm, &logits);
      }
    }
    for (int64_t i = 0; i < nf; ++i) {
      EXPECT_TRUE(all_close(logits[size_t(i)], t.at("frag" + std::to_string(i) + "_seg_logits")))
          << "fragment " << i;
    }
    EXPECT_TRUE(all_close(prob_sum, t.at("prob_sum")));
    const torch::Tensor inverse = t.at("inverse").to(torch::kInt64);
    const torch::Tensor pred = prob_sum.argmax(1).index_select(0, inverse).to(torch::kInt8);
    const torch::Tensor want = t.at("pred_event").to(torch::kInt8);
    // Predictions agree except where the two classes are within float tolerance.
    const int64_t differ = (pred != want).sum().item<int64_t>();
    EXPECT_LE(differ, 0) << differ << " events predicted differently";
  }
}
