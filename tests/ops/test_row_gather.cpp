// gather_rows / scatter_rows: cpu against ref and against index_select / index_copy_ (bit for
// bit), gradients against central differences, and the injectivity check.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "premamba/ops/row_gather.hpp"

using namespace premamba::ops;

namespace {

TEST(RowGather, CpuMatchesRefAndTorchIndexing) {
  torch::manual_seed(1);
  const int64_t n = 5000, rows = 7000, C = 24;
  const torch::Tensor x = torch::randn({n, C});
  const torch::Tensor into = torch::randperm(rows, torch::kInt64).narrow(0, 0, n);  // injective
  const torch::Tensor s = scatter_rows(x, into, rows);
  EXPECT_TRUE(torch::equal(s, torch::zeros({rows, C}).index_copy_(0, into, x)));
  EXPECT_TRUE(torch::equal(s, scatter_rows_ref(x, into, rows)));
  const torch::Tensor g = gather_rows(s, into);
  EXPECT_TRUE(torch::equal(g, x));
  EXPECT_TRUE(torch::equal(g, gather_rows_ref(s, into)));
  EXPECT_EQ(gather_rows(x.to(torch::kFloat64), into.narrow(0, 0, 0)).sizes(),
            (std::vector<int64_t>{0, C}));
  const torch::Tensor nc = torch::randn({C, n}).t();  // non-contiguous rows
  const torch::Tensor perm = torch::randperm(n, torch::kInt64);
  EXPECT_TRUE(torch::equal(gather_rows(nc, perm), nc.index_select(0, perm)));
}

TEST(RowGather, GradientsAreEachOthersAdjoint) {
  torch::manual_seed(2);
  const int64_t n = 12, rows = 20, C = 3;
  const torch::Tensor into = torch::randperm(rows, torch::kInt64).narrow(0, 0, n);
  const auto o = torch::TensorOptions().dtype(torch::kFloat64);
  const auto fd_check = [&](auto f, const torch::Tensor& x0, const torch::Tensor& w) {
    const torch::Tensor xl = x0.clone().requires_grad_(true);
    (f(xl) * w).sum().backward();
    const auto g = xl.grad().contiguous().view({-1});
    for (int64_t k = 0; k < x0.numel(); ++k) {
      torch::Tensor p = x0.clone();
      auto pf = p.view({-1});
      const double v = pf[k].item<double>(), eps = 1e-6;
      pf[k] = v + eps;
      const double fp = (f(p) * w).sum().item().toDouble();
      pf[k] = v - eps;
      const double fm = (f(p) * w).sum().item().toDouble();
      EXPECT_NEAR(g[k].item<double>(), (fp - fm) / (2 * eps), 1e-8) << k;
    }
  };
  fd_check([&](const torch::Tensor& t) { return scatter_rows(t, into, rows); },
           torch::randn({n, C}, o), torch::randn({rows, C}, o));
  fd_check([&](const torch::Tensor& t) { return gather_rows(t, into); }, torch::randn({rows, C}, o),
           torch::randn({n, C}, o));
}

TEST(RowGather, RejectsNonInjectiveOrOutOfRangeIndices) {
  const torch::Tensor x = torch::randn({3, 2});
  const auto msg = [](auto f) {
    try {
      f();
    } catch (const c10::Error& e) {
      return std::string(e.what_without_backtrace());
    }
    return std::string();
  };
  EXPECT_NE(msg([&] {
              scatter_rows(x, torch::tensor({0, 2, 0}, torch::kInt64), 4);
            }).find("repeats index[0]"),
            std::string::npos);
  EXPECT_NE(msg([&] {
              scatter_rows(x, torch::tensor({0, 1, 4}, torch::kInt64), 4);
            }).find("index[2] = 4"),
            std::string::npos);
  EXPECT_THROW(gather_rows(x, torch::tensor({1, 1}, torch::kInt64)), c10::Error);
  EXPECT_THROW(gather_rows(x, torch::tensor({1}, torch::kInt32)), c10::Error);
  EXPECT_THROW(scatter_rows(x, torch::tensor({0, 1}, torch::kInt64), 4), c10::Error);
}

}  // namespace
