// KernelMap (neighbour table) against brute force, SubMConv3d cpu vs ref vs dense conv3d, and the
// official golden SubMConv3d output of enc0.block0 (case B).
#include <gtest/gtest.h>

#include <functional>
#include <memory>
#include <random>
#include <set>
#include <tuple>

#include "golden_support.hpp"
#include "premamba/kernel_map.hpp"
#include "premamba/ops/submanifold_conv.hpp"

using namespace premamba;
using namespace premamba::testing;
using premamba::ops::submanifold_conv3d;
using premamba::ops::submanifold_conv3d_cpu;
using premamba::ops::submanifold_conv3d_ref;

namespace {

struct Sites {
  torch::Tensor batch;  // [n] int64
  torch::Tensor grid;   // [n, 3] int64
};

/// n distinct random sites in [0, ext)^3 for each of `batches` batch elements (interleaved rows).
Sites random_sites(int64_t n, int64_t ext_x, int64_t ext_y, int64_t ext_t, int batches,
                   uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::set<std::tuple<int64_t, int64_t, int64_t, int64_t>> seen;
  std::vector<int64_t> b, g;
  while (int64_t(b.size()) < n) {
    const int64_t bb = int64_t(rng() % uint64_t(batches)), x = int64_t(rng() % uint64_t(ext_x)),
                  y = int64_t(rng() % uint64_t(ext_y)), t = int64_t(rng() % uint64_t(ext_t));
    if (!seen.insert({bb, x, y, t}).second) continue;
    b.push_back(bb);
    g.insert(g.end(), {x, y, t});
  }
  Sites s;
  s.batch = torch::tensor(b, torch::kInt64);
  s.grid = torch::tensor(g, torch::kInt64).reshape({n, 3});
  return s;
}

/// O(n^2) neighbour table by the definition.
torch::Tensor brute_force_table(const Sites& s) {
  const int64_t n = s.batch.size(0);
  auto b = s.batch.accessor<int64_t, 1>();
  auto g = s.grid.accessor<int64_t, 2>();
  torch::Tensor nbr = torch::full({n, 27}, -1, torch::kInt32);
  auto a = nbr.accessor<int32_t, 2>();
  for (int64_t p = 0; p < n; ++p)
    for (int64_t q = 0; q < n; ++q) {
      if (b[p] != b[q]) continue;
      const int64_t d0 = g[q][0] - g[p][0], d1 = g[q][1] - g[p][1], d2 = g[q][2] - g[p][2];
      if (std::abs(d0) > 1 || std::abs(d1) > 1 || std::abs(d2) > 1) continue;
      a[p][KernelMap::tap(int(d0 + 1), int(d1 + 1), int(d2 + 1))] = int32_t(q);
    }
  return nbr;
}

/// Dense reference: scatter the active sites into [B, Cin, X, Y, T], torch conv3d with the KRSC
/// weight permuted to [Cout, Cin, 3, 3, 3], padding 1, then read the active sites back.
torch::Tensor dense_reference(const torch::Tensor& feat, const Sites& s, const torch::Tensor& w,
                              const torch::Tensor& bias) {
  const int64_t B = s.batch.max().item<int64_t>() + 1;
  const auto mx = std::get<0>(s.grid.max(0));
  const int64_t X = mx[0].item<int64_t>() + 1, Y = mx[1].item<int64_t>() + 1,
                T = mx[2].item<int64_t>() + 1;
  torch::Tensor dense = torch::zeros({B, X, Y, T, feat.size(1)}, torch::kFloat64);
  const auto bi = s.batch, xi = s.grid.select(1, 0), yi = s.grid.select(1, 1),
             ti = s.grid.select(1, 2);
  dense.index_put_({bi, xi, yi, ti}, feat.to(torch::kFloat64));
  dense = dense.permute({0, 4, 1, 2, 3}).contiguous();  // [B, Cin, X, Y, T]
  const torch::Tensor out = torch::conv3d(dense, w.permute({0, 4, 1, 2, 3}).to(torch::kFloat64),
                                          bias.to(torch::kFloat64), 1, 1);  // [B, Cout, X, Y, T]
  return out.permute({0, 2, 3, 4, 1}).index({bi, xi, yi, ti}).to(torch::kFloat32);  // [n, Cout]
}

torch::Tensor randn(std::vector<int64_t> shape, uint64_t seed) {
  torch::manual_seed(seed);
  return torch::randn(shape, torch::kFloat32);
}

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const c10::Error& e) {
    return e.what_without_backtrace();
  }
  return "";
}

}  // namespace

