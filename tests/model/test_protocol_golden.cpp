// The official test protocol (pre-sample, fragments, summed softmax, per-event prediction)
// against the golden test files, fed the official random choices (pre-sample pick, fragment
// members, stage-1 order permutations). Batch cases run the protocol once per sample (as the
// official tester, which only runs B = 1) into one concatenated pre-sampled set.
#include <gtest/gtest-spi.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "golden_support.hpp"
#include "premamba/metrics.hpp"
#include "premamba/test_protocol.hpp"

using namespace premamba;
using namespace premamba::testing;

namespace {
/// One golden case's test-protocol files: inputs, test arrays, meta, the official coordinates,
/// and where each sample's pre-sampled block and fragments are (one block for B = 1).
struct ProtocolCase {
  std::map<std::string, torch::Tensor> in, t;
  nlohmann::json meta;
  torch::Tensor coord, pre;  // [n, 3] float64; [m] pre-sampled event rows
  int64_t nf = 0;            // fragments
  std::vector<int64_t> block_end, frag_sample;
  explicit ProtocolCase(const std::string& c)
      : in(golden_arrays(c, "input")),
        t(golden_arrays(c, "test")),
        meta(nlohmann::json::parse(std::ifstream(golden_dir() + "/" + c + "_meta.json"))),
        coord(official_coord(in)),
        pre(t.at("presample_event_id").to(torch::kInt64)),
        nf(t.at("n_fragments").item<int64_t>()),
        block_end({pre.size(0)}),
        frag_sample(size_t(nf), 0) {
    if (meta["test"].contains("presample_offset")) {
      block_end = meta["test"]["presample_offset"].get<std::vector<int64_t>>();
      frag_sample = meta["test"]["fragment_sample"].get<std::vector<int64_t>>();
    }
  }
};
}  // namespace

TEST(ProtocolGolden, FragmentsProbSumAndPredictions) {
  PreMamba model = official_model();
  for (const auto& c : golden_cases()) {
    SCOPED_TRACE(c);
    const ProtocolCase pc(c);
    const auto &in = pc.in, &t = pc.t;
    const nlohmann::json& meta = pc.meta;
    const torch::Tensor &coord = pc.coord, &pre = pc.pre;
    const int64_t nf = pc.nf;
    const std::vector<int64_t>&block_end = pc.block_end, &frag_sample = pc.frag_sample;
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
    // The official metric on the current window (tn == 0), through our confusion and score: SR,
    // NR, DA and the counts as the meta records them (the official TP / GP count background kept
    // / background, TN / GN rain removed / rain). A batch case is scored pooled over its
    // samples and per sample (issue 14, item 22: the DA was never checked).
    const torch::Tensor seg = t.at("origin_segment").to(torch::kInt64).contiguous(),
                        tn = t.at("origin_tn").to(torch::kInt64).contiguous();
    const auto check_score = [&](const nlohmann::json& want, int64_t r0, int64_t r1) {
      std::vector<int8_t> label;
      std::vector<uint8_t> removed;
      for (int64_t i = r0; i < r1; ++i) {
        if (tn[i].item<int64_t>() != 0) continue;
        label.push_back(int8_t(seg[i].item<int64_t>()));
        removed.push_back(uint8_t(pred[i].item<int8_t>() == 1));
      }
      const Confusion cf = confusion(label, removed);
      const Score sc = official_score(cf);
      EXPECT_EQ(cf.bg_kept, want["TP"].get<uint64_t>());
      EXPECT_EQ(cf.bg_kept + cf.bg_removed, want["GP"].get<uint64_t>());
      EXPECT_EQ(cf.rain_removed, want["TN"].get<uint64_t>());
      EXPECT_EQ(cf.rain_kept + cf.rain_removed, want["GN"].get<uint64_t>());
      EXPECT_NEAR(sc.sr, want["SR"].get<double>(), 1e-12);
      EXPECT_NEAR(sc.nr, want["NR"].get<double>(), 1e-12);
      EXPECT_NEAR(sc.da, want["DA"].get<double>(), 1e-12);
    };
    check_score(meta["test"], 0, seg.size(0));
    if (meta["test"].contains("per_sample")) {
      const auto rows = meta["batch"]["input_rows"].get<std::vector<std::vector<int64_t>>>();
      ASSERT_EQ(rows.size(), meta["test"]["per_sample"].size());
      for (size_t s = 0; s < rows.size(); ++s) {
        SCOPED_TRACE("sample " + std::to_string(s));
        check_score(meta["test"]["per_sample"][s], rows[s][0], rows[s][1]);
      }
    }
  }
}

