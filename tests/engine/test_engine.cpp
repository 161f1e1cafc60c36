// The fast inference engine against the reference modules: its vector math against libm, its
// dense and sparse kernels against plain products, the fused MS3M and Block against the
// LibTorch modules on random shapes (0, 1 and sizes that are no multiple of the vector width,
// several batch elements, empty windows), for every instruction set this CPU runs; and the
// whole network, fast against reference, on the golden inputs, with 1 and 2 threads (the fused
// MS3M is bit-identical for 1 and 2 threads; the network is deterministic per thread count).
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>
#include <random>

#include "engine/fused_torch.hpp"
#include "golden_support.hpp"
#include "premamba/cloud.hpp"
#include "premamba/engine.hpp"
#include "premamba/ops/submanifold_conv.hpp"
#include "premamba/pre_mamba.hpp"
#include "premamba/test_protocol.hpp"

namespace {

using namespace premamba;
using premamba::testing::all_close;
using premamba::testing::kernel_tables;

/// |got - want| <= tol * max(1, max |want|) everywhere: two float32 evaluations of a deep chain
/// agree to rounding relative to the values' scale, not to each small entry (the reference
/// itself is this close to the official golden values, docs/benchmarks.md).
::testing::AssertionResult close_to_scale(const torch::Tensor& got, const torch::Tensor& want,
                                          double tol = 1e-5) {
  if (got.sizes() != want.sizes())
    return ::testing::AssertionFailure() << "shape " << got.sizes() << " vs " << want.sizes();
  if (got.numel() == 0) return ::testing::AssertionSuccess();
  const double scale = std::max(1.0, want.abs().max().item<double>());
  const double diff =
      (got.to(torch::kFloat64) - want.to(torch::kFloat64)).abs().max().item<double>();
  if (diff <= tol * scale) return ::testing::AssertionSuccess();
  return ::testing::AssertionFailure()
         << "max abs diff " << diff << " > " << tol << " x scale " << scale;
}

/// Restores the engine selection and thread count on scope exit.
struct EngineGuard {
  InferenceEngine e = inference_engine();
  int threads = torch::get_num_threads();
  ~EngineGuard() {
    set_inference_engine(e);
    torch::set_num_threads(threads);
  }
};

TEST(Engine, TablesIncludeGenericAndTheDefaultIsTheWidest) {
  const auto t = kernel_tables();
  ASSERT_GE(t.size(), 1u);
  EXPECT_STREQ(t.back()->name, "generic");
  if (!std::getenv("PREMAMBA_SIMD")) {
    EXPECT_EQ(&engine::kernels(), t.front());
  }
  EXPECT_EQ(simd_level(), engine::kernels().name);
  EXPECT_EQ(parse_inference_engine("reference"), InferenceEngine::reference);
  EXPECT_THROW(parse_inference_engine("turbo"), std::invalid_argument);
}

TEST(Engine, VectorMathMatchesLibm) {
  std::vector<float> x;
  for (float v = -100.f; v <= 100.f; v += 0.37f) x.push_back(v);
  for (float v = -3.f; v <= 3.f; v += 0.001f) x.push_back(v);
  x.push_back(0.f);
  x.push_back(20.f);
  x.push_back(20.0001f);
  const auto ref = [](int f, double v) {
    switch (f) {
      case 0: return std::exp(std::clamp(v, -87.0, 88.0));
      case 1: return 1 / (1 + std::exp(-v));
      case 2: return v / (1 + std::exp(-v));
      case 3: return v > 20 ? v : std::log1p(std::exp(v));
      default: return 0.5 * v * (1 + std::erf(v / std::sqrt(2.0)));
    }
  };
  for (const auto* kt : kernel_tables()) {
    for (int f = 0; f < 5; ++f) {
      SCOPED_TRACE(std::string(kt->name) + " f=" + std::to_string(f));
      std::vector<float> y(x.size());
      kt->math(f, x.data(), y.data(), int64_t(x.size()));
      double worst = 0;
      for (size_t i = 0; i < x.size(); ++i) {
        const double want = ref(f, x[i]);
        const double err = std::abs(y[i] - want) / (1e-30 + std::abs(want));
        // relative error, except near zeros of the function (sigmoid / SiLU / GELU tails)
        if (std::abs(want) > 1e-6) worst = std::max(worst, err);
        EXPECT_LE(std::abs(y[i] - want), 1e-6 * std::max(1.0, std::abs(want))) << x[i];
      }
      EXPECT_LT(worst, 2e-6) << "worst relative error";
    }
  }
}

// Far outside the range the functions are defined on (a corrupt feature, an extreme dt * A):
// finite, the right limit, never NaN. exp clamps to [exp(-87), exp(88)].
TEST(Engine, VectorMathHoldsAtExtremeInputs) {
  const std::vector<float> x = {-1e30f, -1e8f, -1000.f, -100.f, 100.f, 1000.f, 1e8f, 1e30f};
  for (const auto* kt : kernel_tables()) {
    for (int f = 0; f < 5; ++f) {
      SCOPED_TRACE(std::string(kt->name) + " f=" + std::to_string(f));
      std::vector<float> y(x.size());
      kt->math(f, x.data(), y.data(), int64_t(x.size()));
      for (size_t i = 0; i < x.size(); ++i) {
        ASSERT_TRUE(std::isfinite(y[i])) << x[i] << " -> " << y[i];
        const bool neg = x[i] < 0;
        switch (f) {
          case 0:
            EXPECT_NEAR(y[i], neg ? std::exp(-87.f) : std::exp(88.f), neg ? 1e-40 : 1e32) << x[i];
            break;
          case 1: EXPECT_NEAR(y[i], neg ? 0.f : 1.f, 1e-6) << x[i]; break;
          case 2:  // SiLU: 0 below, x above
          case 3:  // softplus: 0 below, x above
          case 4:  // GELU: 0 below, x above
            if (neg)
              EXPECT_NEAR(y[i], 0.f, 1e-6) << x[i];
            else
              EXPECT_NEAR(y[i], x[i], 1e-6 * x[i]) << x[i];
            break;
        }
      }
    }
  }
}

TEST(Engine, DenseKernelMatchesMatmul) {
  torch::manual_seed(1);
  for (const auto* kt : kernel_tables()) {
    for (int64_t K : {1, 3, 16, 33}) {
      for (int64_t N : {1, 5, 16, 17, 96}) {
        for (int64_t m : {0, 1, 3, 4, 5, 130}) {
          SCOPED_TRACE(std::string(kt->name) + " K=" + std::to_string(K) +
                       " N=" + std::to_string(N) + " m=" + std::to_string(m));
          const int64_t Np = engine::round_up(N, kt->width);
          const torch::Tensor a = torch::randn({m, K}), w = torch::randn({K, N}),
                              b = torch::randn({N});
          const torch::Tensor wp = torch::zeros({K, Np}), bp = torch::zeros({Np});
          wp.narrow(1, 0, N).copy_(w);
          bp.narrow(0, 0, N).copy_(b);
          torch::Tensor out = torch::full({m, N}, 7.f);
          engine::DenseArgs d{wp.data_ptr<float>(), bp.data_ptr<float>(), K, Np};
          kt->dense(a.data_ptr<float>(), K, d, out.data_ptr<float>(), N, N, 0, m);
          EXPECT_TRUE(all_close(out, torch::addmm(b, a, w), 1e-5, 1e-5));
        }
      }
    }
  }
}

TEST(Engine, SparseConvKernelMatchesReference) {
  torch::manual_seed(2);
  for (const auto* kt : kernel_tables()) {
    for (auto [cin, cout, n] : std::vector<std::array<int64_t, 3>>{
             {1, 1, 1}, {3, 5, 40}, {16, 16, 300}, {32, 32, 200}, {16, 33, 50}, {5, 130, 30}}) {
      SCOPED_TRACE(std::string(kt->name) + " " + std::to_string(cin) + "->" + std::to_string(cout) +
                   " n=" + std::to_string(n));
      // Random distinct sites in a small box so that neighbours exist.
      std::mt19937_64 rng(uint64_t(n * 31 + cin));
      std::set<std::array<int64_t, 3>> sites;
      while (int64_t(sites.size()) < n)
        sites.insert({int64_t(rng() % 8), int64_t(rng() % 8), int64_t(rng() % 8)});
      torch::Tensor grid = torch::empty({n, 3}, torch::kInt64);
      int64_t i = 0;
      for (const auto& s : sites) {
        for (int c = 0; c < 3; ++c) grid[i][c] = s[size_t(c)];
        ++i;
      }
      const KernelMap km(torch::zeros({n}, torch::kInt64), grid);
      const torch::Tensor x = torch::randn({n, cin}),
                          w = torch::randn({cout, 3, 3, 3, cin}) / std::sqrt(27.0 * double(cin)),
                          b = torch::randn({cout});
      const int64_t coutp = engine::round_up(cout, kt->width);
      torch::Tensor wp = torch::zeros({27, cin, coutp}), bp = torch::zeros({coutp});
      wp.narrow(2, 0, cout).copy_(w.reshape({cout, 27, cin}).permute({1, 2, 0}));
      bp.narrow(0, 0, cout).copy_(b);
      torch::Tensor out = torch::empty({n, cout});
      kt->sparse_conv(x.data_ptr<float>(), cin, km.neighbours().data_ptr<int32_t>(),
                      wp.data_ptr<float>(), bp.data_ptr<float>(), cout, coutp,
                      out.data_ptr<float>(), 0, n);
      EXPECT_TRUE(all_close(out, ops::submanifold_conv3d_ref(x, km, w, b), 1e-5, 1e-5));
    }
  }
}

/// A random layout: B batch elements of the given sizes, points of element b contiguous, a
/// random serialization order inside each, windows drawn from `windows` (others left empty).
struct RandomLayout {
  torch::Tensor order, inverse, bt, offset;
};
RandomLayout random_layout(const std::vector<int64_t>& sizes, const std::vector<int>& windows,
                           uint64_t seed) {
  std::mt19937_64 rng(seed);
  const int64_t n = std::accumulate(sizes.begin(), sizes.end(), int64_t(0));
  RandomLayout r;
  r.order = torch::empty({n}, torch::kInt64);
  r.bt = torch::empty({n}, torch::kInt64);
  r.offset = torch::empty({int64_t(sizes.size())}, torch::kInt64);
  int64_t lo = 0;
  for (size_t b = 0; b < sizes.size(); ++b) {
    std::vector<int64_t> perm(size_t(sizes[b]));
    std::iota(perm.begin(), perm.end(), lo);
    std::shuffle(perm.begin(), perm.end(), rng);
    for (int64_t j = 0; j < sizes[b]; ++j) {
      r.order[lo + j] = perm[size_t(j)];
      r.bt[lo + j] = int64_t(b) * 5 + windows[rng() % windows.size()];
    }
    lo += sizes[b];
    r.offset[int64_t(b)] = lo;
  }
  r.inverse = torch::empty({n}, torch::kInt64);
  if (n) r.inverse.index_put_({r.order}, torch::arange(n, torch::kInt64));
  return r;
}

/// Non-default parameters everywhere (biases, LayerNorm affine, A_log, D), values O(1).
void randomise(torch::nn::Module& m, uint64_t seed) {
  torch::manual_seed(seed);
  torch::NoGradGuard g;
  for (auto& p : m.named_parameters()) {
    if (p.key().find("A_log") != std::string::npos)
      p.value().copy_(torch::log(torch::rand(p.value().sizes()) * 15 + 0.5));
    else if (p.key().find("norm") != std::string::npos &&
             p.key().find("weight") != std::string::npos)
      p.value().copy_(1 + 0.3 * torch::randn(p.value().sizes()));
    else
      p.value().copy_(torch::randn(p.value().sizes()) /
                      std::sqrt(double(p.value().numel() / p.value().size(0) + 1)));
  }
}

/// Window picks where windows 2 and 4 get one point in about 40.
std::vector<int> sparse_windows() {
  std::vector<int> w(78, 0);
  for (size_t i = 0; i < w.size(); ++i) w[i] = i % 2 ? 1 : 3;
  w.push_back(2);
  w.push_back(4);
  return w;
}

TEST(Engine, FusedMssmMatchesTheModuleOnRandomShapes) {
  EngineGuard guard;
  struct Case {
    int64_t C;
    std::vector<int64_t> sizes;
    std::vector<int> windows;
  };
  const std::vector<Case> cases = {
      {16, {0}, {0}},
      {16, {1}, {0}},
      {3, {2}, {0, 4}},
      {16, {7}, {0, 1, 2, 3, 4}},
      {20, {300}, {0, 1, 3}},
      {32, {257}, {0, 1, 2, 3, 4}},
      {16, {120, 37}, {0, 2, 4}},
      {1, {50, 3, 90}, {1, 2}},
      {32, {1000}, {0, 1, 2, 3, 4}},
      // Longer than the forward's chunk of 8192 positions: the scan's states cross chunks,
      // and a sparse window (1 point in ~40) reads single-path rows far outside the chunk.
      {16, {8193}, {0, 1, 2, 3, 4}},
      {16, {8300, 2500}, sparse_windows()},
      {32, {17000}, sparse_windows()},
  };
  uint64_t seed = 10;
  for (const Case& c : cases) {
    const RandomLayout r = random_layout(c.sizes, c.windows, ++seed);
    const MssmSequences seq = mssm_sequences(r.order, r.inverse, r.bt, r.offset, 5);
    MultiScaleStateSpaceModelBlock block(c.C, 5, 0);
    randomise(*block, seed);
    block->eval();
    torch::NoGradGuard no_grad;
    const torch::Tensor x = torch::randn({seq.n, c.C});
    if (seq.n == 0) {  // LibTorch's conv1d refuses a sequence shorter than its kernel
      set_inference_engine(InferenceEngine::fast);
      EXPECT_EQ(block->forward(x, seq).sizes(), (c10::IntArrayRef{0, c.C}));
      continue;
    }
    set_inference_engine(InferenceEngine::reference);
    const torch::Tensor want = block->forward(x, seq);
    for (const auto* kt : kernel_tables()) {
      SCOPED_TRACE(std::string(kt->name) + " C=" + std::to_string(c.C) +
                   " n=" + std::to_string(seq.n) + " B=" + std::to_string(seq.B));
      const auto pm = engine::prepare_mssm(*block->mamba, nullptr, *kt);
      torch::set_num_threads(1);
      const torch::Tensor one = engine::mssm_forward(*kt, *pm, seq, x, false);
      torch::set_num_threads(2);
      const torch::Tensor two = engine::mssm_forward(*kt, *pm, seq, x, false);
      EXPECT_TRUE(close_to_scale(two, want));
      EXPECT_TRUE(torch::equal(one, two)) << "the fused MS3M depends on the thread count";
      EXPECT_TRUE(close_to_scale(engine::mssm_forward(*kt, *pm, seq, x, true), want + x));
    }
    // Through the module: the fast engine is its inference path.
    set_inference_engine(InferenceEngine::fast);
    EXPECT_TRUE(close_to_scale(block->forward(x, seq), want));
  }
}

TEST(Engine, FusedBlockMatchesTheModule) {
  EngineGuard guard;
  for (auto [C, n, B] :
       std::vector<std::array<int64_t, 3>>{{16, 400, 1}, {32, 300, 2}, {5, 90, 1}, {16, 1, 1}}) {
    SCOPED_TRACE("C=" + std::to_string(C) + " n=" + std::to_string(n));
    std::mt19937_64 rng(uint64_t(C * 7 + n));
    // Random distinct sites per batch element (batch elements contiguous).
    std::vector<int64_t> per(size_t(B), n / B);
    per.back() += n - (n / B) * B;
    torch::Tensor grid = torch::empty({n, 3}, torch::kInt64), tn = torch::empty({n}, torch::kInt64);
    torch::Tensor offset = torch::empty({B}, torch::kInt64);
    int64_t row = 0;
    for (int64_t b = 0; b < B; ++b) {
      std::set<std::array<int64_t, 3>> sites;
      while (int64_t(sites.size()) < per[size_t(b)])
        sites.insert({int64_t(rng() % 20), int64_t(rng() % 20), int64_t(rng() % 10)});
      for (const auto& s : sites) {
        for (int c = 0; c < 3; ++c) grid[row][c] = s[size_t(c)];
        tn[row] = s[2] % 5;
        ++row;
      }
      offset[b] = row;
    }
    for (int64_t order_index : {0, 1}) {
      Block block(C, order_index);
      randomise(*block, uint64_t(n + order_index));
      block->eval();
      torch::NoGradGuard no_grad;
      auto make_state = [&] {
        PointState p;
        p.offset = offset;
        p.batch = batch_from_offset(offset);
        p.grid_coord = grid;
        p.tn = tn;
        p.bt = window_major_index(tn, p.batch);
        p.serial = serialize(grid, p.batch, default_curve_orders());
        torch::manual_seed(5);
        p.feat = torch::randn({n, C});
        p.sparse_feat = torch::randn({n, C});
        return p;
      };
      PointState ref = make_state(), fast = make_state();
      set_inference_engine(InferenceEngine::reference);
      block->forward(ref);
      set_inference_engine(InferenceEngine::fast);
      block->forward(fast);
      EXPECT_TRUE(close_to_scale(fast.feat, ref.feat));
      EXPECT_TRUE(torch::equal(fast.sparse_feat, fast.feat));
    }
  }
}

TEST(Engine, PreparedWeightsFollowParameterChanges) {
  EngineGuard guard;
  const RandomLayout r = random_layout({64}, {0, 1, 2, 3, 4}, 3);
  const MssmSequences seq = mssm_sequences(r.order, r.inverse, r.bt, r.offset, 5);
  MultiScaleStateSpaceModelBlock block(16, 5, 0);
  randomise(*block, 4);
  block->eval();
  torch::NoGradGuard no_grad;
  const torch::Tensor x = torch::randn({64, 16});
  set_inference_engine(InferenceEngine::fast);
  const torch::Tensor before = block->forward(x, seq);
  block->mamba->out_proj->weight.mul_(2);  // an in-place update, as an optimiser step does
  const torch::Tensor after = block->forward(x, seq);
  set_inference_engine(InferenceEngine::reference);
  EXPECT_TRUE(close_to_scale(after, block->forward(x, seq)));
  EXPECT_FALSE(close_to_scale(after, before));
}

TEST(Engine, WholeNetworkFastEqualsReferenceOnGoldenInputs) {
  EngineGuard guard;
  const auto cases = premamba::testing::golden_cases();
  ASSERT_FALSE(cases.empty()) << "no golden case in " << premamba::testing::golden_dir();
  PreMamba model = premamba::testing::official_model();
  torch::NoGradGuard no_grad;
  for (const auto& c : cases) {
    SCOPED_TRACE(c);
    const auto in = premamba::testing::golden_arrays(c, "single_in");
    const torch::Tensor feat = in.at("feat").to(torch::kFloat32);
    const torch::Tensor grid = in.at("grid_coord").to(torch::kInt64);
    const torch::Tensor tn = in.at("tn").to(torch::kInt64);
    const torch::Tensor offset = in.at("offset").to(torch::kInt64);
    auto run = [&](InferenceEngine e, int threads) {
      set_inference_engine(e);
      torch::set_num_threads(threads);
      OrderPermutation perm;
      perm.fixed = std::vector<int64_t>{0, 1, 3, 2};
      return model->forward(feat, grid, tn, offset, perm);
    };
    const torch::Tensor want = run(InferenceEngine::reference, 2);
    const torch::Tensor fast = run(InferenceEngine::fast, 2), again = run(InferenceEngine::fast, 2);
    EXPECT_TRUE(close_to_scale(fast, want));
    EXPECT_TRUE(torch::equal(fast, again)) << "the fast path is not deterministic";
    EXPECT_TRUE(close_to_scale(run(InferenceEngine::fast, 1), want));
  }
}

}  // namespace

