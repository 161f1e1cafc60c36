// Segment max / mean: cpu against ref, tie and empty-segment rules, gradients against central
// finite differences in double.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>

#include "premamba/ops/segment_reduce.hpp"

using namespace premamba::ops;

namespace {

/// Segment ids of n rows over m segments, every segment non-empty except `empty`.
torch::Tensor random_segments(int64_t n, int64_t m, int64_t empty, uint64_t seed) {
  torch::manual_seed(seed);
  torch::Tensor s = torch::randint(0, m, {n}, torch::kInt64);
  s.masked_fill_(s == empty, (empty + 1) % m);
  return s;
}

TEST(SegmentMax, CpuMatchesRefAndScatterMax) {
  const int64_t n = 3000, m = 700, C = 32;
  const torch::Tensor seg = random_segments(n, m, 5, 1);
  const torch::Tensor x = torch::randn({n, C});
  const SegmentMax ref = segment_max_ref(x, seg, m), cpu = segment_max_cpu(x, seg, m);
  EXPECT_TRUE(torch::equal(cpu.values, ref.values));
  EXPECT_TRUE(torch::equal(cpu.argmax, ref.argmax));
  // An empty segment: -inf and no row.
  EXPECT_TRUE(std::isinf(cpu.values[5][0].item<float>()));
  EXPECT_EQ(cpu.argmax[5][0].item<int64_t>(), -1);
  // The same values as torch's scatter_reduce amax.
  const torch::Tensor want =
      torch::full({m, C}, -INFINITY)
          .scatter_reduce(0, seg.unsqueeze(1).expand({n, C}), x, "amax", /*include_self=*/true);
  EXPECT_TRUE(torch::equal(cpu.values, want));
  const int threads = at::get_num_threads();
  at::set_num_threads(1);
  const SegmentMax one = segment_max_cpu(x, seg, m);
  at::set_num_threads(threads);
  EXPECT_TRUE(torch::equal(one.argmax, cpu.argmax));
}

TEST(SegmentMax, TiesGoToTheFirstRow) {
  const torch::Tensor x = torch::tensor({1.f, 3.f, 3.f, 2.f, 3.f, 0.f}).view({6, 1});
  const torch::Tensor seg = torch::tensor({0, 1, 0, 1, 1, 0}, torch::kInt64);
  const SegmentMax r = segment_max_cpu(x, seg, 2);
  EXPECT_EQ(r.argmax[0][0].item<int64_t>(), 2);
  EXPECT_EQ(r.argmax[1][0].item<int64_t>(), 1);
  EXPECT_TRUE(torch::equal(segment_max_ref(x, seg, 2).argmax, r.argmax));
  const torch::Tensor xl = x.clone().requires_grad_(true);
  segment_max_autograd(xl, seg, 2).sum().backward();
  EXPECT_TRUE(torch::equal(xl.grad().flatten(), torch::tensor({0.f, 1.f, 1.f, 0.f, 0.f, 0.f})));
}

/// d(sum(f(x) * w))/dx against central differences, f in double.
template <typename F>
void check_fd(F f, const torch::Tensor& x0, const torch::Tensor& w) {
  const torch::Tensor xl = x0.clone().requires_grad_(true);
  (f(xl) * w).sum().backward();
  const auto g = xl.grad().contiguous().view({-1});
  const double eps = 1e-6;
  for (int64_t k = 0; k < x0.numel(); ++k) {
    torch::Tensor p = x0.clone();
    auto pf = p.view({-1});
    const double v = pf[k].item<double>();
    pf[k] = v + eps;
    const double fp = (f(p) * w).sum().item().toDouble();
    pf[k] = v - eps;
    const double fm = (f(p) * w).sum().item().toDouble();
    EXPECT_NEAR(g[k].item<double>(), (fp - fm) / (2 * eps), 1e-7) << k;
  }
}

TEST(SegmentMax, GradientMatchesFiniteDifferences) {
  const int64_t n = 40, m = 9, C = 3;
  const torch::Tensor seg = random_segments(n, m, 4, 2);
  // Distinct values with gaps >> eps: the max is differentiable.
  torch::manual_seed(3);
  const torch::Tensor x =
      (torch::randperm(n * C, torch::kInt64).to(torch::kFloat64) * 0.01).view({n, C});
  // Empty segments (4 and any other) get weight 0: their -inf is clamped, then multiplied by 0.
  const torch::Tensor nonempty = (torch::bincount(seg, {}, m) > 0).to(torch::kFloat64);  // [m]
  const torch::Tensor w = torch::randn({m, C}, torch::kFloat64) * nonempty.unsqueeze(1);
  check_fd([&](const torch::Tensor& t) { return segment_max_autograd(t, seg, m).clamp_min(-1e9); },
           x, w);
}

TEST(SegmentMean, CpuMatchesRefAndGradientMatchesFiniteDifferences) {
  {
    const int64_t n = 2000, m = 300, C = 16;
    const torch::Tensor seg = random_segments(n, m, 7, 4);
    const torch::Tensor x = torch::randn({n, C});
    const torch::Tensor cpu = segment_mean_cpu(x, seg, m), ref = segment_mean_ref(x, seg, m);
    EXPECT_LE((cpu - ref).abs().max().item<float>(), 1e-6);
    EXPECT_EQ(cpu[7].abs().max().item<float>(), 0.f);  // empty segment
  }
  const int64_t n = 30, m = 7, C = 2;
  const torch::Tensor seg = random_segments(n, m, 2, 5);
  check_fd([&](const torch::Tensor& t) { return segment_mean_autograd(t, seg, m); },
           torch::randn({n, C}, torch::kFloat64), torch::randn({m, C}, torch::kFloat64));
}

TEST(SegmentReduce, RejectsBadArguments) {
  const torch::Tensor x = torch::randn({4, 2});
  EXPECT_THROW(segment_max_cpu(x, torch::tensor({0, 1, 2, 3}, torch::kInt64), 3), c10::Error);
  EXPECT_THROW(segment_max_cpu(x, torch::tensor({0, 1, 2}, torch::kInt64), 3), c10::Error);
  EXPECT_THROW(segment_mean_cpu(x, torch::tensor({0, 1, 2, 0}, torch::kInt32), 3), c10::Error);
}

}  // namespace
