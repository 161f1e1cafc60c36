// The training objective: finite-difference gradients in double, the official frequency value,
// Lovasz-softmax against a brute-force Jaccard, CE's ignore index.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "premamba/train.hpp"

namespace premamba {
namespace {

torch::Tensor random_logits(int64_t n, uint64_t seed) {
  torch::manual_seed(seed);
  return torch::randn({n, 2}, torch::kFloat64) * 2.0;
}

// Central differences of f at x, compared with autograd.
void expect_fd_gradient(const std::function<torch::Tensor(const torch::Tensor&)>& f,
                        const torch::Tensor& x0, double tol = 1e-6) {
  torch::Tensor x = x0.clone().requires_grad_(true);
  f(x).backward();
  const torch::Tensor g = x.grad().clone();
  ASSERT_GT(g.abs().sum().item<double>(), 0) << "gradient is identically zero";
  const double h = 1e-6;
  torch::NoGradGuard no_grad;
  torch::Tensor xp = x0.clone();
  auto* p = xp.data_ptr<double>();
  for (int64_t i = 0; i < xp.numel(); ++i) {
    const double v = p[i];
    p[i] = v + h;
    const double fp = f(xp).item<double>();
    p[i] = v - h;
    const double fm = f(xp).item<double>();
    p[i] = v;
    EXPECT_NEAR((fp - fm) / (2 * h), g.view(-1)[i].item<double>(), tol) << "element " << i;
  }
}

TEST(Losses, CrossEntropyIgnoresUnlabelledPoints) {
  const torch::Tensor logits = random_logits(6, 1);
  const torch::Tensor target = torch::tensor({0, 1, -1, 1, -1, 0}, torch::kInt64);
  const torch::Tensor keep = torch::tensor({0, 1, 3, 5}, torch::kInt64);
  const torch::Tensor expected = torch::nn::functional::cross_entropy(logits.index_select(0, keep),
                                                                      target.index_select(0, keep));
  EXPECT_NEAR(cross_entropy_ignore(logits, target).item<double>(), expected.item<double>(), 1e-12);
  // No labelled point: 0, still differentiable.
  torch::Tensor l = random_logits(3, 2).requires_grad_(true);
  const torch::Tensor none = cross_entropy_ignore(l, torch::full({3}, -1, torch::kInt64));
  EXPECT_EQ(none.item<double>(), 0.0);
  none.backward();
  EXPECT_TRUE(l.grad().defined());
  EXPECT_THROW(cross_entropy_ignore(l, torch::zeros({2}, torch::kInt64)), c10::Error);
}

TEST(Losses, FrequencyPaperMatchesEquationSixByHand) {
  // One sample of 4 points in order 2, 0, 3, 1: P and Y along that order, DFT by hand.
  const torch::Tensor logits = random_logits(4, 3);
  const torch::Tensor target = torch::tensor({1, 0, 0, 1}, torch::kInt64);
  const torch::Tensor order = torch::tensor({2, 0, 3, 1}, torch::kInt64);
  const torch::Tensor offset = torch::tensor({4}, torch::kInt64);
  const torch::Tensor prob = torch::softmax(logits, 1).select(1, 1);
  std::vector<double> e(4);
  for (int k = 0; k < 4; ++k) {
    const int64_t i = order[k].item<int64_t>();
    e[size_t(k)] = prob[i].item<double>() - double(target[i].item<int64_t>());
  }
  std::vector<double> d(4);
  double dmax = 0;
  for (int f = 0; f < 4; ++f) {
    double re = 0, im = 0;
    for (int k = 0; k < 4; ++k) {
      re += e[size_t(k)] * std::cos(-2 * M_PI * f * k / 4);
      im += e[size_t(k)] * std::sin(-2 * M_PI * f * k / 4);
    }
    d[size_t(f)] = std::hypot(re, im);
    dmax = std::max(dmax, d[size_t(f)]);
  }
  double expected = 0;
  for (double v : d) expected += std::pow(v / dmax + 1e-8, 2) / 4;
  EXPECT_NEAR(
      frequency_loss_sum(logits, target, order, offset, FrequencyMode::Paper).item<double>(),
      expected, 1e-12);
}

TEST(Losses, FrequencyGradientsMatchFiniteDifferences) {
  // Two samples (offsets 5, 9), one ignored point, serialization order shuffled within samples.
  const torch::Tensor target = torch::tensor({1, 0, 0, -1, 1, 0, 1, 1, 0}, torch::kInt64);
  const torch::Tensor order = torch::tensor({3, 1, 4, 0, 2, 8, 6, 5, 7}, torch::kInt64);
  const torch::Tensor offset = torch::tensor({5, 9}, torch::kInt64);
  for (FrequencyMode m : {FrequencyMode::Paper, FrequencyMode::Amplitude}) {
    SCOPED_TRACE(int(m));
    expect_fd_gradient(
        [&](const torch::Tensor& x) { return frequency_loss_sum(x, target, order, offset, m); },
        random_logits(9, 4));
  }
}

TEST(Losses, FrequencyOfficialIsTheErrorRateOverAllPoints) {
  // argmax: 1, 0, 1, 0; targets 1, 1, -1, 0: errors at points 1 and 2 (the ignored one counts).
  const torch::Tensor logits =
      torch::tensor({{0.0, 1.0}, {2.0, 0.0}, {0.0, 3.0}, {1.0, 0.0}}, torch::kFloat64);
  const torch::Tensor target = torch::tensor({1, 1, -1, 0}, torch::kInt64);
  const double v = frequency_loss_sum(logits, target, torch::arange(4), torch::tensor({4}),
                                      FrequencyMode::Official)
                       .item<double>();
  // d = 1 -> 1 / (1 + 1e-8); d = 2 -> 2 / (2 + 1e-8).
  const double e1 = std::pow(1 / (1 + 1e-8), 2), e2 = std::pow(2 / (2 + 1e-8), 2);
  EXPECT_NEAR(v, (e1 + e2) / 4, 1e-15);
  EXPECT_FALSE(frequency_loss_sum(logits.clone().requires_grad_(true), target, torch::arange(4),
                                  torch::tensor({4}), FrequencyMode::Official)
                   .requires_grad());
}

TEST(Losses, LovaszEqualsJaccardLossOfHardPredictions) {
  // With one-hot probabilities (very large logits) the Lovasz extension equals 1 - IoU per
  // present class, averaged.
  const torch::Tensor target = torch::tensor({0, 0, 1, 1, 1, -1, 0}, torch::kInt64);
  const torch::Tensor pred = torch::tensor({0, 1, 1, 1, 0, 1, 0}, torch::kInt64);
  const torch::Tensor logits = torch::nn::functional::one_hot(pred, 2).to(torch::kFloat64) * 100.0;
  // Class 0 (labelled points only): pred {0,1,1,1,0,_,0} target {0,0,1,1,1,_,0}: I = 2 (0, 6),
  // U = 4 (0, 1, 4, 6); class 1: I = 2 (2, 3), U = 4 (1, 2, 3, 4).
  EXPECT_NEAR(lovasz_softmax_loss(logits, target).item<double>(), 0.5, 1e-9);
  // Piecewise linear in the probabilities: check its gradient away from ties.
  expect_fd_gradient([&](const torch::Tensor& x) { return lovasz_softmax_loss(x, target); },
                     random_logits(7, 5), 1e-5);
}

TEST(Losses, TrainingLossNormalisesByGlobalCounts) {
  const torch::Tensor logits = random_logits(9, 6);
  const torch::Tensor target = torch::tensor({1, 0, 0, -1, 1, 0, 1, 1, 0}, torch::kInt64);
  const torch::Tensor order = torch::arange(9);
  const torch::Tensor offset = torch::tensor({5, 9}, torch::kInt64);
  LossOptions opt;
  const LossTerms local = training_loss(logits, target, order, offset, opt, 8, 2);
  EXPECT_NEAR(local.ce, cross_entropy_ignore(logits, target).item<double>(), 1e-12);
  EXPECT_NEAR(
      local.frequency,
      frequency_loss_sum(logits, target, order, offset, FrequencyMode::Paper).item<double>() / 2,
      1e-12);
  EXPECT_NEAR(local.total.item<double>(), local.ce + local.frequency, 1e-12);
  // Twice the global counts (another rank holds as much): half of each term.
  const LossTerms half = training_loss(logits, target, order, offset, opt, 16, 4);
  EXPECT_NEAR(half.total.item<double>(), local.total.item<double>() / 2, 1e-12);
  opt.frequency = FrequencyMode::Official;
  const LossTerms off = training_loss(logits, target, order, offset, opt, 8, 2);
  EXPECT_NEAR(off.total.item<double>(), off.ce, 1e-12);  // no gradient term
  EXPECT_EQ(off.frequency, off.frequency_official);
}

// The definition by hand: per sample, half the mean -log p(label) of each class present.
double balanced_ce_by_hand(const torch::Tensor& logits, const std::vector<int64_t>& target,
                           const std::vector<int64_t>& offset) {
  const auto l = logits.accessor<double, 2>();
  double total = 0;
  for (size_t b = 0, begin = 0; b < offset.size(); begin = size_t(offset[b]), ++b) {
    double sum[2] = {0, 0};
    int count[2] = {0, 0};
    for (size_t i = begin; i < size_t(offset[b]); ++i) {
      if (target[i] < 0) continue;
      const int64_t c = target[i];
      const double lse = std::log(std::exp(l[int64_t(i)][0]) + std::exp(l[int64_t(i)][1]));
      sum[c] += lse - l[int64_t(i)][c];
      ++count[c];
    }
    const int present = int(count[0] > 0) + int(count[1] > 0);
    for (int c = 0; c < 2; ++c)
      if (count[c] > 0) total += sum[c] / count[c] / present;
  }
  return total;
}

TEST(Losses, BalancedCrossEntropyWeighsEachClassHalfOfEachSample) {
  // Sample 0: one rain point among four background ones and an ignored point; sample 1: rain
  // only; sample 2: background only.
  const std::vector<int64_t> tv = {1, 0, 0, -1, 0, 0, 1, 1, 0, 0};
  const std::vector<int64_t> ov = {6, 8, 10};
  const torch::Tensor target = torch::tensor(tv, torch::kInt64);
  const torch::Tensor offset = torch::tensor(ov, torch::kInt64);
  const torch::Tensor logits = random_logits(10, 7);
  const double got = balanced_cross_entropy_sum(logits, target, offset).item<double>();
  EXPECT_NEAR(got, balanced_ce_by_hand(logits, tv, ov), 1e-12);
  // Not the point mean: the lone rain point of sample 0 weighs as much as its four background
  // points together.
  EXPECT_GT(std::abs(got / 3 - cross_entropy_ignore(logits, target).item<double>()), 1e-3);
  // Invariant to the rain share: repeating sample 0's rain point three more times changes
  // nothing.
  const torch::Tensor more = torch::cat({logits.slice(0, 0, 1).repeat({3, 1}), logits});
  const torch::Tensor more_target = torch::cat({torch::ones({3}, torch::kInt64), target});
  EXPECT_NEAR(balanced_cross_entropy_sum(more, more_target, offset + 3).item<double>(), got, 1e-12);
  // The gradient, in double, against central differences.
  expect_fd_gradient(
      [&](const torch::Tensor& x) { return balanced_cross_entropy_sum(x, target, offset); },
      logits);
  // training_loss divides the sum by the global sample count.
  LossOptions opt;
  opt.ce_balance = CeBalance::Sample;
  opt.frequency_weight = 0;
  EXPECT_NEAR(training_loss(logits, target, torch::arange(10), offset, opt, 9, 6).ce, got / 6,
              1e-12);
  EXPECT_THROW(balanced_cross_entropy_sum(logits, target, torch::tensor({6, 9})), c10::Error);
  EXPECT_EQ(parse_ce_balance(to_string(CeBalance::Sample)), CeBalance::Sample);
  for (FrequencyMode m : {FrequencyMode::Paper, FrequencyMode::Amplitude, FrequencyMode::Official})
    EXPECT_EQ(parse_frequency_mode(to_string(m)), m);
  EXPECT_THROW(parse_ce_balance("classes"), std::invalid_argument);
}

}  // namespace
}  // namespace premamba
