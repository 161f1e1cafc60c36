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
// The forward, as every op in ops/ (see ../shared/DESIGN.md):
//   selective_scan_ref  plain loops with double accumulation: the definition, used by the tests;
//                       reads float32 or float64 and returns the input dtype;
//   selective_scan_cpu  the fast CPU kernel: float32 like the CUDA kernel, parallel over the
//                       (sequence, channel) pairs, the recurrence of each in one sequential
//                       pass over L, its softplus, exponentials and SiLU vectorised (about
//                       1 ulp, see selective_scan_cpu.cpp);
//   selective_scan      the API boundary: validates the arguments once into a
//                       SelectiveScanParams (selective_scan_params, TORCH_CHECK) and dispatches
//                       (CPU only for now; a `selective_scan_cuda` would sit beside the cpu one).
// The ref and cpu kernels take the validated SelectiveScanParams (their overloads on the nine
// tensors, for tests and benchmarks, validate first). `selective_scan` itself is forward only (no
// autograd graph).
//
// The backward:
//   selective_scan_bwd_ref   plain loops in double: the definition of the gradients. Per
//                            (sequence, channel) pair it recomputes the states h_t forward and
//                            runs the adjoint recurrence backward in time (below);
//   selective_scan_autograd  a `SelectiveScanFunction` (torch::autograd::Function,
//                            selective_scan_autograd.cpp): forward is `selective_scan` for float32
//                            (bit for bit) and the validated `selective_scan_ref` for float64
//                            (used by the gradient checks); it saves its inputs and, in backward,
//                            calls selective_scan_bwd_cpu (float32) or _bwd_ref (float64).
//   selective_scan_bwd_cpu   the fast float32 backward (selective_scan_bwd_cpu.cpp), tested
//                            against the ref; the autograd wrapper uses it for float32. It keeps
//                            every step's state (L * N floats per task) where the CUDA kernel
//                            would recompute from chunk checkpoints.
//
// The adjoint recurrence, with dy_t = dout_t * silu(z_t) and a_t = exp(dt_t A):
//   g_t = C_t dy_t + a_{t+1} g_{t+1}                  (dL/dh_t, g_L = 0)
//   dC_t += h_t dy_t,  dB_t += g_t dt_t u_t,  du_t = sum_n g_t dt_t B_t + D dy_t,
//   ddt_t = sum_n g_t (A a_t h_{t-1} + B_t u_t),  dA += g_t dt_t a_t h_{t-1},  dD += dy_t u_t,
// dz_t = dout_t y_t silu'(z_t) (y_t before the gate), then ddelta_t = ddt_t softplus'(delta_t +
// delta_bias) (ddt_t itself without softplus; the same threshold 20) and ddelta_bias sums ddelta
// over sequences and steps (B and C gradients sum over channels, A and D over sequences).
#pragma once

#include <torch/torch.h>

