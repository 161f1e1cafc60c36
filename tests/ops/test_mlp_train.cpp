// The fused MLP branch for training (ops/mlp_train.hpp) against its definition, the modules'
// autograd (LayerNorm, Linear, exact GELU, Linear, DropPath row scales, residual), in float64
// and float32, and against central finite differences in float64. Breaks it catches: GELU's
// derivative without its x phi(x) term, the row scales left out of the backward, the residual's
// gradient dropped.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <random>
#include <string>
#include <vector>

#include "grad_check.hpp"
#include "premamba/ops/mlp_train.hpp"

using namespace premamba;

namespace {

struct Mlp {
  torch::nn::LayerNorm norm{torch::nn::LayerNormOptions({16}).eps(1e-5)};
  torch::nn::Linear fc1{16, 64}, fc2{64, 16};
  explicit Mlp(torch::Dtype dt, uint64_t seed) {
    torch::NoGradGuard no_grad;
    torch::manual_seed(int64_t(seed));
    for (auto* m :
         {static_cast<torch::nn::Module*>(norm.get()), static_cast<torch::nn::Module*>(fc1.get()),
          static_cast<torch::nn::Module*>(fc2.get())}) {
      for (auto& p : m->parameters()) p.uniform_(-0.6, 0.6);
      m->to(dt);
    }
    norm->weight.uniform_(0.5, 1.5);
  }
  std::vector<torch::Tensor> params() const {
    return {norm->weight, norm->bias, fc1->weight, fc1->bias, fc2->weight, fc2->bias};
  }
  torch::Tensor reference(const torch::Tensor& x, const torch::Tensor& keep) {
    const torch::Tensor y = fc2->forward(torch::gelu(fc1->forward(norm->forward(x))));
    return keep.defined() ? x + y * keep.unsqueeze(1) : x + y;
  }
};

/// out and [dx, the six parameter gradients] of sum(out * w).
std::vector<torch::Tensor> grads(Mlp& m, const torch::Tensor& x0, const torch::Tensor& keep,
                                 const torch::Tensor& w, bool fused) {
  for (auto& p : m.params()) p.mutable_grad() = torch::Tensor();
  const torch::Tensor x = x0.clone().requires_grad_(true);
  const torch::Tensor out =
      fused ? ops::mlp_block_fused(x, *m.norm, *m.fc1, *m.fc2, keep) : m.reference(x, keep);
  (out * w).sum().backward();
  std::vector<torch::Tensor> g = {out.detach(), x.grad()};
  for (auto& p : m.params()) g.push_back(p.grad());
  return g;
}

double rel(const torch::Tensor& a, const torch::Tensor& b) {
  const double d = b.norm().item<double>();
  return (a - b).norm().item<double>() / (d > 0 ? d : 1.0);
}

}  // namespace

TEST(MlpTrain, FusedMatchesReferenceAutograd) {
  for (const auto dt : {torch::kFloat64, torch::kFloat32}) {
    const double tol = dt == torch::kFloat64 ? 1e-9 : 1e-4;
    for (const bool drop : {false, true}) {
      Mlp m(dt, 3);
      torch::manual_seed(4);
      const int64_t n = 300;
      const torch::Tensor x = torch::randn({n, 16}, dt) * 2;
      const torch::Tensor w = torch::randn({n, 16}, dt);
      const torch::Tensor keep =
          drop ? torch::empty({n}, dt).bernoulli_(0.7) / 0.7 : torch::Tensor();
      const auto r = grads(m, x, keep, w, false), f = grads(m, x, keep, w, true);
      ASSERT_EQ(r.size(), f.size());
      for (size_t i = 0; i < r.size(); ++i)
        EXPECT_LE(rel(f[i], r[i]), tol) << "tensor " << i << " dtype " << dt << " drop " << drop;
    }
  }
}

TEST(MlpTrain, FusedGradientsMatchFiniteDifferences) {
  Mlp m(torch::kFloat64, 5);
  torch::manual_seed(6);
  const int64_t n = 20;
  torch::Tensor x = torch::randn({n, 16}, torch::kFloat64);
  const torch::Tensor w = torch::randn({n, 16}, torch::kFloat64);
  const torch::Tensor keep = torch::empty({n}, torch::kFloat64).bernoulli_(0.6) / 0.6;
  const auto g = grads(m, x, keep, w, true);
  std::vector<torch::Tensor> targets = {x};
  for (auto& p : m.params()) targets.push_back(p);
  const auto loss = [&] {
    torch::NoGradGuard no_grad;
    return (ops::mlp_block_fused(x, *m.norm, *m.fc1, *m.fc2, keep) * w).sum().item<double>();
  };
  const std::vector<torch::Tensor> grads_only(g.begin() + 1, g.end());
  premamba::testing::expect_finite_differences(
      targets, grads_only, loss,
      {"x", "norm.weight", "norm.bias", "fc1.weight", "fc1.bias", "fc2.weight", "fc2.bias"}, 7, 5);
}

TEST(MlpTrain, BadArgumentsGiveClearErrors) {
  Mlp m(torch::kFloat32, 1);
  EXPECT_THROW(ops::mlp_block_fused(torch::zeros({4, 8}), *m.norm, *m.fc1, *m.fc2, {}), c10::Error);
  EXPECT_THROW(
      ops::mlp_block_fused(torch::zeros({4, 16}), *m.norm, *m.fc1, *m.fc2, torch::ones({3})),
      c10::Error);
}
