// Internal: the fast ops that run the engine's kernels, with a chosen kernel table (the tests
// run every instruction set the CPU has; the public entry points use engine::kernels()).
#pragma once

#include <torch/torch.h>

#include "premamba/ops/selective_scan.hpp"
#include "premamba/ops/submanifold_conv.hpp"

namespace premamba::engine {
struct KernelTable;
}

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

SubmConvGrads submanifold_conv3d_bwd_cpu_with(const engine::KernelTable& kt,
                                              const torch::Tensor& features, const KernelMap& kmap,
                                              const torch::Tensor& weight,
                                              const torch::Tensor& bias,
                                              const torch::Tensor& grad_out);

}  // namespace premamba::ops
