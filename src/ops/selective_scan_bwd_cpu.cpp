// selective_scan_bwd_cpu: the fast float32 backward of the scan (the definition is
// selective_scan_bwd_ref; semantics and the adjoint recurrence in selective_scan.hpp).
//
// Tasks are (sequence, block of kChannelBlock channels), in parallel. Per channel a task
// recomputes the states forward, keeping h_t and a_t = exp(dt_t A) of every step in its own
// buffers, then runs the adjoint recurrence backward in time. Reductions without atomics, so the
// result does not depend on the thread count:
//   dB, dC (sums over channels): each task sums its channels in order into its own [L, N] slot;
//          the slots of a sequence are then added in block order, in parallel over (b, t);
//   dA, dD, ddelta_bias (sums over sequences): a double per (sequence, channel) pair, added over
//          sequences in order afterwards.
// Sums over steps (dA, dD, ddelta_bias within a pair) accumulate in double; the rest is float32
// like the forward kernel.
#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "premamba/ops/selective_scan.hpp"

namespace premamba::ops {

namespace {

constexpr int64_t kChannelBlock = 8;

inline float softplus_f(float x) {
  return x <= 20.f ? std::log1p(std::exp(x)) : x;
}
inline float sigmoid_f(float x) {
  return 1.f / (1.f + std::exp(-x));
}

struct ScanPtrs {
  const float *u, *delta, *A, *B, *C, *skip, *z, *bias, *dout;  // B, C as [Bt, L, N]
  float *du, *ddelta, *dz;                                      // [Bt, D, L]
  float* part;                                                  // [tasks, 2, L, N]: dB, dC
  double *pA, *pD, *pbias;                                      // [Bt, D, N], [Bt, D], [Bt, D]
  int64_t D, L, N, blocks;
  bool softplus;
};

void run_task(const ScanPtrs& s, int64_t task, std::vector<float>& h, std::vector<float>& a,
              std::vector<float>& dts, std::vector<float>& ys, std::vector<float>& carry,
              std::vector<double>& dA) {
  const int64_t D = s.D, L = s.L, N = s.N;
  const int64_t b = task / s.blocks, d0 = (task % s.blocks) * kChannelBlock;
  const int64_t d1 = std::min(D, d0 + kChannelBlock);
  const float* Bb = s.B + b * L * N;  // [L, N]
  const float* Cb = s.C + b * L * N;  // [L, N]
  float* pB = s.part + task * 2 * L * N;
  float* pC = pB + L * N;
  for (int64_t k = 0; k < 2 * L * N; ++k) pB[k] = 0.f;
  for (int64_t d = d0; d < d1; ++d) {
    const int64_t row = (b * D + d) * L;
    const float bias = s.bias ? s.bias[d] : 0.f, skip = s.skip ? s.skip[d] : 0.f;
    const float* Ad = s.A + d * N;
    // Forward: states and gates of every step.
    for (int64_t t = 0; t < L; ++t) {
      const float raw = s.delta[row + t] + bias;
      const float dt = s.softplus ? softplus_f(raw) : raw;
      const float ut = s.u[row + t];
      dts[size_t(t)] = dt;
      float y = 0.f;
      for (int64_t n = 0; n < N; ++n) {
        const float at = std::exp(dt * Ad[n]);
        const float prev = t > 0 ? h[size_t((t - 1) * N + n)] : 0.f;
        const float ht = at * prev + dt * Bb[t * N + n] * ut;
        a[size_t(t * N + n)] = at;
        h[size_t(t * N + n)] = ht;
        y += Cb[t * N + n] * ht;
      }
      ys[size_t(t)] = y + skip * ut;
    }
    // Backward in time.
    std::fill(carry.begin(), carry.end(), 0.f);
    std::fill(dA.begin(), dA.end(), 0.0);
    double dD = 0.0, dbias = 0.0;
    for (int64_t t = L - 1; t >= 0; --t) {
      const float ut = s.u[row + t], dt = dts[size_t(t)];
      float dy = s.dout[row + t];
      if (s.z) {
        const float zt = s.z[row + t], sg = sigmoid_f(zt);
        s.dz[row + t] = dy * ys[size_t(t)] * sg * (1.f + zt * (1.f - sg));
        dy *= zt * sg;
      }
      dD += double(dy) * double(ut);
      float du = skip * dy, ddt = 0.f;
      for (int64_t n = 0; n < N; ++n) {
        const float at = a[size_t(t * N + n)];
        const float prev = t > 0 ? h[size_t((t - 1) * N + n)] : 0.f;
        const float Bt = Bb[t * N + n];
        const float g = Cb[t * N + n] * dy + carry[size_t(n)];  // dL/dh_t
        pC[t * N + n] += h[size_t(t * N + n)] * dy;
        pB[t * N + n] += g * dt * ut;
        du += g * dt * Bt;
        ddt += g * (Ad[n] * at * prev + Bt * ut);
        dA[size_t(n)] += double(g * dt * at * prev);
        carry[size_t(n)] = at * g;
      }
      s.du[row + t] = du;
      const float raw = s.delta[row + t] + bias;
      const float draw = s.softplus ? (raw <= 20.f ? ddt * sigmoid_f(raw) : ddt) : ddt;
      s.ddelta[row + t] = draw;
      dbias += double(draw);
    }
    for (int64_t n = 0; n < N; ++n) s.pA[(b * D + d) * N + n] = dA[size_t(n)];
    s.pD[b * D + d] = dD;
    s.pbias[b * D + d] = dbias;
  }
}

}  // namespace

SelectiveScanGrads selective_scan_bwd_cpu(const torch::Tensor& u, const torch::Tensor& delta,
                                          const torch::Tensor& A, const torch::Tensor& B,
                                          const torch::Tensor& C, const torch::Tensor& D_skip,
                                          const torch::Tensor& z, const torch::Tensor& delta_bias,
                                          bool delta_softplus, const torch::Tensor& dout) {
  TORCH_CHECK(u.scalar_type() == torch::kFloat32 && dout.scalar_type() == torch::kFloat32,
              "selective_scan_bwd_cpu: float32 only, got u ", u.scalar_type(), " and dout ",
              dout.scalar_type());
  TORCH_CHECK(dout.sizes() == u.sizes(), "selective_scan_bwd_cpu: dout must have u's shape ",
              u.sizes(), ", got ", dout.sizes());
  const int64_t Bt = u.size(0), D = u.size(1), L = u.size(2), N = A.size(1);
  const int64_t blocks = (D + kChannelBlock - 1) / kChannelBlock, tasks = Bt * blocks;
  const torch::Tensor uc = u.contiguous(), dc = delta.contiguous(), Ac = A.contiguous(),
                      Bc = B.transpose(1, 2).contiguous(),  // [Bt, L, N]
      Cc = C.transpose(1, 2).contiguous(),                  // [Bt, L, N]
      gc = dout.contiguous();
  const torch::Tensor sk = D_skip.defined() ? D_skip.contiguous() : torch::Tensor();
  const torch::Tensor zc = z.defined() ? z.contiguous() : torch::Tensor();
  const torch::Tensor db = delta_bias.defined() ? delta_bias.contiguous() : torch::Tensor();
  const auto f32 = torch::TensorOptions().dtype(torch::kFloat32);
  const auto f64 = torch::TensorOptions().dtype(torch::kFloat64);
  torch::Tensor du = torch::empty({Bt, D, L}, f32), ddelta = torch::empty({Bt, D, L}, f32);
  torch::Tensor dz = z.defined() ? torch::empty({Bt, D, L}, f32) : torch::Tensor();
  torch::Tensor part = torch::empty({tasks, 2, L, N}, f32);  // per-task dB, dC
  torch::Tensor pA = torch::empty({Bt, D, N}, f64), pD = torch::empty({Bt, D}, f64),
                pbias = torch::empty({Bt, D}, f64);
  const ScanPtrs s{uc.data_ptr<float>(),
                   dc.data_ptr<float>(),
                   Ac.data_ptr<float>(),
                   Bc.data_ptr<float>(),
                   Cc.data_ptr<float>(),
                   sk.defined() ? sk.data_ptr<float>() : nullptr,
                   zc.defined() ? zc.data_ptr<float>() : nullptr,
                   db.defined() ? db.data_ptr<float>() : nullptr,
                   gc.data_ptr<float>(),
                   du.data_ptr<float>(),
                   ddelta.data_ptr<float>(),
                   dz.defined() ? dz.data_ptr<float>() : nullptr,
                   part.data_ptr<float>(),
                   pA.data_ptr<double>(),
                   pD.data_ptr<double>(),
                   pbias.data_ptr<double>(),
                   D,
                   L,
                   N,
                   blocks,
                   delta_softplus};
  // No exceptions inside: plain arithmetic on preallocated buffers.
  at::parallel_for(0, tasks, 1, [&](int64_t begin, int64_t end) {
    const auto steps = static_cast<size_t>(L), states = static_cast<size_t>(N);
    std::vector<float> h(steps * states), a(steps * states), dts(steps), ys(steps), carry(states);
    std::vector<double> dA(states);
    for (int64_t task = begin; task < end; ++task) run_task(s, task, h, a, dts, ys, carry, dA);
  });
  // dB, dC: the blocks of a sequence in order, in parallel over (sequence, step).
  torch::Tensor dBt = torch::empty({Bt, L, N}, f32), dCt = torch::empty({Bt, L, N}, f32);
  {
    const float* pp = part.data_ptr<float>();
    float* ob = dBt.data_ptr<float>();
    float* oc = dCt.data_ptr<float>();
    at::parallel_for(0, Bt * L, 256, [&](int64_t begin, int64_t end) {
      for (int64_t bt = begin; bt < end; ++bt) {
        const int64_t b = bt / L, t = bt % L;
        for (int64_t n = 0; n < N; ++n) {
          double sb = 0.0, sc = 0.0;
          for (int64_t j = 0; j < blocks; ++j) {
            const float* slot = pp + (b * blocks + j) * 2 * L * N;
            sb += double(slot[t * N + n]);
            sc += double(slot[L * N + t * N + n]);
          }
          ob[bt * N + n] = float(sb);
          oc[bt * N + n] = float(sc);
        }
      }
    });
  }
  SelectiveScanGrads g;
  g.du = du;
  g.ddelta = ddelta;
  g.dB = dBt.transpose(1, 2).contiguous();
  g.dC = dCt.transpose(1, 2).contiguous();
  // Sums over sequences, in sequence order, in double.
  const auto over_sequences = [Bt](const torch::Tensor& per_pair) {  // [Bt, ...] -> [...]
    const int64_t k = per_pair.numel() / std::max<int64_t>(Bt, 1);
    std::vector<double> acc(size_t(k), 0.0);
    const double* p = per_pair.data_ptr<double>();
    for (int64_t b = 0; b < Bt; ++b)
      for (int64_t i = 0; i < k; ++i) acc[size_t(i)] += p[b * k + i];
    return torch::from_blob(acc.data(), per_pair.sizes().slice(1), torch::kFloat64)
        .to(torch::kFloat32);
  };
  g.dA = over_sequences(pA);
  if (D_skip.defined()) g.dD = over_sequences(pD);
  if (z.defined()) g.dz = dz;
  if (delta_bias.defined()) g.ddelta_bias = over_sequences(pbias);
  return g;
}

}  // namespace premamba::ops