// predict_sample, the path derain and eval run, end to end on every golden case (one sample
// each; the batch case per sample), given the official pre-sample pick and fragment members:
// its own fragments agree with the official ones cell by cell, and with the official members
// its summed softmax and per-event predictions are the official ones.
TEST(ProtocolGolden, PredictSampleEndToEnd) {
  PreMamba model = official_model();
  const auto cases = golden_cases();
  ASSERT_FALSE(cases.empty());
  for (const auto& c : cases) {
    SCOPED_TRACE(c);
    const ProtocolCase pc(c);
    const auto &in = pc.in, &t = pc.t;
    const torch::Tensor &coord = pc.coord, &pre_all = pc.pre;
    const torch::Tensor inverse_all = t.at("inverse").to(torch::kInt64);
    const torch::Tensor pred_all = t.at("pred_event").to(torch::kInt8);
    const torch::Tensor prob_all = t.at("prob_sum");
    const int64_t nf = pc.nf;
    const int64_t n_events = coord.size(0);
    // Per sample: its event rows, pre-sampled block and fragments.
    const std::vector<int64_t>&block_end = pc.block_end, &frag_sample = pc.frag_sample;
    std::vector<int64_t> event_end = {n_events};
    if (in.count("sample_offset")) {
      const torch::Tensor so = in.at("sample_offset").to(torch::kInt64);
      event_end.assign(so.data_ptr<int64_t>(), so.data_ptr<int64_t>() + so.size(0));
    }
    for (size_t s = 0; s < block_end.size(); ++s) {
      SCOPED_TRACE("sample " + std::to_string(s));
      const int64_t e0 = s ? event_end[s - 1] : 0, e1 = event_end[s];
      const int64_t b0 = s ? block_end[s - 1] : 0, b1 = block_end[s];
      Sample smp;
      const torch::Tensor x = in.at("x").to(torch::kFloat32), y = in.at("y").to(torch::kFloat32);
      const torch::Tensor p = in.at("p").to(torch::kInt64), tn = in.at("tn").to(torch::kInt64);
      for (int64_t i = e0; i < e1; ++i) {
        smp.x.push_back(x[i].item<float>());
        smp.y.push_back(y[i].item<float>());
        smp.z.push_back(coord[i][2].item<double>());
        smp.p.push_back(p[i].item<int64_t>() > 0 ? 1 : 0);
        smp.tn.push_back(int32_t(tn[i].item<int64_t>()));
      }
      ProtocolChoices fixed;
      fixed.presample = pre_all.slice(0, b0, b1) - e0;
      std::vector<std::vector<int64_t>> perms;
      for (int64_t i = 0; i < nf; ++i) {
        if (frag_sample[size_t(i)] != int64_t(s)) continue;
        const std::string f = "frag" + std::to_string(i);
        fixed.fragments.push_back(t.at(f + "_index").to(torch::kInt64) - b0);
        const torch::Tensor pr = t.at(f + "_stage1_order_perm").to(torch::kInt64);
        perms.emplace_back(pr.data_ptr<int64_t>(), pr.data_ptr<int64_t>() + 4);
      }
      std::mt19937_64 rng(0);
      // 1. Our own fragments on the official pre-sample: the official cells, fragment by
      //    fragment (members may differ only inside a cell: numpy's argsort ties).
      {
        ProtocolChoices pre_only;
        pre_only.presample = fixed.presample;
        OrderPermutation perm;
        perm.fixed = perms.front();
        const SamplePrediction got = predict_sample(model, smp, {}, rng, perm, nullptr, &pre_only);
        ASSERT_EQ(got.fragment_rows.size(), fixed.fragments.size());
        const torch::Tensor grid =
            grid_coordinates(coord.slice(0, e0, e1).index_select(0, fixed.presample), 0.1);
        for (size_t i = 0; i < got.fragment_rows.size(); ++i)
          EXPECT_TRUE(torch::equal(grid.index_select(0, got.fragment_rows[i]),
                                   grid.index_select(0, fixed.fragments[i])))
              << "fragment " << i;
      }
      // 2. With the official members: the official prob_sum and per-event predictions (each
      //    fragment's forward pass takes its own recorded order permutation, in turn).
      OrderPermutation perm;
      perm.sequence = perms;
      const SamplePrediction got = predict_sample(model, smp, {}, rng, perm, nullptr, &fixed);
      EXPECT_TRUE(all_close(got.prob_sum, prob_all.slice(0, b0, b1)));
      ASSERT_EQ(int64_t(got.predicted.size()), e1 - e0);
      int64_t wrong = 0;
      for (int64_t i = 0; i < e1 - e0; ++i)
        wrong += got.predicted[size_t(i)] != pred_all[e0 + i].item<int8_t>();
      EXPECT_EQ(wrong, 0);
    }
  }
}

// A golden folder without cases fails the golden tests instead of passing them unchecked.
TEST(GoldenSupport, AFolderWithoutCasesIsAFailure) {
  const std::string empty = ::testing::TempDir() + "premamba_no_golden_cases";
  std::filesystem::create_directories(empty);
  const char* old = std::getenv("PREMAMBA_GOLDEN_DIR");
  const std::string saved = old ? old : "";
  setenv("PREMAMBA_GOLDEN_DIR", empty.c_str(), 1);
  EXPECT_NONFATAL_FAILURE(golden_cases(), "holds no case");
  setenv("PREMAMBA_GOLDEN_DIR", (empty + "/missing").c_str(), 1);
  EXPECT_NONFATAL_FAILURE(golden_cases(), "does not exist");
  if (old)
    setenv("PREMAMBA_GOLDEN_DIR", saved.c_str(), 1);
  else
    unsetenv("PREMAMBA_GOLDEN_DIR");
}
