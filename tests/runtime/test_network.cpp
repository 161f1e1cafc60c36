// The network without LibTorch (runtime::Network) against the LibTorch modules and the official
// golden outputs: same logits, on every golden case and every instruction set the CPU has.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "engine/fused_torch.hpp"
#include "engine/weights.hpp"
#include "golden_support.hpp"
#include "premamba/engine.hpp"
#include "premamba/io.hpp"
#include "premamba/network.hpp"
#include "premamba/test_protocol.hpp"
#include "premamba/windows.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::testing;

namespace {

struct GoldenInput {
  torch::Tensor feat, grid, tn, offset, logits;
  std::vector<int64_t> perm;
  explicit GoldenInput(const std::string& c) {
    const auto in = golden_arrays(c, "single_in");
    const auto s1 = golden_arrays(c, "single_stage1");
    const auto dec = golden_arrays(c, "single_dec");
    feat = in.at("feat").to(torch::kFloat32).contiguous();
    grid = in.at("grid_coord").to(torch::kInt64).contiguous();
    tn = in.at("tn").to(torch::kInt64).flatten().contiguous();
    offset = in.at("offset").to(torch::kInt64);
    logits = dec.at("seg_logits");
    const torch::Tensor p = s1.at("enc1.down__order_perm").to(torch::kInt64).contiguous();
    perm.assign(p.data_ptr<int64_t>(), p.data_ptr<int64_t>() + 4);
  }
  runtime::NetworkInput view() const {
    return runtime::NetworkInput{feat.size(0), feat.data_ptr<float>(), grid.data_ptr<int64_t>(),
                                 tn.data_ptr<int64_t>()};
  }
};

torch::Tensor run(const runtime::Network& net, const GoldenInput& g) {
  OrderPermutation perm;
  perm.fixed = g.perm;
  std::vector<float> out = net.forward(g.view(), perm);
  return torch::from_blob(out.data(), {g.feat.size(0), 2}, torch::kFloat32).clone();
}

torch::Tensor reference_logits(PreMamba& model, const GoldenInput& g) {
  torch::NoGradGuard no_grad;
  const InferenceEngine before = inference_engine();
  set_inference_engine(InferenceEngine::reference);
  OrderPermutation perm;
  perm.fixed = g.perm;
  const torch::Tensor out = model->forward(g.feat, g.grid, g.tn, g.offset, perm);
  set_inference_engine(before);
  return out;
}

}  // namespace

TEST(RuntimeNetwork, EqualsTheLibTorchModelOnEveryGoldenCase) {
  PreMamba& model = shared_official_model();
  const engine::ModuleWeights weights(*model);
  for (const engine::KernelTable* kt : kernel_tables()) {
    SCOPED_TRACE(kt->name);
    const runtime::Network net(weights, *kt);
    int cases = 0;
    for (const std::string& c : golden_cases()) {
      SCOPED_TRACE(c);
      const GoldenInput g(c);
      if (g.offset.size(0) != 1) continue;  // the runtime takes one sample per pass (B = 1)
      ++cases;
      const torch::Tensor got = run(net, g);
      EXPECT_TRUE(all_close(got, g.logits)) << "against the official logits";
      const torch::Tensor want = reference_logits(model, g);
      // The bar: probabilities within 1e-5 of the reference engine's.
      EXPECT_TRUE(all_close(torch::softmax(got, 1), torch::softmax(want, 1), 0, 1e-5));
    }
    EXPECT_GE(cases, 2);
  }
}

TEST(RuntimeNetwork, IsDeterministicAndUsesThePermutationItIsGiven) {
  PreMamba& model = shared_official_model();
  const runtime::Network net{engine::ModuleWeights(*model)};
  const GoldenInput g(golden_cases().front());
  const torch::Tensor one = run(net, g), two = run(net, g);
  EXPECT_TRUE(torch::equal(one, two));
  // Another stage-1 permutation gives other logits: the permutation reaches the blocks.
  GoldenInput other = g;
  other.perm = {g.perm[1], g.perm[0], g.perm[3], g.perm[2]};
  EXPECT_FALSE(torch::allclose(run(net, other), one, 1e-6, 1e-6));
}

TEST(RuntimeNetwork, AMissingOrMisShapedWeightIsNamed) {
  PreMamba& model = shared_official_model();
  engine::OwnedWeights w;
  for (const auto& p : model->named_parameters())
    if (p.key() != "seg_head.0.weight") {
      const torch::Tensor t = p.value().detach().contiguous();
      w.put(p.key(), t.sizes().vec(),
            std::vector<float>(t.data_ptr<float>(), t.data_ptr<float>() + t.numel()));
    }
  for (const auto& b : model->named_buffers())
    if (b.value().is_floating_point()) {
      const torch::Tensor t = b.value().contiguous();
      w.put(b.key(), t.sizes().vec(),
            std::vector<float>(t.data_ptr<float>(), t.data_ptr<float>() + t.numel()));
    }
  try {
    runtime::Network net(w);
    FAIL() << "built without seg_head.0.weight";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("seg_head.0.weight is missing"), std::string::npos)
        << e.what();
  }
  w.put("seg_head.0.weight", {2, 15}, std::vector<float>(30, 0.f));
  w.put("backbone.embedding.stem.0.weight", {16, 4, 2}, std::vector<float>(128, 0.f));
  try {
    runtime::Network net(w);
    FAIL() << "built with a mis-shaped stem";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(
        std::string(e.what()).find("backbone.embedding.stem.0.weight: expected shape [16, 4, 3]"),
        std::string::npos)
        << e.what();
  }
}

TEST(RuntimeProtocol, EqualsTheLibTorchProtocolForOneSeed) {
  // A 5-window sample of the shipped recording; both protocols draw from generators in the same
  // state, so they keep the same events and build the same fragments.
  const EventBuffer events = read_events(source_dir() + "/samples/rainy_street.raw");
  const std::vector<Window> windows = split_windows(events);
  ASSERT_GE(windows.size(), 5u);
  std::vector<const Window*> newest_first;
  for (int i = 4; i >= 0; --i) newest_first.push_back(&windows[size_t(i)]);
  const Sample s = make_sample(newest_first);
  ASSERT_GT(s.size(), 1000u);
  PreMamba& model = shared_official_model();
  const runtime::Network net{engine::ModuleWeights(*model)};
  const TestProtocolOptions opt;
  std::mt19937_64 rng_a(7), rng_b(7);
  OrderPermutation perm_a, perm_b;
  perm_a.rng = &rng_a;
  perm_b.rng = &rng_b;
  const runtime::SampleProbabilities got = runtime::predict_sample(net, s, opt, rng_a, perm_a);
  SamplePrediction want;
  {
    torch::NoGradGuard no_grad;
    const InferenceEngine before = inference_engine();
    set_inference_engine(InferenceEngine::reference);
    int64_t points = 0;
    want = predict_sample(model, s, opt, rng_b, perm_b, &points);
    set_inference_engine(before);
    EXPECT_EQ(got.network_points, points);
  }
  EXPECT_EQ(got.fragments, want.fragments);
  EXPECT_EQ(got.presampled, want.presampled);
  ASSERT_EQ(got.rain_probability.size(), s.size());
  double worst = 0;
  for (size_t i = 0; i < s.size(); ++i)
    worst = std::max(worst, std::abs(double(got.rain_probability[i]) - want.rain_probability[i]));
  EXPECT_LE(worst, 1e-5);
  EXPECT_EQ(rng_a(), rng_b()) << "the generators were drawn from differently";
}