namespace premamba::ops {

/// The scan's nine arguments with their sizes, validated once at the API boundary (as mamba's
/// csrc fills its SSMParamsBase before any kernel runs); every kernel below takes one.
struct SelectiveScanParams {
  torch::Tensor u, delta;    // [Bt, D, L]
  torch::Tensor A;           // [D, N]
  torch::Tensor B, C;        // [Bt, N, L]
  torch::Tensor D_skip;      // [D], or undefined: no skip term
  torch::Tensor z;           // [Bt, D, L], or undefined: no output gate
  torch::Tensor delta_bias;  // [D], or undefined: zero bias
  bool delta_softplus = true;
  int64_t batch = 0, dim = 0, length = 0, dstate = 0;  // Bt, D, L, N
};

/// Checks the arguments (every defined tensor of `dtype`, on the CPU, contiguous, of the shapes
/// above) and returns them with their sizes. Throws c10::Error (TORCH_CHECK) that starts with
/// `who` and names the bad argument, its expected and its actual shape or type.
SelectiveScanParams selective_scan_params(const torch::Tensor& u, const torch::Tensor& delta,
                                          const torch::Tensor& A, const torch::Tensor& B,
                                          const torch::Tensor& C, const torch::Tensor& D_skip,
                                          const torch::Tensor& z, const torch::Tensor& delta_bias,
                                          bool delta_softplus, c10::ScalarType dtype,
                                          const char* who = "selective_scan");

/// Validates (float32) and runs the scan. Shapes (Bt sequences, D channels, L steps, N states):
///   u, delta, z: [Bt, D, L]; A: [D, N]; B, C: [Bt, N, L]; D_skip, delta_bias: [D].
/// All float32, contiguous, on the CPU. `D_skip`, `z` and `delta_bias` may be undefined
/// (torch::Tensor()), meaning absent: no skip term, no output gate, zero bias.
/// Returns out [Bt, D, L] float32. Throws c10::Error (TORCH_CHECK) naming the bad argument.
torch::Tensor selective_scan(const torch::Tensor& u, const torch::Tensor& delta,
                             const torch::Tensor& A, const torch::Tensor& B, const torch::Tensor& C,
                             const torch::Tensor& D_skip, const torch::Tensor& z,
                             const torch::Tensor& delta_bias, bool delta_softplus = true);

/// The definition: nested loops, double accumulation of h and y, result in the input dtype
/// (float32 or float64).
torch::Tensor selective_scan_ref(const SelectiveScanParams& s);

/// The fast CPU kernel (float32 throughout, as the CUDA kernel).
torch::Tensor selective_scan_cpu(const SelectiveScanParams& s);

/// Gradients of a scan; the optional ones are undefined where the input was absent.
struct SelectiveScanGrads {
  torch::Tensor du, ddelta, dA, dB, dC, dD, dz, ddelta_bias;
};

/// The definition of the backward: given the forward's arguments and dout [Bt, D, L], the
/// gradients of sum(out * dout) with respect to every input. Plain loops in double; float32
/// or float64 inputs, the gradients in the input dtype.
SelectiveScanGrads selective_scan_bwd_ref(const SelectiveScanParams& s, const torch::Tensor& dout);

/// The fast backward, float32: parallel over (sequence, block of 8 channels), states recomputed
/// per channel into per-task buffers, the sums over channels and sequences reduced in a fixed
/// order (thread-count independent). Agrees with the ref to float32 rounding.
SelectiveScanGrads selective_scan_bwd_cpu(const SelectiveScanParams& s, const torch::Tensor& dout);

/// The kernels on the nine tensors (tests and benchmarks): validated by selective_scan_params
/// in u's dtype, then run.
inline SelectiveScanParams selective_scan_params_like_u(
    const torch::Tensor& u, const torch::Tensor& delta, const torch::Tensor& A,
    const torch::Tensor& B, const torch::Tensor& C, const torch::Tensor& D_skip,
    const torch::Tensor& z, const torch::Tensor& delta_bias, bool delta_softplus, const char* who) {
  return selective_scan_params(u, delta, A, B, C, D_skip, z, delta_bias, delta_softplus,
                               u.defined() ? u.scalar_type() : torch::kFloat32, who);
}
inline torch::Tensor selective_scan_ref(const torch::Tensor& u, const torch::Tensor& delta,
                                        const torch::Tensor& A, const torch::Tensor& B,
                                        const torch::Tensor& C, const torch::Tensor& D_skip,
                                        const torch::Tensor& z, const torch::Tensor& delta_bias,
                                        bool delta_softplus = true) {
  return selective_scan_ref(selective_scan_params_like_u(u, delta, A, B, C, D_skip, z, delta_bias,
                                                         delta_softplus, "selective_scan_ref"));
}
inline torch::Tensor selective_scan_cpu(const torch::Tensor& u, const torch::Tensor& delta,
                                        const torch::Tensor& A, const torch::Tensor& B,
                                        const torch::Tensor& C, const torch::Tensor& D_skip,
                                        const torch::Tensor& z, const torch::Tensor& delta_bias,
                                        bool delta_softplus = true) {
  return selective_scan_cpu(selective_scan_params(u, delta, A, B, C, D_skip, z, delta_bias,
                                                  delta_softplus, torch::kFloat32,
                                                  "selective_scan_cpu"));
}
inline SelectiveScanGrads selective_scan_bwd_ref(const torch::Tensor& u, const torch::Tensor& delta,
                                                 const torch::Tensor& A, const torch::Tensor& B,
                                                 const torch::Tensor& C,
                                                 const torch::Tensor& D_skip,
                                                 const torch::Tensor& z,
                                                 const torch::Tensor& delta_bias,
                                                 bool delta_softplus, const torch::Tensor& dout) {
  return selective_scan_bwd_ref(
      selective_scan_params_like_u(u, delta, A, B, C, D_skip, z, delta_bias, delta_softplus,
                                   "selective_scan_bwd_ref"),
      dout);
}
inline SelectiveScanGrads selective_scan_bwd_cpu(const torch::Tensor& u, const torch::Tensor& delta,
                                                 const torch::Tensor& A, const torch::Tensor& B,
                                                 const torch::Tensor& C,
                                                 const torch::Tensor& D_skip,
                                                 const torch::Tensor& z,
                                                 const torch::Tensor& delta_bias,
                                                 bool delta_softplus, const torch::Tensor& dout) {
  return selective_scan_bwd_cpu(
      selective_scan_params(u, delta, A, B, C, D_skip, z, delta_bias, delta_softplus,
                            torch::kFloat32, "selective_scan_bwd_cpu"),
      dout);
}

/// The scan with autograd (SelectiveScanFunction), same arguments as `selective_scan`.
/// float32 inputs: the forward is `selective_scan` (same checks, same result bit for bit);
/// float64 inputs (all of them float64): the forward is `selective_scan_ref`, validated alike.
/// Backward: selective_scan_bwd_cpu for float32, selective_scan_bwd_ref for float64.
torch::Tensor selective_scan_autograd(const torch::Tensor& u, const torch::Tensor& delta,
                                      const torch::Tensor& A, const torch::Tensor& B,
                                      const torch::Tensor& C, const torch::Tensor& D_skip,
                                      const torch::Tensor& z, const torch::Tensor& delta_bias,
                                      bool delta_softplus = true);

}  // namespace premamba::ops
