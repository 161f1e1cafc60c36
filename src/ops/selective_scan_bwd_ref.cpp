// selective_scan_bwd_ref: the definition of the scan's gradients (see selective_scan.hpp). Per
// (sequence, channel) pair it recomputes the forward states h_t in double, then runs the adjoint
// recurrence backward in time. Plain loops, double throughout; the fast backward is tested
// against it.
#include <cmath>
#include <vector>

#include "premamba/ops/selective_scan.hpp"

namespace premamba::ops {

namespace {

double softplus_ref(double x) {
  return x <= 20.0 ? std::log1p(std::exp(x)) : x;
}

// d softplus / dx under the same threshold rule: sigmoid(x), or 1 where softplus is the identity.
double softplus_grad_ref(double x) {
  return x <= 20.0 ? 1.0 / (1.0 + std::exp(-x)) : 1.0;
}

torch::Tensor as_double(const torch::Tensor& t) {
  return t.to(torch::kFloat64).contiguous();
}

}  // namespace

SelectiveScanGrads selective_scan_bwd_ref(const SelectiveScanParams& s, const torch::Tensor& dout) {
  const torch::Tensor &u = s.u, &delta = s.delta, &A = s.A, &B = s.B, &C = s.C;
  const torch::Tensor &D_skip = s.D_skip, &z = s.z, &delta_bias = s.delta_bias;
  const bool delta_softplus = s.delta_softplus;
  const int64_t Bt = s.batch, D = s.dim, L = s.length, N = s.dstate;
  const auto dtype = u.scalar_type();
  const torch::Tensor u64 = as_double(u), dl64 = as_double(delta), A64 = as_double(A),
                      B64 = as_double(B), C64 = as_double(C), g64 = as_double(dout);
  const torch::Tensor none = torch::zeros({1, 1, 1}, torch::kFloat64);
  const torch::Tensor z64 = z.defined() ? as_double(z) : none;
  const torch::Tensor sk64 = D_skip.defined() ? as_double(D_skip) : none.view({1});
  const torch::Tensor db64 = delta_bias.defined() ? as_double(delta_bias) : none.view({1});
  const auto uu = u64.accessor<double, 3>();   // [Bt, D, L]
  const auto dl = dl64.accessor<double, 3>();  // [Bt, D, L]
  const auto aa = A64.accessor<double, 2>();   // [D, N]
  const auto bb = B64.accessor<double, 3>();   // [Bt, N, L]
  const auto cc = C64.accessor<double, 3>();   // [Bt, N, L]
  const auto go = g64.accessor<double, 3>();   // [Bt, D, L]
  const auto zz = z64.accessor<double, 3>();   // [Bt, D, L]
  const auto sk = sk64.accessor<double, 1>();  // [D]
  const auto db = db64.accessor<double, 1>();  // [D]

  const auto opts = torch::TensorOptions().dtype(torch::kFloat64);
  torch::Tensor du = torch::zeros({Bt, D, L}, opts), ddelta = torch::zeros({Bt, D, L}, opts),
                dA = torch::zeros({D, N}, opts), dB = torch::zeros({Bt, N, L}, opts),
                dC = torch::zeros({Bt, N, L}, opts), dD = torch::zeros({D}, opts),
                dz = torch::zeros({Bt, D, L}, opts), dbias = torch::zeros({D}, opts);
  auto gu = du.accessor<double, 3>();
  auto gdl = ddelta.accessor<double, 3>();
  auto gA = dA.accessor<double, 2>();
  auto gB = dB.accessor<double, 3>();
  auto gC = dC.accessor<double, 3>();
  auto gD = dD.accessor<double, 1>();
  auto gz = dz.accessor<double, 3>();
  auto gbias = dbias.accessor<double, 1>();

  // Per pair: h[t][n] for t = 0..L-1 (h_{-1} = 0 is implicit), dt_t, the raw dt_t and y_t.
  const auto steps = static_cast<size_t>(L), states = static_cast<size_t>(N);
  std::vector<double> h(steps * states), dt(steps), raw(steps), y(steps);
  std::vector<double> carry(states);  // a_{t+1} g_{t+1}
  for (int64_t b = 0; b < Bt; ++b) {
    for (int64_t d = 0; d < D; ++d) {
      const double bias = delta_bias.defined() ? db[d] : 0.0;
      const double skip = D_skip.defined() ? sk[d] : 0.0;
      // Forward, recomputing the states.
      for (int64_t t = 0; t < L; ++t) {
        raw[size_t(t)] = dl[b][d][t] + bias;
        const double dtt = delta_softplus ? softplus_ref(raw[size_t(t)]) : raw[size_t(t)];
        dt[size_t(t)] = dtt;
        const double ut = uu[b][d][t];
        double yt = 0.0;
        for (int64_t n = 0; n < N; ++n) {
          const double prev = t > 0 ? h[size_t((t - 1) * N + n)] : 0.0;
          const double ht = std::exp(dtt * aa[d][n]) * prev + dtt * bb[b][n][t] * ut;
          h[size_t(t * N + n)] = ht;
          yt += cc[b][n][t] * ht;
        }
        y[size_t(t)] = yt + skip * ut;
      }
      // Backward in time.
      std::fill(carry.begin(), carry.end(), 0.0);
      for (int64_t t = L - 1; t >= 0; --t) {
        const double ut = uu[b][d][t], dtt = dt[size_t(t)];
        double dy = go[b][d][t];
        if (z.defined()) {
          const double zt = zz[b][d][t];
          const double s = 1.0 / (1.0 + std::exp(-zt));
          gz[b][d][t] = dy * y[size_t(t)] * s * (1.0 + zt * (1.0 - s));
          dy *= zt * s;
        }
        gD[d] += dy * ut;
        double du_t = skip * dy, ddt = 0.0;
        for (int64_t n = 0; n < N; ++n) {
          const double an = aa[d][n];
          const double at = std::exp(dtt * an);
          const double prev = t > 0 ? h[size_t((t - 1) * N + n)] : 0.0;
          const double g = cc[b][n][t] * dy + carry[size_t(n)];  // dL/dh_t
          gC[b][n][t] += h[size_t(t * N + n)] * dy;
          gB[b][n][t] += g * dtt * ut;
          du_t += g * dtt * bb[b][n][t];
          ddt += g * (an * at * prev + bb[b][n][t] * ut);
          gA[d][n] += g * dtt * at * prev;
          carry[size_t(n)] = at * g;
        }
        gu[b][d][t] = du_t;
        const double draw = delta_softplus ? ddt * softplus_grad_ref(raw[size_t(t)]) : ddt;
        gdl[b][d][t] = draw;
        gbias[d] += draw;
      }
    }
  }

  SelectiveScanGrads g;
  g.du = du.to(dtype);
  g.ddelta = ddelta.to(dtype);
  g.dA = dA.to(dtype);
  g.dB = dB.to(dtype);
  g.dC = dC.to(dtype);
  if (D_skip.defined()) g.dD = dD.to(dtype);
  if (z.defined()) g.dz = dz.to(dtype);
  if (delta_bias.defined()) g.ddelta_bias = dbias.to(dtype);
  return g;
}

}  // namespace premamba::ops