namespace {

TEST(Engine, FusedStdfMatchesTheModule) {
  EngineGuard guard;
  for (int64_t n : {1, 2, 3, 17, 500}) {
    SCOPED_TRACE("n=" + std::to_string(n));
    StdfEmbedding stdf(16);
    randomise(*stdf, uint64_t(n));
    {  // non-trivial running statistics
      torch::NoGradGuard g;
      auto& bn = *stdf->stem_final->ptr(1)->as<torch::nn::BatchNorm1dImpl>();
      bn.running_mean.copy_(torch::randn({16}) * 0.1);
      bn.running_var.copy_(torch::rand({16}) + 0.5);
    }
    stdf->eval();
    torch::NoGradGuard no_grad;
    torch::Tensor feat = torch::rand({n, 5});
    feat.select(1, 0).mul_(346).floor_();
    feat.select(1, 1).mul_(260).floor_();
    feat.select(1, 3).copy_(torch::randint(0, 2, {n}) * 2 - 1);
    feat.select(1, 4).copy_(torch::randint(0, 5, {n}));
    const torch::Tensor order = torch::randperm(n, torch::kInt64);
    const torch::Tensor offset = torch::full({1}, n, torch::kInt64);
    set_inference_engine(InferenceEngine::reference);
    const torch::Tensor want = stdf->forward(feat, order, offset);
    for (const auto* kt : kernel_tables()) {
      SCOPED_TRACE(kt->name);
      const auto ps = engine::prepare_stdf(*stdf, *kt);
      EXPECT_TRUE(close_to_scale(engine::stdf_forward(*kt, *ps, feat, order), want));
    }
    set_inference_engine(InferenceEngine::fast);
    EXPECT_TRUE(close_to_scale(stdf->forward(feat, order, offset), want));
  }
}

}  // namespace
