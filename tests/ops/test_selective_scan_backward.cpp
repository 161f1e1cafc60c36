// Selective scan backward: the autograd wrapper's gradients (selective_scan_bwd_ref) against
// central finite differences of the double-precision forward, and its float32 forward against
// `selective_scan`.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <array>
#include <cmath>
#include <string>
#include <tuple>
#include <vector>

#include "engine/kernels.hpp"
#include "ops/with_kernels.hpp"
#include "premamba/ops/selective_scan.hpp"
#include "test_support.hpp"

namespace {

using premamba::ops::selective_scan;
using premamba::ops::selective_scan_autograd;
using premamba::ops::selective_scan_bwd_cpu;
using premamba::ops::selective_scan_bwd_ref;
using premamba::ops::selective_scan_ref;

constexpr int kInputs = 8;
const std::array<const char*, kInputs> kNames = {"u", "delta", "A", "B",
                                                 "C", "D",     "z", "delta_bias"};

/// u, delta, A, B, C, D, z, delta_bias; absent optional ones undefined.
using Inputs = std::array<torch::Tensor, kInputs>;

Inputs random_inputs(int64_t Bt, int64_t D, int64_t L, int64_t N, bool with_D, bool with_z,
                     bool with_bias, torch::ScalarType dtype, uint64_t seed) {
  torch::manual_seed(seed);
  const auto o = torch::TensorOptions().dtype(dtype);
  Inputs s;
  s[0] = torch::randn({Bt, D, L}, o);
  s[1] = torch::randn({Bt, D, L}, o) * 0.5;
  s[2] = -torch::exp(torch::randn({D, N}, o) * 0.5 + 0.5);  // A < 0
  s[3] = torch::randn({Bt, N, L}, o);
  s[4] = torch::randn({Bt, N, L}, o);
  if (with_D) s[5] = torch::randn({D}, o);
  if (with_z) s[6] = torch::randn({Bt, D, L}, o) * 2;
  if (with_bias) s[7] = torch::randn({D}, o) * 0.5 - 1;
  return s;
}

/// Without softplus, dt = delta + delta_bias must stay > 0 (as the model's would): with A < 0 a
/// negative dt makes the states grow as exp(|dt A|) per step.
void keep_dt_positive(Inputs& s) {
  s[1] = s[1].abs() + 0.1;
  if (s[7].defined()) s[7] = s[7].abs() * 0.2;
}

torch::Tensor run(const Inputs& s, bool softplus) {
  return selective_scan_autograd(s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], softplus);
}

// (with D, with z, with delta_bias, delta_softplus)
class SelectiveScanBackwardCases
    : public ::testing::TestWithParam<std::tuple<bool, bool, bool, bool>> {};

TEST_P(SelectiveScanBackwardCases, GradientsMatchFiniteDifferences) {
  const auto [with_D, with_z, with_bias, softplus] = GetParam();
  const int64_t Bt = 2, D = 3, L = 7, N = 4;
  const uint64_t seed = 17 + 8 * uint64_t(with_D) + 4 * uint64_t(with_z) + 2 * uint64_t(with_bias) +
                        uint64_t(softplus);
  Inputs s = random_inputs(Bt, D, L, N, with_D, with_z, with_bias, torch::kFloat64, seed);
  if (!softplus) keep_dt_positive(s);
  // Loss = sum(out * w) with a random weight, so that dout is not uniform.
  const torch::Tensor w = torch::randn({Bt, D, L}, torch::kFloat64);

  Inputs leaves;
  for (int i = 0; i < kInputs; ++i)
    if (s[size_t(i)].defined()) leaves[size_t(i)] = s[size_t(i)].clone().requires_grad_(true);
  (run(leaves, softplus) * w).sum().backward();

  const double eps = 1e-6;
  for (int i = 0; i < kInputs; ++i) {
    const torch::Tensor& x = s[size_t(i)];
    if (!x.defined()) {
      continue;
    }
    const torch::Tensor grad = leaves[size_t(i)].grad();
    ASSERT_TRUE(grad.defined()) << kNames[size_t(i)];
    ASSERT_EQ(grad.sizes(), x.sizes()) << kNames[size_t(i)];
    ASSERT_EQ(grad.scalar_type(), torch::kFloat64) << kNames[size_t(i)];
    const torch::Tensor flat = x.view({-1});
    const torch::Tensor grad_flat = grad.contiguous().view({-1});
    const auto ga = grad_flat.accessor<double, 1>();
    for (int64_t k = 0; k < flat.numel(); ++k) {
      const double x0 = flat[k].item<double>();
      Inputs p = s;
      p[size_t(i)] = x.clone();
      auto pf = p[size_t(i)].view({-1});
      pf[k] = x0 + eps;
      const double fp = (run(p, softplus) * w).sum().item<double>();
      pf[k] = x0 - eps;
      const double fm = (run(p, softplus) * w).sum().item<double>();
      const double fd = (fp - fm) / (2 * eps);
      EXPECT_NEAR(ga[k], fd, 1e-6 * std::max(1.0, std::abs(fd)))
          << kNames[size_t(i)] << "[" << k << "]";
    }
  }
  // Absent inputs get no gradient.
  const auto g =
      selective_scan_bwd_ref(s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], softplus, w);
  EXPECT_EQ(g.dD.defined(), with_D);
  EXPECT_EQ(g.dz.defined(), with_z);
  EXPECT_EQ(g.ddelta_bias.defined(), with_bias);
}

