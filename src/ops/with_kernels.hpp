// Internal: the fast ops that run the engine's kernels, with a chosen kernel table (the tests
// run every instruction set the CPU has; the public entry points use engine::kernels()).
#pragma once

#include <torch/torch.h>

#include "engine/kernels.hpp"
#include "premamba/ops/selective_scan.hpp"
#include "premamba/ops/submanifold_conv.hpp"

namespace premamba::ops {

SelectiveScanGrads selective_scan_bwd_cpu_with(const engine::KernelTable& kt,
                                               const SelectiveScanParams& s,
                                               const torch::Tensor& dout);
/// The same on the nine tensors (tests and benchmarks), validated as float32 first.
inline SelectiveScanGrads selective_scan_bwd_cpu_with(
    const engine::KernelTable& kt, const torch::Tensor& u, const torch::Tensor& delta,
    const torch::Tensor& A, const torch::Tensor& B, const torch::Tensor& C,
    const torch::Tensor& D_skip, const torch::Tensor& z, const torch::Tensor& delta_bias,
    bool delta_softplus, const torch::Tensor& dout) {
  return selective_scan_bwd_cpu_with(
      kt,
      selective_scan_params(u, delta, A, B, C, D_skip, z, delta_bias, delta_softplus,
                            torch::kFloat32, "selective_scan_bwd_cpu"),
      dout);
}

/// The scan's backward over point-major rows (engine::ScanBwdRows: N = 16, the SiLU(z) gate and
/// softplus(delta + bias) on; the row inputs and the du, ddelta, dz outputs in `rows`) for B
/// sequences, sequence b at rows [batch_begin[b], batch_begin[b + 1]), channels [0, Di) with
/// Di % kt.width == 0. Writes dBC [n, ld_bc] (dB in columns [0, 16), dC in [16, 32)), and dA
/// [Di, 16], dD [Di], dbias [Di] summed over the sequences in order, in double. The result does
/// not depend on the thread count. `ckpt` (or null) holds the forward's states before every
/// kScanChunk-th step, [chunks, 16, Di] with sequence b's from chunk ckpt_begin[b]
/// (engine::MssmBuffers::ckpt); without it the kernel makes them itself.
void selective_scan_bwd_rows_with(const engine::KernelTable& kt, const engine::ScanBwdRows& rows,
                                  const int64_t* batch_begin, int64_t B, int64_t Di, float* dBC,
                                  int64_t ld_bc, double* dA, double* dD, double* dbias,
                                  const float* ckpt = nullptr, const int64_t* ckpt_begin = nullptr);

/// engine::ScanBwdRows over contiguous float32 arrays (tests, benchmarks): u, delta, dout, z,
/// du, ddelta, dz [n, D], BC [n, 2 kScanStates], A_t [kScanStates, D], bias and skip [D].
inline engine::ScanBwdRows contiguous_scan_bwd_rows(
    const torch::Tensor& u, const torch::Tensor& delta, const torch::Tensor& dout,
    const torch::Tensor& z, const torch::Tensor& BC, const torch::Tensor& A_t,
    const torch::Tensor& bias, const torch::Tensor& skip, torch::Tensor& du, torch::Tensor& ddelta,
    torch::Tensor& dz) {
  engine::ScanBwdRows r;
  r.ld = r.ld_z = r.ld_A = u.size(1);
  r.ld_bc = BC.size(1);
  r.u = u.data_ptr<float>();
  r.delta = delta.data_ptr<float>();
  r.dout = dout.data_ptr<float>();
  r.z = z.data_ptr<float>();
  r.BC = BC.data_ptr<float>();
  r.A = A_t.data_ptr<float>();
  r.bias = bias.data_ptr<float>();
  r.skip = skip.data_ptr<float>();
  r.du = du.data_ptr<float>();
  r.ddelta = ddelta.data_ptr<float>();
  r.dz = dz.data_ptr<float>();
  return r;
}

SubmConvGrads submanifold_conv3d_bwd_cpu_with(const engine::KernelTable& kt,
                                              const torch::Tensor& features, const KernelMap& kmap,
                                              const torch::Tensor& weight,
                                              const torch::Tensor& bias,
                                              const torch::Tensor& grad_out);

}  // namespace premamba::ops
