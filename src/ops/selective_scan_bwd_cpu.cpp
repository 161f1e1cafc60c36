// selective_scan_bwd_cpu: the fast float32 backward of the scan (the definition is
// selective_scan_bwd_ref; semantics and the adjoint recurrence in selective_scan.hpp).
//
// Tasks are (sequence, block of kChannelBlock channels), in parallel. Per channel the engine's
// kernel (KernelTable::scan_bwd_row, the states as vector lanes, one copy per instruction set)
// recomputes the states forward, keeping h_t and a_t = exp(dt_t A) of every step, then runs the
// adjoint recurrence backward in time. Reductions without atomics, so the result does not depend
// on the thread count:
//   dB, dC (sums over channels): each task sums its channels in order into its own [L, Np] slot;
//          the slots of a sequence are then added in block order, in parallel over (b, t);
//   dA, dD, ddelta_bias (sums over sequences): a double per (sequence, channel) pair, added over
//          sequences in order afterwards.
// Sums over steps (dA, dD, ddelta_bias within a pair) accumulate in double; the rest is float32
// like the forward kernel.
#include "ops/with_kernels.hpp"

#include <ATen/Parallel.h>

#include <algorithm>
#include <vector>

#include "engine/kernels.hpp"
#include "premamba/ops/selective_scan.hpp"

