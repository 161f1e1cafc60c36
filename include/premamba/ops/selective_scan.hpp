// Selective scan (the S6 recurrence of Mamba), with the semantics of mamba_ssm's
// `selective_scan_fn(u, delta, A, B, C, D, z, delta_bias, delta_softplus=True)` as the official
// PRE-Mamba code calls it (`mssm.py:193-233`): real A, "variable" B and C of shape [Bt, N, L]
// shared by all channels (the official code passes them as [Bt, 1, N, L], i.e. one group).
//
// Definition, per sequence b, channel d and state n, for t = 0 .. L-1 (h_{-1} = 0):
// clang-format off
//
//   dt_t   = softplus(delta[b, d, t] + delta_bias[d])     softplus(x) = log1p(exp(x)); x if x > 20
//   h_t[n] = exp(dt_t * A[d, n]) * h_{t-1}[n] + dt_t * B[b, n, t] * u[b, d, t]
//   y_t    = sum_n C[b, n, t] * h_t[n] + D[d] * u[b, d, t]
//   out    = y_t * silu(z[b, d, t])                        silu(z) = z / (1 + exp(-z))
//
// clang-format on
//
// Three entry points, as every op in ops/ (see ../shared/DESIGN.md):
//   selective_scan_ref  plain loops with double accumulation: the definition, used by the tests;
//   selective_scan_cpu  the fast CPU kernel: float32 like the CUDA kernel, parallel over the
//                       (sequence, channel) pairs, the recurrence of each in one sequential
//                       pass over L, its softplus, exponentials and SiLU vectorised (about
//                       1 ulp, see selective_scan_cpu.cpp);
//   selective_scan      the API boundary: validates the arguments (TORCH_CHECK) and dispatches
//                       (CPU only for now; a `selective_scan_cuda` would sit beside the cpu one).
// The ref and cpu functions assume validated arguments (they are called through selective_scan
// or by tests that validated them).
//
// Forward only, no autograd. Adding training later: a `SelectiveScanFunction`
// (torch::autograd::Function) wraps `selective_scan`, saves its inputs and, in backward, calls a
// `selective_scan_bwd_{ref,cpu}` pair that recomputes the states h_t of each (sequence, channel)
// pair forward (or from chunk checkpoints, as the CUDA kernel does) and runs the adjoint
// recurrence backward in time, with dy_t = dout_t * silu(z_t) and a_t = exp(dt_t A):
//   g_t = C_t dy_t + a_{t+1} g_{t+1}                  (dL/dh_t, g_L = 0)
//   dC_t += h_t dy_t,  dB_t += g_t dt_t u_t,  du_t = sum_n g_t dt_t B_t + D dy_t,
//   ddt_t = sum_n g_t (A a_t h_{t-1} + B_t u_t),  dA += g_t dt_t a_t h_{t-1},
// dz_t = dout_t y_t silu'(z_t), then through softplus into delta and delta_bias (B and C
// gradients sum over channels).
// The ref/cpu split stays: the ref backward is the definition the fast one is tested against.
#pragma once

#include <torch/torch.h>

namespace premamba::ops {

/// Validates and runs the scan. Shapes (Bt sequences, D channels, L steps, N states):
///   u, delta, z: [Bt, D, L]; A: [D, N]; B, C: [Bt, N, L]; D_skip, delta_bias: [D].
/// All float32, contiguous, on the CPU. `D_skip`, `z` and `delta_bias` may be undefined
/// (torch::Tensor()), meaning absent: no skip term, no output gate, zero bias.
/// Returns out [Bt, D, L] float32. Throws c10::Error (TORCH_CHECK) naming the bad argument.
torch::Tensor selective_scan(const torch::Tensor& u, const torch::Tensor& delta,
                             const torch::Tensor& A, const torch::Tensor& B, const torch::Tensor& C,
                             const torch::Tensor& D_skip, const torch::Tensor& z,
                             const torch::Tensor& delta_bias, bool delta_softplus = true);

/// The definition: nested loops, double accumulation of h and y, result rounded to float32.
torch::Tensor selective_scan_ref(const torch::Tensor& u, const torch::Tensor& delta,
                                 const torch::Tensor& A, const torch::Tensor& B,
                                 const torch::Tensor& C, const torch::Tensor& D_skip,
                                 const torch::Tensor& z, const torch::Tensor& delta_bias,
                                 bool delta_softplus = true);

/// The fast CPU kernel (float32 throughout, as the CUDA kernel), same arguments.
torch::Tensor selective_scan_cpu(const torch::Tensor& u, const torch::Tensor& delta,
                                 const torch::Tensor& A, const torch::Tensor& B,
                                 const torch::Tensor& C, const torch::Tensor& D_skip,
                                 const torch::Tensor& z, const torch::Tensor& delta_bias,
                                 bool delta_softplus = true);

}  // namespace premamba::ops
