// The training passes' tiled matrix products (src/ops/train_gemm.hpp) against LibTorch's mm, on
// the layouts the passes hand them: row-strided views, weights read transposed in place, a
// bias, accumulation into a view, row counts across several tiles with a partial last one; and
// the same bits for any thread count.
// Breaks they catch: a tile's row offset or leading dimension wrong (the views), a transposed
// weight read as untransposed, a partial product left out of the sum.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <algorithm>

#include "ops/train_gemm.hpp"

namespace {

namespace tg = premamba::ops::train_gemm;

double rel(const torch::Tensor& x, const torch::Tensor& ref) {
  const double den = ref.norm().item<double>();
  return (x - ref).norm().item<double>() / (den > 0 ? den : 1.0);
}

TEST(TrainGemm, ProductsMatchTorchOnTheLayoutsOfThePasses) {
  torch::manual_seed(3);
  for (const int64_t n : {int64_t(1), int64_t(700), int64_t(5000), int64_t(9001)}) {
    SCOPED_TRACE("rows " + std::to_string(n));
    const torch::Tensor x = torch::randn({n, 40});   // [n, 40]: a view of its first 24 columns
    const torch::Tensor a = x.narrow(1, 3, 24);      // row stride 40
    const torch::Tensor w = torch::randn({48, 24});  // weight [out, in], read as w^T
    const torch::Tensor bias = torch::randn({48});
    EXPECT_LE(rel(tg::mm(a, w.t()), torch::mm(a, w.t())), 1e-6);
    EXPECT_LE(rel(tg::mm(a, w.t(), bias), torch::addmm(bias, a, w.t())), 1e-6);
    const torch::Tensor w2 = torch::randn({24, 48});  // untransposed [K, N]
    EXPECT_LE(rel(tg::mm(a, w2), torch::mm(a, w2)), 1e-6);
    // Into a strided view, replacing and accumulating; the columns beside it untouched.
    torch::Tensor out = torch::randn({n, 60});
    const torch::Tensor before = out.clone();
    tg::mm_into(out.narrow(1, 5, 48), a, w2, 0.f);
    EXPECT_LE(rel(out.narrow(1, 5, 48), torch::mm(a, w2)), 1e-6);
    tg::mm_into(out.narrow(1, 5, 48), a, w2, 1.f);
    EXPECT_LE(rel(out.narrow(1, 5, 48), 2 * torch::mm(a, w2)), 1e-6);
    EXPECT_TRUE(torch::equal(out.narrow(1, 0, 5), before.narrow(1, 0, 5)));
    EXPECT_TRUE(torch::equal(out.narrow(1, 53, 7), before.narrow(1, 53, 7)));
    // a^T b over row tiles, b a view too.
    const torch::Tensor b = torch::randn({n, 70}).narrow(1, 10, 33);
    EXPECT_LE(rel(tg::mm_tn(a, b), a.t().mm(b)), 1e-5);
    // float64 goes through LibTorch itself.
    EXPECT_TRUE(torch::allclose(tg::mm_tn(a.to(torch::kFloat64), b.to(torch::kFloat64)),
                                a.t().to(torch::kFloat64).mm(b.to(torch::kFloat64))));
  }
}

TEST(TrainGemm, ResultsDoNotDependOnTheThreadCount) {
  torch::manual_seed(4);
  const torch::Tensor a = torch::randn({9001, 64}), w = torch::randn({96, 64});
  const torch::Tensor b = torch::randn({9001, 32});
  const int threads = at::get_num_threads();
  at::set_num_threads(1);
  const torch::Tensor p1 = tg::mm(a, w.t()), q1 = tg::mm_tn(a, b);
  at::set_num_threads(std::max(2, threads));
  const torch::Tensor p2 = tg::mm(a, w.t()), q2 = tg::mm_tn(a, b);
  at::set_num_threads(threads);
  EXPECT_TRUE(torch::equal(p1, p2));
  EXPECT_TRUE(torch::equal(q1, q2));
}

}  // namespace
