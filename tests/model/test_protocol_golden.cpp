// The official test protocol (pre-sample, fragments, summed softmax, per-event prediction)
// against the golden test files, fed the official random choices (pre-sample pick, fragment
// members, stage-1 order permutations). Batch cases run the protocol once per sample (as the
// official tester, which only runs B = 1) into one concatenated pre-sampled set.
#include <fstream>
#include <nlohmann/json.hpp>

#include "golden_support.hpp"
#include "premamba/derain.hpp"

using namespace premamba;
using namespace premamba::testing;

TEST(ProtocolGolden, FragmentsProbSumAndPredictions) {
  PreMamba model = official_model();
  for (const auto& c : golden_cases()) {
    SCOPED_TRACE(c);
    const auto in = golden_arrays(c, "input");
    const auto t = golden_arrays(c, "test");
    const nlohmann::json meta =
        nlohmann::json::parse(std::ifstream(golden_dir() + "/" + c + "_meta.json"));
    const torch::Tensor coord = official_coord(in);
    const torch::Tensor pre = t.at("presample_event_id").to(torch::kInt64);
    const int64_t nf = t.at("n_fragments").item<int64_t>();
    // Pre-sampled blocks per sample (one block for B = 1).
    std::vector<int64_t> block_end = {pre.size(0)};
    std::vector<int64_t> frag_sample(size_t(nf), 0);
    if (meta["test"].contains("presample_offset")) {
      block_end = meta["test"]["presample_offset"].get<std::vector<int64_t>>();
      frag_sample = meta["test"]["fragment_sample"].get<std::vector<int64_t>>();
    }
    torch::Tensor prob_sum = torch::zeros({pre.size(0), 2});
    for (int64_t i = 0; i < nf; ++i) {
      const std::string f = "frag" + std::to_string(i);
      const int64_t s = frag_sample[size_t(i)];
      const int64_t begin = s ? block_end[size_t(s - 1)] : 0, end = block_end[size_t(s)];
      const torch::Tensor pr = t.at(f + "_stage1_order_perm").to(torch::kInt64);
      OrderPermutation perm;
      perm.fixed = std::vector<int64_t>(pr.data_ptr<int64_t>(), pr.data_ptr<int64_t>() + 4);
      std::vector<torch::Tensor> logits;
      const torch::Tensor local = t.at(f + "_index").to(torch::kInt64) - begin;
      prob_sum.slice(0, begin, end) +=
          run_fragments(model, coord, in.at("p"), in.at("tn"), pre.slice(0, begin, end), {local},
                        {}, perm, &logits);
      EXPECT_TRUE(all_close(logits[0], t.at(f + "_seg_logits"))) << f;
    }
    EXPECT_TRUE(all_close(prob_sum, t.at("prob_sum")));
    const torch::Tensor inverse = t.at("inverse").to(torch::kInt64);
    const torch::Tensor pred = prob_sum.argmax(1).index_select(0, inverse).to(torch::kInt8);
    EXPECT_EQ((pred != t.at("pred_event").to(torch::kInt8)).sum().item<int64_t>(), 0);
    // The official metric on the current window (tn == 0): SR, NR, DA as the meta records them.
    const torch::Tensor seg = t.at("origin_segment").to(torch::kInt64),
                        tn = t.at("origin_tn").to(torch::kInt64);
    const torch::Tensor cur = tn == 0, bg = cur & (seg == 0), rain = cur & (seg == 1);
    const double sr = (bg & (pred == 0)).sum().item<double>() / bg.sum().item<double>();
    const double nr = (rain & (pred == 1)).sum().item<double>() / rain.sum().item<double>();
    if (!meta["test"].contains("presample_offset")) {  // batch case: metrics are per sample there
      EXPECT_NEAR(sr, meta["test"]["SR"].get<double>(), 1e-12);
      EXPECT_NEAR(nr, meta["test"]["NR"].get<double>(), 1e-12);
    }
  }
}