TEST(KernelMap, MatchesBruteForceOnRandomSetsWithTwoBatchElements) {
  int cases = 0;
  for (uint64_t seed = 1; seed <= 6; ++seed) {
    const int batches = seed % 3 == 0 ? 1 : 2;
    // Dense-ish (small extent) and sparse sets, some touching coordinate 0.
    const Sites s = seed % 2 ? random_sites(300, 8, 7, 6, batches, seed)
                             : random_sites(400, 40, 30, 5, batches, seed);
    const KernelMap km(s.batch, s.grid);
    ASSERT_EQ(km.size(), s.batch.size(0));
    const torch::Tensor want = brute_force_table(s);
    ASSERT_TRUE(torch::equal(km.neighbours(), want)) << "seed " << seed;
    EXPECT_EQ(km.neighbours().scalar_type(), torch::kInt32);
    EXPECT_EQ(km.tap_counts()[KernelMap::kCenter], km.size());
    EXPECT_EQ(km.pair_count(), (want >= 0).sum().item<int64_t>());
    ++cases;
  }
  EXPECT_EQ(cases, 6);
}

TEST(KernelMap, TableIsSymmetricUnderTheMirrorTap) {
  const Sites s = random_sites(500, 10, 10, 6, 2, 42);
  const KernelMap km(s.batch, s.grid);
  auto a = km.neighbours().accessor<int32_t, 2>();
  for (int64_t p = 0; p < km.size(); ++p)
    for (int r = 0; r < 27; ++r) {
      const int32_t q = a[p][r];
      if (q < 0) continue;
      ASSERT_EQ(a[q][KernelMap::mirror(r)], p) << "p " << p << " tap " << r;
    }
  for (int r = 0; r < 27; ++r) EXPECT_EQ(km.tap_counts()[r], km.tap_counts()[KernelMap::mirror(r)]);
}

TEST(KernelMap, BatchElementsNeverMixAndAcceptsInt32) {
  // The same coordinates in two batch elements: each site only sees its own element.
  torch::Tensor grid =
      torch::tensor({0, 0, 0, 1, 0, 0, 0, 0, 0, 1, 0, 0}, torch::kInt32).reshape({4, 3});
  torch::Tensor batch = torch::tensor({0, 0, 1, 1}, torch::kInt32);
  const KernelMap km(batch, grid);
  auto a = km.neighbours().accessor<int32_t, 2>();
  const int plus_x = KernelMap::tap(2, 1, 1), minus_x = KernelMap::tap(0, 1, 1);
  EXPECT_EQ(a[0][plus_x], 1);
  EXPECT_EQ(a[1][minus_x], 0);
  EXPECT_EQ(a[2][plus_x], 3);
  EXPECT_EQ(a[3][minus_x], 2);
  EXPECT_EQ(km.pair_count(), 4 + 4);
}

TEST(KernelMap, DeterministicAcrossThreadCounts) {
  const Sites s = random_sites(20000, 60, 50, 10, 2, 7);
  const int threads = at::get_num_threads();
  at::set_num_threads(1);
  const KernelMap one(s.batch, s.grid);
  at::set_num_threads(std::max(2, threads));
  const KernelMap many(s.batch, s.grid);
  at::set_num_threads(threads);
  EXPECT_TRUE(torch::equal(one.neighbours(), many.neighbours()));
}

TEST(KernelMap, EmptyAndLargeCoordinates) {
  const KernelMap empty(torch::zeros({0}, torch::kInt64), torch::zeros({0, 3}, torch::kInt64));
  EXPECT_EQ(empty.size(), 0);
  EXPECT_EQ(empty.neighbours().sizes(), (std::vector<int64_t>{0, 27}));
  // The 16-bit edges: 0 and 65535 in every field, neighbours outside are simply absent.
  torch::Tensor grid =
      torch::tensor({65535, 65535, 65535, 65534, 65535, 65535, 0, 0, 0}, torch::kInt64)
          .reshape({3, 3});
  const KernelMap km(torch::tensor({65535, 65535, 65535}, torch::kInt64), grid);
  auto a = km.neighbours().accessor<int32_t, 2>();
  EXPECT_EQ(a[0][KernelMap::tap(0, 1, 1)], 1);
  EXPECT_EQ(a[1][KernelMap::tap(2, 1, 1)], 0);
  EXPECT_EQ(km.pair_count(), 3 + 2);
}