namespace premamba::ops {

namespace {

constexpr int64_t kChannelBlock = 8;

struct ScanPtrs {
  const float *u, *delta, *A, *B, *C, *skip, *z, *bias, *dout;  // A [D, Np]; B, C [Bt, L, Np]
  float *du, *ddelta, *dz;                                      // [Bt, D, L]
  float* part;                                                  // [tasks, 2, L, Np]: dB, dC
  double *pA, *pD, *pbias;                                      // [Bt, D, N], [Bt, D], [Bt, D]
  int64_t D, L, N, Np, blocks;
  bool softplus;
};

struct TaskBuffers {
  std::vector<float> h, a, carry, dts, ys, sig_delta, sig_z;  // [L, Np] x 2, [Np], [L] x 4
  std::vector<double> dA;                                     // [Np]
};

void run_task(const engine::KernelTable& kt, const ScanPtrs& s, int64_t task, TaskBuffers& w) {
  const int64_t D = s.D, L = s.L, Np = s.Np;
  const int64_t b = task / s.blocks, d0 = (task % s.blocks) * kChannelBlock;
  const int64_t d1 = std::min(D, d0 + kChannelBlock);
  float* pB = s.part + task * 2 * L * Np;
  float* pC = pB + L * Np;
  std::fill(pB, pB + 2 * L * Np, 0.f);
  for (int64_t d = d0; d < d1; ++d) {
    const int64_t row = (b * D + d) * L;
    engine::ScanBwdRow r;
    r.L = L;
    r.Np = Np;
    r.u = s.u + row;
    r.delta = s.delta + row;
    r.z = s.z ? s.z + row : nullptr;
    r.dout = s.dout + row;
    r.A = s.A + d * Np;
    r.B = s.B + b * L * Np;
    r.C = s.C + b * L * Np;
    r.bias = s.bias ? s.bias[d] : 0.f;
    r.skip = s.skip ? s.skip[d] : 0.f;
    r.softplus = s.softplus;
    r.du = s.du + row;
    r.ddelta = s.ddelta + row;
    r.dz = s.dz ? s.dz + row : nullptr;
    r.dB = pB;
    r.dC = pC;
    r.dA = w.dA.data();
    r.h = w.h.data();
    r.a = w.a.data();
    r.carry = w.carry.data();
    r.dts = w.dts.data();
    r.ys = w.ys.data();
    r.sig_delta = w.sig_delta.data();
    r.sig_z = w.sig_z.data();
    kt.scan_bwd_row(r);
    for (int64_t n = 0; n < s.N; ++n) s.pA[(b * D + d) * s.N + n] = w.dA[size_t(n)];
    s.pD[b * D + d] = r.dD;
    s.pbias[b * D + d] = r.dbias;
  }
}

}  // namespace

SelectiveScanGrads selective_scan_bwd_cpu(const SelectiveScanParams& s, const torch::Tensor& dout) {
  return selective_scan_bwd_cpu_with(engine::kernels(), s, dout);
}

SelectiveScanGrads selective_scan_bwd_cpu_with(const engine::KernelTable& kt,
                                               const SelectiveScanParams& params,
                                               const torch::Tensor& dout) {
  const torch::Tensor &u = params.u, &delta = params.delta, &A = params.A, &B = params.B,
                      &C = params.C;
  const torch::Tensor &D_skip = params.D_skip, &z = params.z, &delta_bias = params.delta_bias;
  const bool delta_softplus = params.delta_softplus;
  TORCH_CHECK(u.scalar_type() == torch::kFloat32 && dout.scalar_type() == torch::kFloat32,
              "selective_scan_bwd_cpu: float32 only, got u ", u.scalar_type(), " and dout ",
              dout.scalar_type());
  TORCH_CHECK(dout.sizes() == u.sizes(), "selective_scan_bwd_cpu: dout must have u's shape ",
              u.sizes(), ", got ", dout.sizes());
  const int64_t Bt = params.batch, D = params.dim, L = params.length, N = params.dstate;
  const int64_t Np = engine::round_up(std::max<int64_t>(N, 1), kt.width);
  const int64_t blocks = (D + kChannelBlock - 1) / kChannelBlock, tasks = Bt * blocks;
  // The states padded to the kernel's vector width with zeros (ScanBwdRow).
  const auto padded = [Np](const torch::Tensor& t) {  // [..., N] -> [..., Np]
    std::vector<int64_t> sz(t.sizes().begin(), t.sizes().end());
    sz.back() = Np;
    torch::Tensor p = torch::zeros(sz, torch::kFloat32);
    p.narrow(-1, 0, t.size(-1)).copy_(t);
    return p;
  };
  const torch::Tensor uc = u.contiguous(), dc = delta.contiguous(), gc = dout.contiguous();
  const torch::Tensor Ac = padded(A);                  // [D, Np]
  const torch::Tensor Bc = padded(B.transpose(1, 2));  // [Bt, L, Np]
  const torch::Tensor Cc = padded(C.transpose(1, 2));  // [Bt, L, Np]
  const torch::Tensor sk = D_skip.defined() ? D_skip.contiguous() : torch::Tensor();
  const torch::Tensor zc = z.defined() ? z.contiguous() : torch::Tensor();
  const torch::Tensor db = delta_bias.defined() ? delta_bias.contiguous() : torch::Tensor();
  const auto f32 = torch::TensorOptions().dtype(torch::kFloat32);
  const auto f64 = torch::TensorOptions().dtype(torch::kFloat64);
  torch::Tensor du = torch::empty({Bt, D, L}, f32), ddelta = torch::empty({Bt, D, L}, f32);
  torch::Tensor dz = z.defined() ? torch::empty({Bt, D, L}, f32) : torch::Tensor();
  torch::Tensor part = torch::empty({tasks, 2, L, Np}, f32);  // per-task dB, dC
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
                   Np,
                   blocks,
                   delta_softplus};
  // No exceptions inside: plain arithmetic on preallocated buffers.
  at::parallel_for(0, tasks, 1, [&](int64_t begin, int64_t end) {
    const auto steps = static_cast<size_t>(L), states = static_cast<size_t>(Np);
    TaskBuffers w{std::vector<float>(steps * states), std::vector<float>(steps * states),
                  std::vector<float>(states),         std::vector<float>(steps),
                  std::vector<float>(steps),          std::vector<float>(steps),
                  std::vector<float>(steps),          std::vector<double>(states)};
    for (int64_t task = begin; task < end; ++task) run_task(kt, s, task, w);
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
            const float* slot = pp + (b * blocks + j) * 2 * L * Np;
            sb += double(slot[t * Np + n]);
            sc += double(slot[L * Np + t * Np + n]);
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
