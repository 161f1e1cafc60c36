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

/// exp(x) to about 1 ulp. exp(x) = 2^k exp(r) with k = round(x / ln 2) and
/// r = x - k ln 2 in [-ln2/2, ln2/2] (ln 2 split into a high part, exact when multiplied by k,
/// and a low part: Cody-Waite); exp(r) by its Taylor series to r^7 (truncation error
/// |r|^8 / 8! < 5e-9); 2^k written into the exponent bits. x is clamped to [-87, 88] so that 2^k
/// stays a normal float: exp(-87) = 1.6e-38 stands in for anything smaller (in the scan
/// x = dt * A <= 0 multiplies a state that is forgotten anyway) and exp(88) = 1.7e38 for larger.
PREMAMBA_VECTORISE_SELECTS inline float exp_approx(float x) {
  constexpr float kLog2e = 1.44269504088896341f;
  constexpr float kLn2Hi = 0.693145751953125f;      // 12 significant bits
  constexpr float kLn2Lo = 1.428606765330187e-06f;  // ln 2 - kLn2Hi
  constexpr float kRound = 12582912.f;              // 1.5 * 2^23: (y + kRound) - kRound = round(y)
  x = x < -87.f ? -87.f : x;
  x = x > 88.f ? 88.f : x;
  const float kf = (x * kLog2e + kRound) - kRound;
  const float r = (x - kf * kLn2Hi) - kf * kLn2Lo;
  float p = 1.f / 5040.f;
  p = p * r + 1.f / 720.f;
  p = p * r + 1.f / 120.f;
  p = p * r + 1.f / 24.f;
  p = p * r + 1.f / 6.f;
  p = p * r + 0.5f;
  p = p * r + 1.f;
  p = p * r + 1.f;
  const int32_t bits = (static_cast<int32_t>(kf) + 127) << 23;  // 2^k, k in [-126, 127]
  float scale;
  std::memcpy(&scale, &bits, sizeof scale);
  return p * scale;
}

/// log1p(v) for v in [0, 1]: 2 atanh(s) with s = v / (2 + v) in [0, 1/3], by its odd series
/// 2 (s + s^3/3 + ... + s^17/17) (next term < 2 (1/3)^19 / 19 = 9e-11; relative error < 1e-8,
/// and no cancellation for small v, where s ~ v / 2).
PREMAMBA_VECTORISE_SELECTS inline float log1p_unit(float v) {
  const float s = v / (2.f + v), s2 = s * s;
  float q = 1.f / 17.f;
  q = q * s2 + 1.f / 15.f;
  q = q * s2 + 1.f / 13.f;
  q = q * s2 + 1.f / 11.f;
  q = q * s2 + 1.f / 9.f;
  q = q * s2 + 1.f / 7.f;
  q = q * s2 + 1.f / 5.f;
  q = q * s2 + 1.f / 3.f;
  q = q * s2 + 1.f;
  return 2.f * s * q;
}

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

/// TORCH_CHECKs that `t` is a contiguous float32 CPU tensor of exactly `sizes`.
void check_arg(const torch::Tensor& t, const char* name, c10::IntArrayRef sizes) {
  TORCH_CHECK(t.defined(), "selective_scan: ", name, " is undefined");
  TORCH_CHECK(t.scalar_type() == torch::kFloat32, "selective_scan: ", name,
              " must be float32, got ", t.scalar_type());
  TORCH_CHECK(t.device().is_cpu(), "selective_scan: ", name, " must be on the CPU, got ",
              t.device());
  TORCH_CHECK(t.sizes() == sizes, "selective_scan: ", name, " must have shape ", sizes, ", got ",
              t.sizes());
  TORCH_CHECK(t.is_contiguous(), "selective_scan: ", name, " must be contiguous");
}

}  // namespace

torch::Tensor selective_scan(const torch::Tensor& u, const torch::Tensor& delta,
                             const torch::Tensor& A, const torch::Tensor& B, const torch::Tensor& C,
                             const torch::Tensor& D_skip, const torch::Tensor& z,
                             const torch::Tensor& delta_bias, bool delta_softplus) {
  TORCH_CHECK(u.defined() && u.dim() == 3, "selective_scan: u must be [Bt, D, L], got ",
              u.defined() ? u.sizes() : c10::IntArrayRef{});
  TORCH_CHECK(A.defined() && A.dim() == 2, "selective_scan: A must be [D, N], got ",
              A.defined() ? A.sizes() : c10::IntArrayRef{});
  const int64_t Bt = u.size(0), D = u.size(1), L = u.size(2), N = A.size(1);
  check_arg(u, "u", {Bt, D, L});
  check_arg(delta, "delta", {Bt, D, L});
  check_arg(A, "A", {D, N});
  check_arg(B, "B", {Bt, N, L});
  check_arg(C, "C", {Bt, N, L});
  if (D_skip.defined()) check_arg(D_skip, "D", {D});
  if (z.defined()) check_arg(z, "z", {Bt, D, L});
  if (delta_bias.defined()) check_arg(delta_bias, "delta_bias", {D});
  flops::selective_scan(double(Bt), double(D), double(L), double(N), z.defined(), D_skip.defined());
  // Only a CPU kernel exists; a CUDA one would be chosen here from u.device().
  return selective_scan_cpu(u, delta, A, B, C, D_skip, z, delta_bias, delta_softplus);
}

torch::Tensor selective_scan_cpu(const torch::Tensor& u, const torch::Tensor& delta,
                                 const torch::Tensor& A, const torch::Tensor& B,
                                 const torch::Tensor& C, const torch::Tensor& D_skip,
                                 const torch::Tensor& z, const torch::Tensor& delta_bias,
                                 bool delta_softplus) {
  const int64_t Bt = u.size(0), D = u.size(1), L = u.size(2), N = A.size(1);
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