TEST(KernelMap, RejectsBadInputsNamingTheValue) {
  const auto b = torch::zeros({2}, torch::kInt64);
  auto g = torch::tensor({1, 2, 3, 4, 5, 6}, torch::kInt64).reshape({2, 3});
  EXPECT_NE(error_of([&] {
              (void)KernelMap(b, g.index({torch::indexing::Slice(), 0}));
            }).find("grid_coord must be [n, 3], got [2]"),
            std::string::npos);
  EXPECT_NE(
      error_of([&] { (void)KernelMap(torch::zeros({3}, torch::kInt64), g); }).find("differ in n"),
      std::string::npos);
  EXPECT_NE(error_of([&] { (void)KernelMap(b, g.to(torch::kFloat32)); }).find("integer tensor"),
            std::string::npos);
  auto neg = g.clone();
  neg[1][2] = -1;
  EXPECT_NE(error_of([&] { (void)KernelMap(b, neg); }).find("grid_coord[1, 2] = -1"),
            std::string::npos);
  auto big = g.clone();
  big[0][0] = 65536;
  EXPECT_NE(error_of([&] { (void)KernelMap(b, big); }).find("grid_coord[0, 0] = 65536"),
            std::string::npos);
  EXPECT_NE(error_of([&] {
              (void)KernelMap(torch::tensor({0, 70000}, torch::kInt64), g);
            }).find("batch[1] = 70000"),
            std::string::npos);
  auto dup = torch::tensor({1, 2, 3, 9, 9, 9, 1, 2, 3}, torch::kInt64).reshape({3, 3});
  EXPECT_NE(error_of([&] {
              (void)KernelMap(torch::zeros({3}, torch::kInt64), dup);
            }).find("rows 0 and 2 are the same site"),
            std::string::npos);
}

TEST(SubmConv, CpuMatchesRefOnRandomData) {
  struct Shape {
    int64_t n, cin, cout;
    bool bias;
  };
  for (const Shape& sh : {Shape{300, 16, 16, true}, Shape{500, 32, 32, true},
                          Shape{200, 5, 7, false}, Shape{1, 3, 2, true}}) {
    const Sites s = random_sites(sh.n, 12, 10, 6, 2, uint64_t(sh.n + sh.cin));
    const KernelMap km(s.batch, s.grid);
    const auto f = randn({sh.n, sh.cin}, 1), w = randn({sh.cout, 3, 3, 3, sh.cin}, 2);
    const auto b = sh.bias ? randn({sh.cout}, 3) : torch::Tensor();
    const auto ref = submanifold_conv3d_ref(f, km, w, b);
    const auto cpu = submanifold_conv3d_cpu(f, km, w, b);
    ASSERT_EQ(cpu.sizes(), (std::vector<int64_t>{sh.n, sh.cout}));
    // fp32 (cpu) against double (ref) accumulation: bounded by the sum of |terms|.
    const auto abs_sum = submanifold_conv3d_ref(f.abs(), km, w.abs(), sh.bias ? b.abs() : b);
    const double excess = ((cpu - ref).abs() - (4e-6 * abs_sum + 1e-6)).max().item<double>();
    EXPECT_LE(excess, 0) << sh.n << " " << sh.cin << " " << sh.cout;
    EXPECT_TRUE(all_close(cpu, ref, 1e-4, 1e-4)) << sh.n << " " << sh.cin << " " << sh.cout;
    EXPECT_TRUE(torch::equal(submanifold_conv3d(f, km, w, b), cpu));
  }
}

TEST(SubmConv, CpuEqualsRefExactlyOnSmallIntegers) {
  // Small integer features, weights and bias: every partial sum is exact in float32, so the two
  // implementations must agree bit for bit whatever their summation order.
  const Sites s = random_sites(800, 10, 10, 8, 2, 77);
  const KernelMap km(s.batch, s.grid);
  torch::manual_seed(78);
  const auto f = torch::randint(-4, 5, {800, 32}).to(torch::kFloat32);
  const auto w = torch::randint(-4, 5, {24, 3, 3, 3, 32}).to(torch::kFloat32);
  const auto b = torch::randint(-4, 5, {24}).to(torch::kFloat32);
  const auto cpu = submanifold_conv3d_cpu(f, km, w, b);
  EXPECT_TRUE(torch::equal(cpu, submanifold_conv3d_ref(f, km, w, b)));
  EXPECT_GT(cpu.abs().max().item<float>(), 16.f);  // not trivially zero
}

