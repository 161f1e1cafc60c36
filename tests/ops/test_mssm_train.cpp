// The fused MS3M for training (ops/mssm_train.hpp) against its definition: the reference
// modules' autograd (MultiScaleStateSpaceModelBlock with the reference engine) in float64 and
// float32, on batches with elements and windows of unequal sizes (an empty window too), and
// central finite differences in float64. Guards, each named where it is checked: a gradient of
// the padded rows' constants (pad_x, pad_lx) left out, a halo row of adapt_up skipped, a
// parameter gradient in the wrong layout, a reduction whose order depends on the threads.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <random>
#include <string>
#include <vector>

#include "engine/fused_torch.hpp"
#include "grad_check.hpp"
#include "premamba/engine.hpp"
#include "premamba/mssm.hpp"
#include "premamba/ops/mssm_train.hpp"

using namespace premamba;

namespace {

const char* const kParamNames[18] = {"norm.weight",
                                     "norm.bias",
                                     "in_proj.weight",
                                     "in_proj_single.weight",
                                     "conv1d.weight",
                                     "conv1d.bias",
                                     "single.weight",
                                     "single.bias",
                                     "up.weight",
                                     "up.bias",
                                     "down.weight",
                                     "down.bias",
                                     "x_proj.weight",
                                     "dt_proj.weight",
                                     "dt_proj.bias",
                                     "A_log",
                                     "D",
                                     "out_proj.weight"};

class EngineGuard {
 public:
  explicit EngineGuard(InferenceEngine e) : old_(inference_engine()) { set_inference_engine(e); }
  ~EngineGuard() { set_inference_engine(old_); }

 private:
  InferenceEngine old_;
};

torch::Tensor inverse_of(const torch::Tensor& order) {
  torch::Tensor inv = torch::empty_like(order);
  inv.index_put_({order}, torch::arange(order.size(0), order.options()));
  return inv;
}

/// B batch elements of unequal sizes, G windows each of unequal sizes (window `empty` of the
/// last element gets no point when >= 0), a random serialized order inside each element.
std::shared_ptr<MssmSequences> random_layout(int64_t B, int64_t G, int64_t base, uint64_t seed,
                                             int64_t empty = -1) {
  std::mt19937_64 rng(seed);
  std::vector<int64_t> order, bt, offset;
  int64_t start = 0;
  for (int64_t b = 0; b < B; ++b) {
    const int64_t m = base + int64_t(rng() % uint64_t(base));
    std::vector<int64_t> perm(static_cast<size_t>(m));
    for (int64_t i = 0; i < m; ++i) perm[size_t(i)] = start + i;
    std::shuffle(perm.begin(), perm.end(), rng);
    order.insert(order.end(), perm.begin(), perm.end());
    for (int64_t i = 0; i < m; ++i) {
      // Skewed window sizes: window w drawn with weight w + 1.
      int64_t w = int64_t(std::sqrt(double(rng() % uint64_t(G * G))));
      if (b == B - 1 && w == empty) w = (w + 1) % G;
      bt.push_back(b * G + w);
    }
    start += m;
    offset.push_back(start);
  }
  auto t = [](const std::vector<int64_t>& v) { return torch::tensor(v, torch::kInt64); };
  const torch::Tensor ord = t(order);
  return std::make_shared<MssmSequences>(mssm_sequences(ord, inverse_of(ord), t(bt), t(offset), G));
}

MultiScaleStateSpaceModelBlock random_block(int64_t C, int64_t G, uint64_t seed,
                                            torch::Dtype dtype) {
  MultiScaleStateSpaceModelBlock m(C, G, 0);
  torch::NoGradGuard no_grad;
  torch::manual_seed(int64_t(seed));
  for (auto& p : m->parameters()) p.uniform_(-0.5, 0.5);
  m->mamba->norm->weight.uniform_(0.5, 1.5);
  m->mamba->A_log.uniform_(-1.0, 1.5);
  m->to(dtype);
  return m;
}

struct Grads {
  torch::Tensor out;
  std::vector<torch::Tensor> g;  // d a, then the 18 parameters
};

/// Forward and backward of loss = sum(out * wgt) through the block on `engine`.
Grads run(MultiScaleStateSpaceModelBlock& m, const MssmSequences& seq, const torch::Tensor& a0,
          const torch::Tensor& wgt, InferenceEngine engine) {
  EngineGuard eg(engine);
  m->zero_grad();
  const torch::Tensor a = a0.clone().requires_grad_(true);
  Grads r;
  r.out = m->forward(a, seq);
  (r.out * wgt).sum().backward();
  r.g.push_back(a.grad().clone());
  for (const auto& p : ops::mssm_fused_parameters(*m->mamba)) {
    EXPECT_TRUE(p.grad().defined());
    r.g.push_back(p.grad().defined() ? p.grad().clone() : torch::zeros_like(p));
  }
  r.out = r.out.detach();
  return r;
}

double rel(const torch::Tensor& x, const torch::Tensor& ref) {
  const double den = ref.norm().item<double>();
  return (x - ref).norm().item<double>() / (den > 0 ? den : 1.0);
}

void expect_close(const Grads& f, const Grads& r, double tol, const std::string& what) {
  EXPECT_LE(rel(f.out, r.out), tol) << what << ": output";
  ASSERT_EQ(f.g.size(), r.g.size());
  for (size_t i = 0; i < f.g.size(); ++i) {
    ASSERT_EQ(f.g[i].sizes(), r.g[i].sizes()) << what << ": " << (i ? kParamNames[i - 1] : "a");
    EXPECT_LE(rel(f.g[i], r.g[i]), tol)
        << what << ": gradient of " << (i ? kParamNames[i - 1] : "a");
  }
}

struct Case {
  int64_t C, B, G, base;
  uint64_t seed;
  int64_t empty;
};

const Case kCases[] = {
    {16, 1, 5, 30, 1, -1},  // one element (the test protocol's B = 1)
    {16, 3, 5, 25, 2, 3},   // unequal elements, an empty window in the last one
    {32, 2, 5, 40, 3, -1},  // stage 1's width (dt_rank 2)
    {16, 2, 2, 6, 4, -1},   // windows shorter than the convolutions' reach
};

}  // namespace