INSTANTIATE_TEST_SUITE_P(SelectiveScanBackward, SelectiveScanBackwardCases,
                         ::testing::Values(std::make_tuple(true, true, true, true),
                                           std::make_tuple(true, true, true, false),
                                           std::make_tuple(false, false, false, true),
                                           std::make_tuple(false, false, false, false),
                                           std::make_tuple(true, false, true, true),
                                           std::make_tuple(false, true, false, true),
                                           std::make_tuple(false, true, true, false)));

TEST(SelectiveScanBackward, Float32ForwardEqualsSelectiveScan) {
  for (const bool softplus : {true, false}) {
    Inputs s = random_inputs(2, 5, 33, 16, true, true, true, torch::kFloat32, 5);
    if (!softplus) keep_dt_positive(s);
    const torch::Tensor expected =
        selective_scan(s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], softplus);
    Inputs leaves = s;
    leaves[0] = s[0].clone().requires_grad_(true);
    const torch::Tensor out = run(leaves, softplus);
    EXPECT_TRUE(out.requires_grad());
    ASSERT_EQ(out.scalar_type(), torch::kFloat32);
    EXPECT_TRUE(torch::equal(out.detach(), expected)) << "softplus " << softplus;
  }
}

TEST(SelectiveScanBackward, Float32GradientsCloseToFloat64) {
  const Inputs s64 = random_inputs(2, 3, 7, 4, true, true, true, torch::kFloat64, 9);
  const torch::Tensor dout = torch::randn({2, 3, 7}, torch::kFloat64);
  Inputs s32;
  for (int i = 0; i < kInputs; ++i) s32[size_t(i)] = s64[size_t(i)].to(torch::kFloat32);
  const auto g64 = selective_scan_bwd_ref(s64[0], s64[1], s64[2], s64[3], s64[4], s64[5], s64[6],
                                          s64[7], true, dout);
  const auto g32 = selective_scan_bwd_ref(s32[0], s32[1], s32[2], s32[3], s32[4], s32[5], s32[6],
                                          s32[7], true, dout.to(torch::kFloat32));
  const std::array<std::pair<torch::Tensor, torch::Tensor>, kInputs> pairs = {
      {{g64.du, g32.du},
       {g64.ddelta, g32.ddelta},
       {g64.dA, g32.dA},
       {g64.dB, g32.dB},
       {g64.dC, g32.dC},
       {g64.dD, g32.dD},
       {g64.dz, g32.dz},
       {g64.ddelta_bias, g32.ddelta_bias}}};
  for (int i = 0; i < kInputs; ++i) {
    const auto& [a, b] = pairs[size_t(i)];
    ASSERT_TRUE(b.defined()) << kNames[size_t(i)];
    EXPECT_EQ(b.scalar_type(), torch::kFloat32) << kNames[size_t(i)];
    const double scale = std::max(1.0, a.abs().max().item<double>());
    EXPECT_LE((b.to(torch::kFloat64) - a).abs().max().item<double>(), 1e-5 * scale)
        << kNames[size_t(i)];
  }
}

std::array<torch::Tensor, kInputs> grads_of(const premamba::ops::SelectiveScanGrads& g) {
  return {g.du, g.ddelta, g.dA, g.dB, g.dC, g.dD, g.dz, g.ddelta_bias};
}

