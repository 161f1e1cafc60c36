// SubMConv3d backward: the fast float32 backward against the ref, and the autograd wrapper's
// gradients (float64, through the ref) against central finite differences.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <memory>
#include <random>
#include <set>
#include <string>
#include <tuple>

#include "engine/kernels.hpp"
#include "ops/with_kernels.hpp"
#include "premamba/kernel_map.hpp"
#include "premamba/ops/submanifold_conv.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::ops;

namespace {

/// A random cloud: `dense` distinct sites per batch element in a small box (many neighbours),
/// plus `isolated` sites far from everything (only the centre tap), rows shuffled.
std::shared_ptr<KernelMap> random_cloud(int64_t dense, int64_t isolated, int batches,
                                        uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::set<std::tuple<int64_t, int64_t, int64_t, int64_t>> seen;
  std::vector<std::tuple<int64_t, int64_t, int64_t, int64_t>> sites;
  for (int b = 0; b < batches; ++b) {
    int64_t made = 0;
    while (made < dense) {
      const auto s =
          std::make_tuple(int64_t(b), int64_t(rng() % 5), int64_t(rng() % 4), int64_t(rng() % 3));
      if (seen.insert(s).second) {
        sites.push_back(s);
        ++made;
      }
    }
    for (int64_t i = 0; i < isolated; ++i) sites.emplace_back(b, 100 + 10 * i, 200, 7 * i);
  }
  std::shuffle(sites.begin(), sites.end(), rng);
  std::vector<int64_t> bv, gv;
  for (const auto& [b, x, y, t] : sites) {
    bv.push_back(b);
    gv.insert(gv.end(), {x, y, t});
  }
  const int64_t n = int64_t(bv.size());
  return std::make_shared<KernelMap>(torch::tensor(bv, torch::kInt64),
                                     torch::tensor(gv, torch::kInt64).reshape({n, 3}));
}

double max_rel(const torch::Tensor& a, const torch::Tensor& b) {
  const double scale = std::max(1.0, b.abs().max().item<double>());
  return (a.to(torch::kFloat64) - b.to(torch::kFloat64)).abs().max().item<double>() / scale;
}

TEST(SubmConvBackward, CpuMatchesRef) {
  struct Shape {
    int64_t dense, cin, cout;
    bool bias;
  };
  for (const Shape& sh : {Shape{40, 16, 16, true}, Shape{50, 32, 32, true}, Shape{30, 5, 7, false},
                          Shape{1, 3, 2, true}, Shape{60, 64, 64, true}, Shape{45, 17, 33, false},
                          Shape{40, 1, 1, true}}) {
    const auto km = random_cloud(sh.dense, 3, 3, uint64_t(sh.dense * 7 + sh.cin));
    const int64_t n = km->size();
    torch::manual_seed(uint64_t(n));
    const auto f = torch::randn({n, sh.cin}), w = torch::randn({sh.cout, 3, 3, 3, sh.cin});
    const auto b = sh.bias ? torch::randn({sh.cout}) : torch::Tensor();
    const auto g = torch::randn({n, sh.cout});
    const SubmConvGrads ref = submanifold_conv3d_bwd_ref(f, *km, w, b, g);
    // Every instruction set this CPU runs (the inner loops are the engine's kernels).
    for (const premamba::engine::KernelTable* kt : premamba::testing::kernel_tables()) {
      const SubmConvGrads cpu =
          premamba::ops::submanifold_conv3d_bwd_cpu_with(*kt, f, *km, w, b, g);
      const std::string what = std::to_string(sh.dense) + " " + std::to_string(sh.cin) + " " +
                               std::to_string(sh.cout) + " " + kt->name;
      ASSERT_EQ(cpu.grad_input.sizes(), f.sizes()) << what;
      ASSERT_EQ(cpu.grad_weight.sizes(), w.sizes()) << what;
      EXPECT_LE(max_rel(cpu.grad_input, ref.grad_input), 1e-5) << what;
      EXPECT_LE(max_rel(cpu.grad_weight, ref.grad_weight), 1e-5) << what;
      ASSERT_EQ(cpu.grad_bias.defined(), sh.bias);
      if (sh.bias) {
        EXPECT_LE(max_rel(cpu.grad_bias, ref.grad_bias), 1e-6);
      }
    }
  }
}

TEST(SubmConvBackward, CpuEqualsRefExactlyOnSmallIntegersAndThreadCounts) {
  const auto km = random_cloud(50, 2, 2, 3);
  const int64_t n = km->size();
  torch::manual_seed(4);
  const auto f = torch::randint(-3, 4, {n, 8}).to(torch::kFloat32);
  const auto w = torch::randint(-3, 4, {16, 3, 3, 3, 8}).to(torch::kFloat32);
  const auto b = torch::randint(-3, 4, {16}).to(torch::kFloat32);
  const auto g = torch::randint(-3, 4, {n, 16}).to(torch::kFloat32);
  const int threads = at::get_num_threads();
  at::set_num_threads(1);
  const SubmConvGrads one = submanifold_conv3d_bwd_cpu(f, *km, w, b, g);
  at::set_num_threads(std::max(2, threads));
  const SubmConvGrads many = submanifold_conv3d_bwd_cpu(f, *km, w, b, g);
  at::set_num_threads(threads);
  const SubmConvGrads ref = submanifold_conv3d_bwd_ref(f, *km, w, b, g);
  EXPECT_TRUE(torch::equal(one.grad_input, many.grad_input));
  EXPECT_TRUE(torch::equal(one.grad_weight, many.grad_weight));
  EXPECT_TRUE(torch::equal(one.grad_input, ref.grad_input));
  EXPECT_TRUE(torch::equal(one.grad_weight, ref.grad_weight));
  EXPECT_TRUE(torch::equal(one.grad_bias, ref.grad_bias));
}

TEST(SubmConvBackward, AutogradMatchesFiniteDifferences) {
  const auto km = random_cloud(12, 2, 3, 11);  // 42 rows, 6 of them isolated
  const int64_t n = km->size(), cin = 3, cout = 4;
  torch::manual_seed(12);
  const auto o = torch::TensorOptions().dtype(torch::kFloat64);
  const std::array<torch::Tensor, 3> x0 = {
      torch::randn({n, cin}, o), torch::randn({cout, 3, 3, 3, cin}, o), torch::randn({cout}, o)};
  const torch::Tensor wl = torch::randn({n, cout}, o);  // loss = sum(out * wl)
  const auto loss = [&](const std::array<torch::Tensor, 3>& a) {
    return (submanifold_conv3d_autograd(a[0], km, a[1], a[2]) * wl).sum();
  };
  std::array<torch::Tensor, 3> leaves;
  for (size_t i = 0; i < 3; ++i) leaves[i] = x0[i].clone().requires_grad_(true);
  loss(leaves).backward();
  const double eps = 1e-6;
  const char* names[] = {"features", "weight", "bias"};
  for (size_t i = 0; i < 3; ++i) {
    const torch::Tensor grad = leaves[i].grad();
    ASSERT_TRUE(grad.defined()) << names[i];
    ASSERT_EQ(grad.scalar_type(), torch::kFloat64);
    const auto gf = grad.contiguous().view({-1});
    for (int64_t k = 0; k < x0[i].numel(); ++k) {
      std::array<torch::Tensor, 3> p = x0;
      p[i] = x0[i].clone();
      auto pf = p[i].view({-1});
      const double v = pf[k].item<double>();
      pf[k] = v + eps;
      const double fp = loss(p).item<double>();
      pf[k] = v - eps;
      const double fm = loss(p).item<double>();
      const double fd = (fp - fm) / (2 * eps);
      EXPECT_NEAR(gf[k].item<double>(), fd, 1e-6 * std::max(1.0, std::abs(fd)))
          << names[i] << "[" << k << "]";
    }
  }
}

TEST(SubmConvBackward, Float32AutogradForwardIsTheFastKernelAndHoldsTheMap) {
  auto km = random_cloud(40, 2, 2, 21);
  const KernelMap& ref_map = *km;
  const int64_t n = km->size();
  torch::manual_seed(22);
  const auto f = torch::randn({n, 16}), w = torch::randn({16, 3, 3, 3, 16}), b = torch::randn({16});
  const torch::Tensor expected = submanifold_conv3d(f, ref_map, w, b);
  const auto g = torch::randn({n, 16});
  const SubmConvGrads want = submanifold_conv3d_bwd_cpu(f, ref_map, w, b, g);
  const auto fl = f.clone().requires_grad_(true), wl = w.clone().requires_grad_(true);
  torch::Tensor out = submanifold_conv3d_autograd(fl, km, wl, b);
  EXPECT_TRUE(out.requires_grad());
  EXPECT_TRUE(torch::equal(out.detach(), expected));
  km.reset();  // the graph keeps its own reference
  (out * g).sum().backward();
  EXPECT_TRUE(torch::equal(fl.grad(), want.grad_input));
  EXPECT_TRUE(torch::equal(wl.grad(), want.grad_weight));
  {
    torch::NoGradGuard no_grad;
    auto km2 = random_cloud(40, 2, 2, 21);
    const torch::Tensor plain = submanifold_conv3d_autograd(fl, km2, wl, b);
    EXPECT_FALSE(plain.requires_grad());
    EXPECT_TRUE(torch::equal(plain, expected));
  }
}

TEST(SubmConvBackward, RejectsBadGradOutAndMixedDtypes) {
  const auto km = random_cloud(10, 1, 1, 5);
  const int64_t n = km->size();
  const auto f = torch::randn({n, 4}), w = torch::randn({6, 3, 3, 3, 4});
  EXPECT_THROW(submanifold_conv3d_bwd_cpu(f, *km, w, {}, torch::randn({n, 5})), c10::Error);
  EXPECT_THROW(submanifold_conv3d_bwd_ref(f, *km, w, {}, torch::randn({n + 1, 6})), c10::Error);
  EXPECT_THROW(submanifold_conv3d_autograd(f.to(torch::kFloat64).requires_grad_(), km, w, {}),
               c10::Error);
  EXPECT_THROW(submanifold_conv3d_autograd(f, nullptr, w, {}), c10::Error);
}

}  // namespace