TEST(SubmConv, NonContiguousInputsAndThreadCountInvariance) {
  const Sites s = random_sites(3000, 30, 30, 6, 2, 9);
  const KernelMap km(s.batch, s.grid);
  const auto f = randn({16, 3000}, 4).t();                              // [n, 16], non-contiguous
  const auto w = randn({16, 16, 3, 3, 3}, 5).permute({1, 2, 3, 4, 0});  // [16, 3, 3, 3, 16] view
  ASSERT_FALSE(f.is_contiguous());
  ASSERT_FALSE(w.is_contiguous());
  const auto b = randn({16}, 6);
  const int threads = at::get_num_threads();
  at::set_num_threads(1);
  const auto one = submanifold_conv3d(f, km, w, b);
  at::set_num_threads(std::max(2, threads));
  const auto many = submanifold_conv3d(f, km, w, b);
  at::set_num_threads(threads);
  EXPECT_TRUE(torch::equal(one, many));
  EXPECT_TRUE(
      all_close(one, submanifold_conv3d_ref(f.contiguous(), km, w.contiguous(), b), 1e-5, 1e-5));
}

TEST(SubmConv, MatchesDenseConv3dOnAFullGrid) {
  // Every site of a 5 x 4 x 3 grid (two batch elements) is active: plain conv3d, padding 1.
  std::vector<int64_t> bv, gv;
  for (int64_t bb = 0; bb < 2; ++bb)
    for (int64_t t = 0; t < 3; ++t)
      for (int64_t x = 0; x < 5; ++x)
        for (int64_t y = 0; y < 4; ++y) {
          bv.push_back(bb);
          gv.insert(gv.end(), {x, y, t});
        }
  Sites s{torch::tensor(bv, torch::kInt64), torch::tensor(gv, torch::kInt64).reshape({-1, 3})};
  const int64_t n = s.batch.size(0);
  const KernelMap km(s.batch, s.grid);
  EXPECT_EQ(km.tap_counts()[KernelMap::tap(0, 0, 0)], 2 * 4 * 3 * 2);  // x, y, t >= 1
  const auto f = randn({n, 6}, 11), w = randn({5, 3, 3, 3, 6}, 12), b = randn({5}, 13);
  const auto want = dense_reference(f, s, w, b);
  EXPECT_TRUE(all_close(submanifold_conv3d(f, km, w, b), want, 1e-5, 1e-5));
  EXPECT_TRUE(all_close(submanifold_conv3d_ref(f, km, w, b), want, 1e-5, 1e-5));
}

TEST(SubmConv, MatchesDenseConv3dOnASparseSet) {
  // Asymmetric extents so that a swapped axis or a flipped kernel would show.
  const Sites s = random_sites(400, 14, 9, 6, 2, 21);
  const KernelMap km(s.batch, s.grid);
  const auto f = randn({400, 8}, 14), w = randn({4, 3, 3, 3, 8}, 15), b = randn({4}, 16);
  const auto want = dense_reference(f, s, w, b);
  EXPECT_TRUE(all_close(submanifold_conv3d(f, km, w, b), want, 1e-5, 1e-5));
  // A single non-zero weight tap picks exactly one neighbour direction.
  auto w1 = torch::zeros({1, 3, 3, 3, 1});
  w1[0][2][1][0][0] = 1.f;  // tap r = (2, 1, 0): input at (x + 1, y, t - 1)
  const auto f1 = torch::arange(400, torch::kFloat32).reshape({400, 1}) + 1;
  const auto o1 = submanifold_conv3d(f1, km, w1, torch::Tensor());
  auto g = s.grid.accessor<int64_t, 2>();
  auto bb = s.batch.accessor<int64_t, 1>();
  for (int64_t p = 0; p < 400; ++p) {
    float want1 = 0;
    for (int64_t q = 0; q < 400; ++q)
      if (bb[q] == bb[p] && g[q][0] == g[p][0] + 1 && g[q][1] == g[p][1] && g[q][2] == g[p][2] - 1)
        want1 = float(q + 1);
    ASSERT_EQ(o1[p][0].item<float>(), want1) << p;
  }
}