TEST(SelectiveScanBackward, FastCpuMatchesRef) {
  // (Bt, D, L, N, with D, z, bias, softplus): channel counts around the block of 8.
  for (const auto& [Bt, D, L, N, with_D, with_z, with_bias, softplus] :
       {std::make_tuple(2, 13, 57, 16, true, true, true, true),
        std::make_tuple(1, 8, 40, 4, false, false, false, true),
        std::make_tuple(3, 5, 33, 16, true, false, true, false),
        std::make_tuple(2, 17, 1, 3, false, true, false, true),
        std::make_tuple(1, 3, 0, 16, true, true, true, true),
        std::make_tuple(2, 9, 21, 20, true, true, true, true),
        std::make_tuple(1, 1, 300, 1, true, true, true, true)}) {
    Inputs s = random_inputs(Bt, D, L, N, with_D, with_z, with_bias, torch::kFloat32,
                             uint64_t(Bt * 100 + D));
    if (!softplus) keep_dt_positive(s);
    const torch::Tensor dout = torch::randn({Bt, D, L});
    const auto ref = grads_of(
        selective_scan_bwd_ref(s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], softplus, dout));
    // Every instruction set this CPU runs (the kernels are one copy per set).
    for (const premamba::engine::KernelTable* kt : premamba::testing::kernel_tables()) {
      const auto cpu = grads_of(premamba::ops::selective_scan_bwd_cpu_with(
          *kt, s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], softplus, dout));
      for (int i = 0; i < kInputs; ++i) {
        const torch::Tensor &r = ref[size_t(i)], &c = cpu[size_t(i)];
        ASSERT_EQ(r.defined(), c.defined()) << kNames[size_t(i)];
        if (!r.defined()) continue;
        ASSERT_EQ(c.sizes(), r.sizes()) << kNames[size_t(i)];
        ASSERT_EQ(c.scalar_type(), torch::kFloat32);
        if (r.numel() == 0) continue;  // L = 0: nothing to compare but the shapes
        const double scale = std::max(1.0, r.abs().max().item<double>());
        EXPECT_LE((c - r).abs().max().item<double>(), 1e-4 * scale)
            << kNames[size_t(i)] << " D=" << D << " L=" << L << " N=" << N << " " << kt->name;
      }
    }
  }
}

/// Point-major rows [sum len, D] of channel-major [Bt, D, L] sequences, sequence b's first
/// lens[b] steps.
torch::Tensor point_major(const torch::Tensor& cm, const std::vector<int64_t>& lens) {
  std::vector<torch::Tensor> rows;
  for (size_t b = 0; b < lens.size(); ++b) rows.push_back(cm[int64_t(b)].narrow(1, 0, lens[b]).t());
  return torch::cat(rows).contiguous();
}

