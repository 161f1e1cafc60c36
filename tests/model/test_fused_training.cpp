// The whole network's gradient through the fused training path (the MS3M and MLP nodes of
// ops/mssm_train.hpp, ops/mlp_train.hpp) against LibTorch autograd through the reference
// modules, on the golden inputs (one sample and a batch of two, windows of unequal sizes) with
// the official checkpoint and ours, in train mode (BatchNorm statistics, STDF's Dropout and
// DropPath drawn from the same seed). float64: every parameter within 1e-8 relative; float32:
// within 1e-4. Break it catches: any fused gradient term that is wrong or missing shows in the
// parameters before it (everything upstream of the first wrong block).
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <algorithm>
#include <string>

#include "golden_support.hpp"
#include "premamba/checkpoint.hpp"
#include "premamba/engine.hpp"
#include "premamba/pre_mamba.hpp"

using namespace premamba;
using namespace premamba::testing;

namespace {

struct Grads {
  std::vector<std::string> names;
  std::vector<torch::Tensor> g;
};

Grads network_grads(PreMamba& m, const std::map<std::string, torch::Tensor>& in, torch::Dtype dt,
                    InferenceEngine engine) {
  const InferenceEngine before = inference_engine();
  set_inference_engine(engine);
  m->zero_grad();
  torch::manual_seed(11);  // Dropout and DropPath draw the same masks on both paths
  OrderPermutation perm;
  perm.fixed = std::vector<int64_t>{1, 3, 0, 2};
  const torch::Tensor feat = in.at("feat").to(dt);
  const torch::Tensor logits =
      m->forward(feat, in.at("grid_coord"), in.at("tn"), in.at("offset"), perm);  // [n, 2]
  torch::manual_seed(12);
  const torch::Tensor w = torch::randn(logits.sizes(), logits.options());
  (logits * w).sum().backward();
  set_inference_engine(before);
  Grads r;
  for (const auto& p : m->named_parameters()) {
    r.names.push_back(p.key());
    r.g.push_back(p.value().grad().defined() ? p.value().grad().clone() : torch::Tensor());
  }
  return r;
}

void compare(const std::string& ckpt_path, const Checkpoint& ck, torch::Dtype dt, double tol,
             const std::string& only = "") {
  for (const auto& c : golden_cases()) {
    if (!only.empty() && c.find(only) == std::string::npos) continue;
    SCOPED_TRACE(c + " " + ckpt_path);
    PreMamba m;
    load_into(*m, ck);
    for (auto* stage : {&m->enc0, &m->enc1, &m->dec0})
      for (auto& b : *stage) b->drop_path = 0.2;
    m->to(dt);
    m->train();
    const auto in = golden_arrays(c, "single_in");
    const Grads ref = network_grads(m, in, dt, InferenceEngine::reference);
    const Grads fused = network_grads(m, in, dt, InferenceEngine::fast);
    ASSERT_EQ(ref.g.size(), fused.g.size());
    // Gradients that are zero in exact arithmetic (the biases of the Linear layers right before
    // a train-mode BatchNorm: the batch mean takes them out) are rounding noise on both paths:
    // those must stay below tol times the largest gradient instead.
    double largest = 0;
    for (const auto& g : ref.g)
      if (g.defined()) largest = std::max(largest, g.norm().item<double>());
    int compared = 0;
    for (size_t i = 0; i < ref.g.size(); ++i) {
      ASSERT_EQ(ref.g[i].defined(), fused.g[i].defined()) << ref.names[i];
      if (!ref.g[i].defined()) continue;
      const double den = ref.g[i].norm().item<double>();
      const double diff = (fused.g[i] - ref.g[i]).norm().item<double>();
      if (den < tol * largest) {
        EXPECT_LE(diff, tol * largest) << ref.names[i] << " (zero in exact arithmetic)";
        continue;
      }
      EXPECT_LE(diff / den, tol) << ref.names[i];
      ++compared;
    }
    EXPECT_GT(compared, 200);
  }
}

}  // namespace

TEST(FusedTraining, WholeNetworkGradientsMatchReferenceInDouble) {
  compare("official", synthetic_checkpoint(), torch::kFloat64, 1e-8);
  compare("ours", load_checkpoint(source_dir() + "/models/premamba_sim.pth"), torch::kFloat64, 1e-8,
          "batch2");
}

TEST(FusedTraining, WholeNetworkGradientsMatchReferenceInFloat) {
  compare("official", synthetic_checkpoint(), torch::kFloat32, 1e-4);
}