TEST(SubmConv, RejectsBadArgumentsNamingTheShapes) {
  const Sites s = random_sites(10, 5, 5, 5, 1, 3);
  const KernelMap km(s.batch, s.grid);
  const auto f = randn({10, 4}, 1), w = randn({6, 3, 3, 3, 4}, 2), b = randn({6}, 3);
  EXPECT_NE(error_of([&] {
              submanifold_conv3d(randn({9, 4}, 1), km, w, b);
            }).find("features [9, 4] has 9 rows but the kernel map has 10 sites"),
            std::string::npos);
  EXPECT_NE(error_of([&] {
              submanifold_conv3d(f, km, randn({6, 3, 3, 3, 5}, 1), b);
            }).find("expects Cin = 5 but features [10, 4] has 4"),
            std::string::npos);
  EXPECT_NE(error_of([&] {
              submanifold_conv3d(f, km, randn({6, 4, 3, 3, 3}, 1), b);
            }).find("weight must be [Cout, 3, 3, 3, Cin] (KRSC), got [6, 4, 3, 3, 3]"),
            std::string::npos);
  EXPECT_NE(error_of([&] {
              submanifold_conv3d(f, km, w, randn({5}, 1));
            }).find("bias [5] does not match Cout = 6"),
            std::string::npos);
  EXPECT_NE(error_of([&] { submanifold_conv3d(f.to(torch::kFloat64), km, w, b); }).find("float32"),
            std::string::npos);
  EXPECT_NE(error_of([&] { submanifold_conv3d(f, KernelMap(), w, b); }).find("kernel map is empty"),
            std::string::npos);
}

// Official SubMConv3d outputs (enc0.block0 and dec0.block0 of case B, recorded by forward hooks).
// Both stage-0 convolutions share one kernel map, as spconv's indice_key "stage0" does.
TEST(SubmConv, GoldenStage0CpeConvs) {
  struct Conv {
    std::string part, input, output, param;
  };
  const std::vector<Conv> convs = {
      {"single_stage0", "stdf_out", "enc0.block0__cpe_conv_out", "backbone.enc.enc0.block0.cpe.0"},
      {"single_dec", "dec0.up__sparse_conv_features", "dec0.block0__cpe_conv_out",
       "backbone.dec.dec0.block0.cpe.0"}};
  const auto& ck = synthetic_checkpoint();
  int checked = 0;
  for (const std::string& c : golden_cases()) {
    std::unique_ptr<KernelMap> km;  // built on first use, reused by the second conv
    for (const Conv& cv : convs) {
      const auto arrays = golden_arrays(c, cv.part);
      if (!arrays.count(cv.output)) continue;
      const torch::Tensor* w = ck.find(cv.param + ".weight");
      const torch::Tensor* b = ck.find(cv.param + ".bias");
      ASSERT_NE(w, nullptr) << "checkpoint key " << cv.param << ".weight";
      ASSERT_NE(b, nullptr) << "checkpoint key " << cv.param << ".bias";
      ASSERT_EQ(w->sizes(), (std::vector<int64_t>{16, 3, 3, 3, 16})) << cv.param;
      ASSERT_EQ(b->sizes(), (std::vector<int64_t>{16})) << cv.param;
      if (!km) {
        const auto in = golden_arrays(c, "single_in");
        km = std::make_unique<KernelMap>(in.at("batch").reshape({-1}),  // [n]
                                         in.at("grid_coord"));          // [n, 3]
      }
      const torch::Tensor feat = arrays.at(cv.input).to(torch::kFloat32);  // [n, 16]
      const torch::Tensor want = arrays.at(cv.output);                     // [n, 16]
      ASSERT_EQ(feat.size(0), km->size()) << c << " " << cv.input;
      const torch::Tensor got = submanifold_conv3d(feat, *km, *w, *b);  // [n, 16]
      EXPECT_TRUE(all_close(got, want)) << c << " " << cv.output;
      const torch::Tensor ref = submanifold_conv3d_ref(feat, *km, *w, *b);
      EXPECT_TRUE(all_close(ref, want)) << c << " " << cv.output << " (ref)";
      std::cout << "[ golden ] " << c << " " << cv.output << ": n = " << km->size()
                << ", pairs = " << km->pair_count() << ", max abs err cpu "
                << (got - want).abs().max().item<double>() << ", ref "
                << (ref - want).abs().max().item<double>() << "\n";
      ++checked;
    }
  }
  if (golden_cases().empty()) GTEST_SKIP() << "no golden data in " << golden_dir();
  EXPECT_GE(checked, 1) << "no golden case has a recorded cpe_conv_out";
}
