// selective_scan (argument validation + dispatch) and selective_scan_cpu, the fast CPU kernel.
// Semantics in selective_scan.hpp. The official code runs mamba_ssm's CUDA kernel
// (`selective_scan_cuda.fwd`, called from `mssm.py:37` via `mssm.py:230`).
#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include "common/fast_math.hpp"
#include "premamba/flops.hpp"
#include "premamba/ops/selective_scan.hpp"

namespace premamba::ops {

namespace {

// ---------------------------------------------------------------------------------------------
// Vectorisable float32 math. std::exp / std::log1p are scalar library calls (GCC vectorises them
// only under -ffast-math), and the N exponentials of every step plus the softplus and SiLU of
// every (channel, step) dominate the scan; these loops compile to SSE/AVX code instead.
// GCC keeps float compares as branches under its default -ftrapping-math, which stops the
// selects (clamps, thresholds) from vectorising; the scan raises no FP exceptions anyone reads,
// so the helpers lift it. (Clang vectorises selects without being asked.)
#if defined(__GNUC__) && !defined(__clang__)
#define PREMAMBA_VECTORISE_SELECTS __attribute__((optimize("no-trapping-math")))
#else
#define PREMAMBA_VECTORISE_SELECTS
#endif

// exp and log1p: the tree's one fast float32 version (common/fast_math.hpp, about 1 ulp).
using fastmath::exp_approx;
using fastmath::log1p_unit;

/// dt[t] = softplus(delta[t] + bias) with the kernel's threshold (x > 20 -> x), for t < L.
/// softplus(x) = max(x, 0) + log1p(exp(-|x|)), the same function as log1p(exp(x)).
PREMAMBA_VECTORISE_SELECTS void softplus_row(float* __restrict dt, const float* __restrict delta,
                                             float bias, int64_t L) {
  for (int64_t t = 0; t < L; ++t) {
    const float x = delta[t] + bias;
    const float ax = x < 0.f ? -x : x;
    const float sp = (x > 0.f ? x : 0.f) + log1p_unit(exp_approx(-ax));
    dt[t] = x > 20.f ? x : sp;
  }
}

/// x[i] = exp(x[i]) for i < n, in place.
PREMAMBA_VECTORISE_SELECTS void exp_inplace(float* __restrict x, int64_t n) {
  for (int64_t i = 0; i < n; ++i) x[i] = exp_approx(x[i]);
}

/// y[t] *= silu(z[t]) = z / (1 + exp(-z)), for t < L.
PREMAMBA_VECTORISE_SELECTS void silu_gate_row(float* __restrict y, const float* __restrict z,
                                              int64_t L) {
  for (int64_t t = 0; t < L; ++t) y[t] *= z[t] / (1.f + exp_approx(-z[t]));
}

/// "float32", "float64", else c10's name.
std::string dtype_name(c10::ScalarType t) {
  return t == torch::kFloat32 ? "float32" : t == torch::kFloat64 ? "float64" : c10::toString(t);
}

/// TORCH_CHECKs that `t` is a contiguous `dtype` CPU tensor of exactly `sizes`.
void check_arg(const char* who, const torch::Tensor& t, const char* name, c10::IntArrayRef sizes,
               c10::ScalarType dtype) {
  TORCH_CHECK(t.defined(), who, ": ", name, " is undefined");
  TORCH_CHECK(t.scalar_type() == dtype, who, ": ", name, " must be ", dtype_name(dtype),
              " like u, got ", dtype_name(t.scalar_type()));
  TORCH_CHECK(t.device().is_cpu(), who, ": ", name, " must be on the CPU, got ", t.device());
  TORCH_CHECK(t.sizes() == sizes, who, ": ", name, " must have shape ", sizes, ", got ", t.sizes());
  TORCH_CHECK(t.is_contiguous(), who, ": ", name, " must be contiguous");
}

}  // namespace

SelectiveScanParams selective_scan_params(const torch::Tensor& u, const torch::Tensor& delta,
                                          const torch::Tensor& A, const torch::Tensor& B,
                                          const torch::Tensor& C, const torch::Tensor& D_skip,
                                          const torch::Tensor& z, const torch::Tensor& delta_bias,
                                          bool delta_softplus, c10::ScalarType dtype,
                                          const char* who) {
  TORCH_CHECK(u.defined() && u.dim() == 3, who, ": u must be [Bt, D, L], got ",
              u.defined() ? u.sizes() : c10::IntArrayRef{});
  TORCH_CHECK(A.defined() && A.dim() == 2, who, ": A must be [D, N], got ",
              A.defined() ? A.sizes() : c10::IntArrayRef{});
  SelectiveScanParams s{u,          delta,          A,         B,         C,         D_skip,   z,
                        delta_bias, delta_softplus, u.size(0), u.size(1), u.size(2), A.size(1)};
  const int64_t Bt = s.batch, D = s.dim, L = s.length, N = s.dstate;
  check_arg(who, u, "u", {Bt, D, L}, dtype);
  check_arg(who, delta, "delta", {Bt, D, L}, dtype);
  check_arg(who, A, "A", {D, N}, dtype);
  check_arg(who, B, "B", {Bt, N, L}, dtype);
  check_arg(who, C, "C", {Bt, N, L}, dtype);
  if (D_skip.defined()) check_arg(who, D_skip, "D", {D}, dtype);
  if (z.defined()) check_arg(who, z, "z", {Bt, D, L}, dtype);
  if (delta_bias.defined()) check_arg(who, delta_bias, "delta_bias", {D}, dtype);
  return s;
}

torch::Tensor selective_scan(const torch::Tensor& u, const torch::Tensor& delta,
                             const torch::Tensor& A, const torch::Tensor& B, const torch::Tensor& C,
                             const torch::Tensor& D_skip, const torch::Tensor& z,
                             const torch::Tensor& delta_bias, bool delta_softplus) {
  const SelectiveScanParams s = selective_scan_params(u, delta, A, B, C, D_skip, z, delta_bias,
                                                      delta_softplus, torch::kFloat32);
  flops::selective_scan(double(s.batch), double(s.dim), double(s.length), double(s.dstate),
                        z.defined(), D_skip.defined());
  // Only a CPU kernel exists; a CUDA one would be chosen here from u.device().
  return selective_scan_cpu(s);
}

torch::Tensor selective_scan_cpu(const SelectiveScanParams& s) {
  const torch::Tensor &u = s.u, &delta = s.delta, &A = s.A, &B = s.B, &C = s.C;
  const torch::Tensor &D_skip = s.D_skip, &z = s.z, &delta_bias = s.delta_bias;
  const bool delta_softplus = s.delta_softplus;
  const int64_t Bt = s.batch, D = s.dim, L = s.length, N = s.dstate;
  torch::Tensor out = torch::empty({Bt, D, L}, torch::kFloat32);  // [Bt, D, L]
  if (out.numel() == 0) return out;

  // B and C are read once per (sequence, channel, step) across all N states: transpose them
  // (once, outside the parallel body) so the N values of one step are adjacent.
  const torch::Tensor Bt_ln = B.transpose(1, 2).contiguous();  // [Bt, L, N]
  const torch::Tensor Ct_ln = C.transpose(1, 2).contiguous();  // [Bt, L, N]

  const float* pu = u.data_ptr<float>();                                               // [Bt, D, L]
  const float* pdelta = delta.data_ptr<float>();                                       // [Bt, D, L]
  const float* pA = A.data_ptr<float>();                                               // [D, N]
  const float* pB = Bt_ln.data_ptr<float>();                                           // [Bt, L, N]
  const float* pC = Ct_ln.data_ptr<float>();                                           // [Bt, L, N]
  const float* pD = D_skip.defined() ? D_skip.data_ptr<float>() : nullptr;             // [D]
  const float* pz = z.defined() ? z.data_ptr<float>() : nullptr;                       // [Bt, D, L]
  const float* pbias = delta_bias.defined() ? delta_bias.data_ptr<float>() : nullptr;  // [D]
  float* pout = out.data_ptr<float>();                                                 // [Bt, D, L]

  // One task = one (sequence b, channel d) pair = row p = b * D + d of the [Bt * D, L] views.
  // Pairs are independent; each runs in passes over its row, only the recurrence sequential:
  //   1. dt[t] = softplus(delta[t] + bias)                   (vectorised over t)
  //   then per chunk of kChunk steps:
  //   2. decay[t, n] = exp(dt[t] A[n])                       (vectorised over the chunk's t, n)
  //   3. h = decay[t] h + B_t (dt u); y[t] = C_t . h + D u   (sequential in t, vectorised over n)
  //   4. y[t] *= silu(z[t])                                  (vectorised over t)
  // Grain: enough pairs per task to amortise the scheduling.
  constexpr int64_t kChunk = 64;
  const int64_t work_per_pair = std::max<int64_t>(1, L * N);
  const int64_t grain = std::max<int64_t>(1, at::internal::GRAIN_SIZE / work_per_pair);
  at::parallel_for(0, Bt * D, grain, [&](int64_t begin, int64_t end) {
    std::vector<float> h(static_cast<size_t>(N));               // [N] states of the pair
    std::vector<float> decay(static_cast<size_t>(kChunk * N));  // [kChunk, N] of the chunk
    std::vector<float> dt_row(static_cast<size_t>(L));          // [L] steps of the pair
    float* hp = h.data();
    float* ep = decay.data();
    float* dtp = dt_row.data();
    for (int64_t p = begin; p < end; ++p) {
      const int64_t b = p / D, d = p % D;
      const float* u_row = pu + p * L;          // [L]
      const float* delta_row = pdelta + p * L;  // [L]
      const float* A_row = pA + d * N;          // [N]
      const float* B_seq = pB + b * L * N;      // [L, N]
      const float* C_seq = pC + b * L * N;      // [L, N]
      const float bias = pbias ? pbias[d] : 0.f;
      const float skip = pD ? pD[d] : 0.f;
      float* out_row = pout + p * L;  // [L]

      // 1.
      if (delta_softplus) {
        softplus_row(dtp, delta_row, bias, L);
      } else {
        for (int64_t t = 0; t < L; ++t) dtp[t] = delta_row[t] + bias;
      }

      std::fill(h.begin(), h.end(), 0.f);
      for (int64_t t0 = 0; t0 < L; t0 += kChunk) {
        const int64_t T = std::min(kChunk, L - t0);
        // 2.
        for (int64_t i = 0; i < T; ++i)
          for (int64_t n = 0; n < N; ++n) ep[i * N + n] = dtp[t0 + i] * A_row[n];
        exp_inplace(ep, T * N);
        // 3.
        for (int64_t i = 0; i < T; ++i) {
          const int64_t t = t0 + i;
          const float ut = u_row[t];
          const float dt_u = dtp[t] * ut;    // the CUDA kernel forms B * (dt * u) too
          const float* e_t = ep + i * N;     // [N]
          const float* B_t = B_seq + t * N;  // [N]
          const float* C_t = C_seq + t * N;  // [N]
          for (int64_t n = 0; n < N; ++n) hp[n] = e_t[n] * hp[n] + B_t[n] * dt_u;
          float y = skip * ut;
          for (int64_t n = 0; n < N; ++n) y += C_t[n] * hp[n];
          out_row[t] = y;
        }
      }

      // 4.
      if (pz) silu_gate_row(out_row, pz + p * L, L);
    }
  });
  return out;
}

}  // namespace premamba::ops