// Breaks it catches: any term of the backward left out or misplaced, e.g. dropping the halo
// rows' gradients (d pad_x, d pad_lx), or the up bias in the wrong [2, Di] order.
TEST(MssmTrain, FusedGradientsMatchReferenceAutogradInDouble) {
  for (const Case& c : kCases) {
    const auto seq = random_layout(c.B, c.G, c.base, c.seed, c.empty);
    auto m = random_block(c.C, c.G, c.seed + 10, torch::kFloat64);
    torch::manual_seed(int64_t(c.seed) + 20);
    const torch::Tensor a = torch::randn({seq->n, c.C}, torch::kFloat64);
    const torch::Tensor wgt = torch::randn({seq->n, c.C}, torch::kFloat64);
    const Grads ref = run(m, *seq, a, wgt, InferenceEngine::reference);
    const Grads fused = run(m, *seq, a, wgt, InferenceEngine::fast);
    expect_close(fused, ref, 1e-8, "C " + std::to_string(c.C) + " B " + std::to_string(c.B));
  }
}

TEST(MssmTrain, FusedGradientsMatchReferenceAutogradInFloat) {
  for (const Case& c : kCases) {
    const auto seq = random_layout(c.B, c.G, c.base, c.seed, c.empty);
    auto m = random_block(c.C, c.G, c.seed + 10, torch::kFloat32);
    torch::manual_seed(int64_t(c.seed) + 20);
    const torch::Tensor a = torch::randn({seq->n, c.C});
    const torch::Tensor wgt = torch::randn({seq->n, c.C});
    const Grads ref = run(m, *seq, a, wgt, InferenceEngine::reference);
    const Grads fused = run(m, *seq, a, wgt, InferenceEngine::fast);
    expect_close(fused, ref, 1e-4, "float C " + std::to_string(c.C));
  }
}

// The definition without the reference modules: central differences of sum(out * wgt) in
// double on a few entries of the input and of every parameter.
TEST(MssmTrain, FusedGradientsMatchFiniteDifferences) {
  const auto seq = random_layout(2, 5, 12, 7, 2);
  const int64_t C = 16;
  auto m = random_block(C, 5, 17, torch::kFloat64);
  torch::manual_seed(27);
  torch::Tensor a = torch::randn({seq->n, C}, torch::kFloat64);
  const torch::Tensor wgt = torch::randn({seq->n, C}, torch::kFloat64);
  std::vector<torch::Tensor> grads;
  ops::mssm_fused_forward_backward(*m->mamba, a, *seq, wgt, &grads);
  ASSERT_EQ(grads.size(), 19u);
  std::vector<torch::Tensor> targets = {a};
  for (const auto& p : ops::mssm_fused_parameters(*m->mamba)) targets.push_back(p);
  const auto loss = [&] {
    return (ops::mssm_fused_forward_backward(*m->mamba, a, *seq, wgt, nullptr) * wgt)
        .sum()
        .item<double>();
  };
  std::vector<std::string> names = {"a"};
  for (const char* n : kParamNames) names.push_back(n);
  premamba::testing::expect_finite_differences(targets, grads, loss, names, 37);
}

// Breaks it catches: a weight-gradient reduction that sums in thread order (atomic or per-thread
// partials), which changes bits from run to run.
TEST(MssmTrain, FusedPassIsDeterministic) {
  const auto seq = random_layout(2, 5, 300, 5, -1);
  auto m = random_block(32, 5, 15, torch::kFloat32);
  torch::manual_seed(25);
  const torch::Tensor a = torch::randn({seq->n, 32});
  const torch::Tensor wgt = torch::randn({seq->n, 32});
  std::vector<torch::Tensor> g1, g2;
  const torch::Tensor o1 = ops::mssm_fused_forward_backward(*m->mamba, a, *seq, wgt, &g1);
  const torch::Tensor o2 = ops::mssm_fused_forward_backward(*m->mamba, a, *seq, wgt, &g2);
  EXPECT_TRUE(torch::equal(o1, o2));
  for (size_t i = 0; i < g1.size(); ++i)
    EXPECT_TRUE(torch::equal(g1[i], g2[i])) << (i ? kParamNames[i - 1] : "a");
}

TEST(MssmTrain, TrainingTakesTheFusedPathOnlyWithTheFastEngine) {
  const torch::Tensor a = torch::zeros({4, 16});
  {
    EngineGuard eg(InferenceEngine::fast);
    EXPECT_TRUE(fused_training_applies(a));
    torch::NoGradGuard no_grad;
    EXPECT_FALSE(fused_training_applies(a));  // inference: the engine's forward
  }
  EngineGuard eg(InferenceEngine::reference);
  EXPECT_FALSE(fused_training_applies(a));
}