/// The training path's kernel (engine::ScanBwdRows, point-major rows of sequences of unequal
/// lengths, chunked recompute) against the definition on the zero-padded channel-major layout.
TEST(SelectiveScanBackward, PointMajorRowsMatchRef) {
  constexpr int64_t N = premamba::engine::kScanStates;
  const int64_t Bt = 4, D = 48, L = 70, R = 3;        // D: a multiple of every vector width
  const std::vector<int64_t> lens = {70, 17, 0, 16};  // partial and whole chunks, an empty one
  Inputs s = random_inputs(Bt, D, L, N, true, true, true, torch::kFloat32, 77);
  torch::Tensor dout = torch::randn({Bt, D, L});
  for (int64_t b = 0; b < Bt; ++b) dout[b].narrow(1, lens[size_t(b)], L - lens[size_t(b)]).zero_();
  Inputs sd;
  for (int i = 0; i < kInputs; ++i) sd[size_t(i)] = s[size_t(i)].to(torch::kFloat64);
  const auto ref = grads_of(selective_scan_bwd_ref(sd[0], sd[1], sd[2], sd[3], sd[4], sd[5], sd[6],
                                                   sd[7], true, dout.to(torch::kFloat64)));
  std::vector<int64_t> bb = {0};
  for (int64_t len : lens) bb.push_back(bb.back() + len);
  const int64_t n = bb.back();
  const torch::Tensor u = point_major(s[0], lens), delta = point_major(s[1], lens);
  const torch::Tensor dy = point_major(dout, lens);
  // z in the second half of rows of 2D (the fused layout has it at column Di of 3Di), B | C at
  // column R of rows of R + 2N: strides other than the row width.
  const torch::Tensor zrows = torch::cat({torch::randn({n, D}), point_major(s[6], lens)}, 1);
  const torch::Tensor bc =
      torch::cat({torch::randn({n, R}), point_major(s[3], lens), point_major(s[4], lens)}, 1);
  const torch::Tensor A_t = s[2].t().contiguous();
  // The forward's checkpoints as engine::MssmBuffers::ckpt lays them out ([chunks, N, D], the
  // states before every kScanChunk-th step), by the recurrence in double.
  constexpr int64_t K = premamba::engine::kScanChunk;
  std::vector<int64_t> cb = {0};
  for (int64_t len : lens) cb.push_back(cb.back() + (len + K - 1) / K);
  std::vector<float> ckpt(size_t(cb.back() * N * D));
  {
    const auto u_ = s[0].accessor<float, 3>(), dl = s[1].accessor<float, 3>();
    const auto A_ = s[2].accessor<float, 2>();
    const auto B_ = s[3].accessor<float, 3>();
    const auto bias = s[7].accessor<float, 1>();
    for (int64_t b = 0; b < Bt; ++b)
      for (int64_t d = 0; d < D; ++d) {
        std::vector<double> h(size_t(N), 0.0);
        for (int64_t t = 0; t < lens[size_t(b)]; ++t) {
          for (int64_t q = 0; q < N; ++q)
            if (t % K == 0) ckpt[size_t(((cb[size_t(b)] + t / K) * N + q) * D + d)] = float(h[q]);
          const double x = double(dl[b][d][t]) + double(bias[d]);
          const double dt = x > 20 ? x : std::log1p(std::exp(x));
          for (int64_t q = 0; q < N; ++q)
            h[size_t(q)] = std::exp(dt * A_[d][q]) * h[size_t(q)] + dt * B_[b][q][t] * u_[b][d][t];
        }
      }
  }
  for (const premamba::engine::KernelTable* kt : premamba::testing::kernel_tables())
    for (const bool with_ckpt : {false, true}) {
      SCOPED_TRACE(std::string(kt->name) + (with_ckpt ? ", the forward's checkpoints" : ""));
      torch::Tensor du = torch::full({n, D}, 7.f), ddelta = torch::full({n, D}, 7.f);
      torch::Tensor dz = torch::full({n, 2 * D}, 7.f), dbc = torch::full({n, R + 2 * N}, 7.f);
      premamba::engine::ScanBwdRows r;
      r.ld = D;
      r.u = u.data_ptr<float>();
      r.delta = delta.data_ptr<float>();
      r.dout = dy.data_ptr<float>();
      r.z = zrows.data_ptr<float>() + D;
      r.ld_z = 2 * D;
      r.BC = bc.data_ptr<float>() + R;
      r.ld_bc = R + 2 * N;
      r.A = A_t.data_ptr<float>();
      r.ld_A = D;
      r.bias = s[7].data_ptr<float>();
      r.skip = s[5].data_ptr<float>();
      r.du = du.data_ptr<float>();
      r.ddelta = ddelta.data_ptr<float>();
      r.dz = dz.data_ptr<float>() + D;
      const auto f64 = torch::TensorOptions().dtype(torch::kFloat64);
      torch::Tensor dA = torch::full({D, N}, 7.0, f64), dD = torch::full({D}, 7.0, f64),
                    dbias = torch::full({D}, 7.0, f64);
      premamba::ops::selective_scan_bwd_rows_with(
          *kt, r, bb.data(), Bt, D, dbc.data_ptr<float>() + R, R + 2 * N, dA.data_ptr<double>(),
          dD.data_ptr<double>(), dbias.data_ptr<double>(), with_ckpt ? ckpt.data() : nullptr,
          cb.data());
      const auto expect_near = [&](const torch::Tensor& got, const torch::Tensor& want,
                                   const char* name) {
        ASSERT_EQ(got.sizes(), want.sizes()) << name;
        const double scale = std::max(1.0, want.abs().max().item<double>());
        EXPECT_LE((got.to(torch::kFloat64) - want).abs().max().item<double>(), 1e-4 * scale)
            << name << " " << kt->name;
      };
      expect_near(du, point_major(ref[0], lens), "du");
      expect_near(ddelta, point_major(ref[1], lens), "ddelta");
      expect_near(dA, ref[2], "dA");
      expect_near(dbc.narrow(1, R, N), point_major(ref[3], lens), "dB");
      expect_near(dbc.narrow(1, R + N, N), point_major(ref[4], lens), "dC");
      expect_near(dD, ref[5], "dD");
      expect_near(dz.narrow(1, D, D), point_major(ref[6], lens), "dz");
      expect_near(dbias, ref[7], "delta_bias");
      // Only its own columns written.
      EXPECT_TRUE(torch::all(dz.narrow(1, 0, D) == 7.f).item<bool>()) << kt->name;
      EXPECT_TRUE(torch::all(dbc.narrow(1, 0, R) == 7.f).item<bool>()) << kt->name;
    }
}

