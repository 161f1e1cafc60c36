// Selective scan: the fast CPU kernel against the definition, a case worked by hand, and the
// argument checks of the API boundary.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>
#include <tuple>

#include "premamba/ops/selective_scan.hpp"

namespace {

using premamba::ops::selective_scan;
using premamba::ops::selective_scan_cpu;
using premamba::ops::selective_scan_ref;

struct ScanInputs {
  torch::Tensor u, delta, A, B, C, D, z, delta_bias;
};

/// Random inputs in the ranges the model produces (A = -exp(A_log) < 0, delta around 0).
ScanInputs random_inputs(int64_t Bt, int64_t D, int64_t L, int64_t N, uint64_t seed) {
  torch::manual_seed(seed);
  ScanInputs s;
  s.u = torch::randn({Bt, D, L});
  s.delta = torch::randn({Bt, D, L});
  s.A = -torch::exp(torch::randn({D, N}) * 0.5 + 0.5);
  s.B = torch::randn({Bt, N, L});
  s.C = torch::randn({Bt, N, L});
  s.D = torch::randn({D});
  s.z = torch::randn({Bt, D, L}) * 2;
  s.delta_bias = torch::randn({D}) - 2;
  return s;
}

double max_abs_diff(const torch::Tensor& a, const torch::Tensor& b) {
  return (a - b).abs().max().item<double>();
}

class SelectiveScanShapes
    : public ::testing::TestWithParam<std::tuple<int64_t, int64_t, int64_t, int64_t>> {};

TEST_P(SelectiveScanShapes, CpuMatchesRef) {
  const auto [Bt, D, L, N] = GetParam();
  const ScanInputs s = random_inputs(Bt, D, L, N, uint64_t(Bt * 1000003 + D * 1009 + L * 7 + N));
  const auto ref = selective_scan_ref(s.u, s.delta, s.A, s.B, s.C, s.D, s.z, s.delta_bias);
  const auto cpu = selective_scan(s.u, s.delta, s.A, s.B, s.C, s.D, s.z, s.delta_bias);
  ASSERT_EQ(cpu.sizes(), (c10::IntArrayRef{Bt, D, L}));
  ASSERT_EQ(cpu.scalar_type(), torch::kFloat32);
  // Relative to the size of the values: the states grow to a few tens over long sequences.
  const double scale = std::max(1.0, ref.abs().max().item<double>());
  EXPECT_LE(max_abs_diff(cpu, ref), 1e-5 * scale) << "max |ref| " << scale;
}

INSTANTIATE_TEST_SUITE_P(
    SelectiveScan, SelectiveScanShapes,
    ::testing::Values(std::make_tuple(1, 1, 1, 1),       // everything 1
                      std::make_tuple(2, 7, 1, 16),      // L = 1
                      std::make_tuple(1, 32, 300, 16),   // the model's shape (stage 0)
                      std::make_tuple(3, 13, 57, 5),     // nothing a multiple of anything
                      std::make_tuple(2, 64, 129, 16),   // stage 1 width
                      std::make_tuple(5, 3, 2000, 3)));  // long sequence

TEST(SelectiveScan, OptionalArgumentsAndNoSoftplus) {
  const ScanInputs s = random_inputs(2, 5, 40, 4, 99);
  const torch::Tensor none;
  // Without softplus delta + bias is the step itself and must stay positive: use |delta|, |bias|.
  const auto pos = s.delta.abs(), pos_bias = s.delta_bias.abs();
  for (bool softplus : {true, false}) {
    const auto& d = softplus ? s.delta : pos;
    for (int mask = 0; mask < 8; ++mask) {
      const auto Dk = (mask & 1) ? s.D : none;
      const auto zk = (mask & 2) ? s.z : none;
      const auto bk = (mask & 4) ? (softplus ? s.delta_bias : pos_bias) : none;
      const auto ref = selective_scan_ref(s.u, d, s.A, s.B, s.C, Dk, zk, bk, softplus);
      const auto cpu = selective_scan(s.u, d, s.A, s.B, s.C, Dk, zk, bk, softplus);
      const double scale = std::max(1.0, ref.abs().max().item<double>());
      EXPECT_LE(max_abs_diff(cpu, ref), 1e-5 * scale)
          << "mask " << mask << " softplus " << softplus;
    }
  }
}

TEST(SelectiveScan, ExtremeValues) {
  // Steps past the softplus threshold and decays exp(dt A) down to underflow, gates deep in
  // both tails of silu, large and tiny A.
  ScanInputs s = random_inputs(2, 9, 200, 16, 5);
  s.delta = s.delta * 30;  // about a third of the steps above 20 or below -20
  s.z = s.z * 50;
  s.A = s.A * torch::pow(10.f, torch::linspace(-3, 2, 16)).view({1, 16});
  const auto ref = selective_scan_ref(s.u, s.delta, s.A, s.B, s.C, s.D, s.z, s.delta_bias);
  const auto cpu = selective_scan(s.u, s.delta, s.A, s.B, s.C, s.D, s.z, s.delta_bias);
  ASSERT_TRUE(torch::isfinite(cpu).all().item<bool>());
  const double scale = std::max(1.0, ref.abs().max().item<double>());
  EXPECT_LE(max_abs_diff(cpu, ref), 1e-5 * scale) << "max |ref| " << scale;
}

TEST(SelectiveScan, SoftplusThreshold) {
  // delta + bias > 20 passes through unchanged; with A = 0, B = 1, C = 1, u = 1 and no D/z the
  // single state accumulates h_t = sum_{s <= t} dt_s, so y_t is the running sum of the steps.
  const auto u = torch::ones({1, 1, 3});
  const auto delta = torch::tensor({25.f, 19.f, -3.f}).view({1, 1, 3});
  const auto A = torch::zeros({1, 1});
  const auto B = torch::ones({1, 1, 3});
  const auto C = torch::ones({1, 1, 3});
  const torch::Tensor none;
  const auto y = selective_scan(u, delta, A, B, C, none, none, none);
  const double sp19 = std::log1p(std::exp(19.0)), sp_3 = std::log1p(std::exp(-3.0));
  EXPECT_NEAR(y[0][0][0].item<float>(), 25.0, 1e-5);
  EXPECT_NEAR(y[0][0][1].item<float>(), 25.0 + sp19, 1e-4);
  EXPECT_NEAR(y[0][0][2].item<float>(), 25.0 + sp19 + sp_3, 1e-4);
}

TEST(SelectiveScan, HandComputedTinyCase) {
  // Bt = 1, D = 2 channels, N = 2 states, L = 3 steps; delta chosen so softplus gives exact
  // logs: delta + bias = log(e - 1) -> dt = 1, and log(e^2 - 1) -> dt = 2.
  const double l1 = std::log(std::exp(1.0) - 1.0), l2 = std::log(std::exp(2.0) - 1.0);
  const auto u = torch::tensor({1.f, 2.f, -1.f, 0.5f, 0.f, 3.f}).view({1, 2, 3});
  const auto delta =
      torch::tensor({float(l1), float(l2), float(l1), float(l2), float(l1), float(l1)})
          .view({1, 2, 3}) -
      0.25;
  const auto bias = torch::tensor({0.25f, 0.25f});
  const auto A = torch::tensor({-1.f, -0.5f, -2.f, 0.f}).view({2, 2});
  const auto B = torch::tensor({1.f, 0.f, 2.f, 0.5f, 1.f, -1.f}).view({1, 2, 3});
  const auto C = torch::tensor({1.f, 1.f, 0.f, 2.f, -1.f, 1.f}).view({1, 2, 3});
  const auto Dk = torch::tensor({0.5f, -1.f});
  const auto z = torch::tensor({0.f, 1.f, 2.f, -1.f, 3.f, 0.5f}).view({1, 2, 3});

  // By hand, channel by channel (dt per step, a = exp(dt A), h = a h + dt B u).
  auto silu = [](double x) { return x / (1 + std::exp(-x)); };
  double want[2][3];
  {
    const double dt[3] = {1, 2, 1}, uu[3] = {1, 2, -1}, A0 = -1, A1 = -0.5;
    const double B0[3] = {1, 0, 2}, B1[3] = {0.5, 1, -1}, C0[3] = {1, 1, 0}, C1[3] = {2, -1, 1};
    const double zz[3] = {0, 1, 2};
    double h0 = 0, h1 = 0;
    for (int t = 0; t < 3; ++t) {
      h0 = std::exp(dt[t] * A0) * h0 + dt[t] * B0[t] * uu[t];
      h1 = std::exp(dt[t] * A1) * h1 + dt[t] * B1[t] * uu[t];
      want[0][t] = (C0[t] * h0 + C1[t] * h1 + 0.5 * uu[t]) * silu(zz[t]);
    }
  }
  {
    const double dt[3] = {2, 1, 1}, uu[3] = {0.5, 0, 3}, A0 = -2, A1 = 0;
    const double B0[3] = {1, 0, 2}, B1[3] = {0.5, 1, -1}, C0[3] = {1, 1, 0}, C1[3] = {2, -1, 1};
    const double zz[3] = {-1, 3, 0.5};
    double h0 = 0, h1 = 0;
    for (int t = 0; t < 3; ++t) {
      h0 = std::exp(dt[t] * A0) * h0 + dt[t] * B0[t] * uu[t];
      h1 = std::exp(dt[t] * A1) * h1 + dt[t] * B1[t] * uu[t];
      want[1][t] = (C0[t] * h0 + C1[t] * h1 - 1.0 * uu[t]) * silu(zz[t]);
    }
  }
  // A few values written out: channel 0, t = 0: h = (1, 0.5), y = (1 + 1 + 0.5) * silu(0) = 0.
  EXPECT_NEAR(want[0][0], 0.0, 1e-12);
  // channel 1, t = 0: dt = 2, h = (2 * 1 * 0.5, 2 * 0.5 * 0.5) = (1, 0.5),
  // y = (1 * 1 + 2 * 0.5 - 0.5) * silu(-1) = 1.5 * silu(-1).
  EXPECT_NEAR(want[1][0], 1.5 * silu(-1.0), 1e-12);

  const auto ref = selective_scan_ref(u, delta, A, B, C, Dk, z, bias);
  const auto cpu = selective_scan(u, delta, A, B, C, Dk, z, bias);
  for (int d = 0; d < 2; ++d)
    for (int t = 0; t < 3; ++t) {
      EXPECT_NEAR(ref[0][d][t].item<float>(), want[d][t], 1e-5) << d << "," << t;
      EXPECT_NEAR(cpu[0][d][t].item<float>(), want[d][t], 1e-5) << d << "," << t;
    }
}

TEST(SelectiveScan, EmptyInputs) {
  const torch::Tensor none;
  for (auto [Bt, D, L] :
       {std::make_tuple(0, 4, 5), std::make_tuple(2, 0, 5), std::make_tuple(2, 4, 0)}) {
    const ScanInputs s = random_inputs(Bt, D, L, 3, 1);
    const auto y = selective_scan(s.u, s.delta, s.A, s.B, s.C, s.D, s.z, s.delta_bias);
    EXPECT_EQ(y.sizes(), (c10::IntArrayRef{Bt, D, L}));
  }
}

/// Runs selective_scan and returns the message of the c10::Error it throws ("" when none).
template <class F>
std::string error_of(F&& f) {
  try {
    f();
  } catch (const c10::Error& e) {
    return e.what_without_backtrace();
  }
  return "";
}

TEST(SelectiveScan, ValidatesArguments) {
  const ScanInputs s = random_inputs(2, 6, 10, 4, 7);
  const torch::Tensor none;
  auto run = [&](ScanInputs m) {
    return error_of([&] { selective_scan(m.u, m.delta, m.A, m.B, m.C, m.D, m.z, m.delta_bias); });
  };
  EXPECT_EQ(run(s), "");
  auto expect_error = [&](ScanInputs m, const std::string& needle) {
    const std::string msg = run(m);
    EXPECT_NE(msg.find(needle), std::string::npos)
        << "message: '" << msg << "', wanted '" << needle << "'";
  };
  {
    ScanInputs m = s;
    m.u = s.u.view({2, 60});
    expect_error(m, "u must be [Bt, D, L]");
  }
  {
    ScanInputs m = s;
    m.u = torch::Tensor();
    expect_error(m, "u must be [Bt, D, L]");
  }
  {
    ScanInputs m = s;
    m.A = s.A.view({-1});
    expect_error(m, "A must be [D, N]");
  }
  {
    ScanInputs m = s;
    m.delta = s.delta.narrow(2, 0, 9).contiguous();
    expect_error(m, "delta must have shape");
  }
  {
    ScanInputs m = s;
    m.A = torch::randn({5, 4});
    expect_error(m, "A must have shape");
  }
  {
    ScanInputs m = s;
    m.B = torch::randn({2, 3, 10});
    expect_error(m, "B must have shape");
  }
  {
    ScanInputs m = s;
    m.C = torch::randn({1, 4, 10});
    expect_error(m, "C must have shape");
  }
  {
    ScanInputs m = s;
    m.D = torch::randn({5});
    expect_error(m, "D must have shape");
  }
  {
    ScanInputs m = s;
    m.z = torch::randn({2, 6, 11});
    expect_error(m, "z must have shape");
  }
  {
    ScanInputs m = s;
    m.delta_bias = torch::randn({6, 1});
    expect_error(m, "delta_bias must have shape");
  }
  {
    ScanInputs m = s;
    m.u = s.u.to(torch::kFloat64);
    expect_error(m, "u must be float32");
  }
  {
    ScanInputs m = s;
    m.B = s.B.to(torch::kFloat16);
    expect_error(m, "B must be float32");
  }
  {
    ScanInputs m = s;
    m.delta = s.delta.transpose(0, 1).contiguous().transpose(0, 1);
    expect_error(m, "delta must be contiguous");
  }
  {
    ScanInputs m = s;
    m.C = s.C.transpose(1, 2).contiguous().transpose(1, 2);
    expect_error(m, "C must be contiguous");
  }
  // Absent optional arguments are accepted.
  {
    ScanInputs m = s;
    m.D = none;
    m.z = none;
    m.delta_bias = none;
    EXPECT_EQ(run(m), "");
  }
}

}  // namespace