TEST(SelectiveScanBackward, PointMajorRowsDoNotDependOnTheThreadCount) {
  constexpr int64_t N = premamba::engine::kScanStates;
  const int64_t D = 64;
  const std::vector<int64_t> bb = {0, 300, 341};
  const int64_t n = bb.back();
  torch::manual_seed(5);
  const torch::Tensor u = torch::randn({n, D}), delta = torch::randn({n, D}) * 0.5,
                      dy = torch::randn({n, D}), z = torch::randn({n, D});
  const torch::Tensor bc = torch::randn({n, 2 * N}), bias = torch::randn({D}) * 0.5 - 1;
  const torch::Tensor skip = torch::randn({D}), A_t = -torch::exp(torch::randn({N, D}) * 0.5);
  const auto run_rows = [&] {
    torch::Tensor du = torch::empty({n, D}), ddelta = torch::empty({n, D}),
                  dz = torch::empty({n, D}), dbc = torch::empty({n, 2 * N});
    const auto f64 = torch::TensorOptions().dtype(torch::kFloat64);
    torch::Tensor dA = torch::empty({D, N}, f64), dD = torch::empty({D}, f64),
                  dbias = torch::empty({D}, f64);
    const premamba::engine::ScanBwdRows r = premamba::ops::contiguous_scan_bwd_rows(
        u, delta, dy, z, bc, A_t, bias, skip, du, ddelta, dz);
    premamba::ops::selective_scan_bwd_rows_with(premamba::engine::kernels(), r, bb.data(), 2, D,
                                                dbc.data_ptr<float>(), 2 * N, dA.data_ptr<double>(),
                                                dD.data_ptr<double>(), dbias.data_ptr<double>());
    return std::vector<torch::Tensor>{du, ddelta, dz, dbc, dA, dD, dbias};
  };
  const int threads = at::get_num_threads();
  at::set_num_threads(1);
  const auto one = run_rows();
  at::set_num_threads(std::max(2, threads));
  const auto many = run_rows();
  at::set_num_threads(threads);
  for (size_t i = 0; i < one.size(); ++i) EXPECT_TRUE(torch::equal(one[i], many[i])) << i;
}

TEST(SelectiveScanBackward, FastCpuDoesNotDependOnTheThreadCount) {
  const Inputs s = random_inputs(2, 24, 50, 16, true, true, true, torch::kFloat32, 31);
  const torch::Tensor dout = torch::randn({2, 24, 50});
  const int threads = at::get_num_threads();
  at::set_num_threads(1);
  const auto one =
      grads_of(selective_scan_bwd_cpu(s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], true, dout));
  at::set_num_threads(std::max(2, threads));
  const auto many =
      grads_of(selective_scan_bwd_cpu(s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], true, dout));
  at::set_num_threads(threads);
  for (int i = 0; i < kInputs; ++i)
    EXPECT_TRUE(torch::equal(one[size_t(i)], many[size_t(i)])) << kNames[size_t(i)];
}

TEST(SelectiveScanBackward, Float64ArgumentsValidated) {
  Inputs s = random_inputs(1, 2, 3, 4, true, true, true, torch::kFloat64, 3);
  s[3] = s[3].to(torch::kFloat32);  // B float32 beside float64 u
  EXPECT_THROW(run(s, true), c10::Error);
  s = random_inputs(1, 2, 3, 4, true, true, true, torch::kFloat64, 3);
  s[4] = torch::zeros({1, 4, 5}, torch::kFloat64);  // C with the wrong L
  EXPECT_THROW(run(s, true), c10::Error);
}

}  // namespace
