// Submanifold 3x3x3 convolution, spconv SubMConv3d semantics
// (../shared/golden/SPCONV_SEMANTICS.md):
//
//   out[p] = bias + sum over taps r in {0,1,2}^3 with p + (r - 1) active in the same batch element:
//                   W[:, r0, r1, r2, :] @ in[p + (r - 1)]
//
// weight in spconv's KRSC layout [Cout, 3, 3, 3, Cin]; kernel axis 0 pairs with grid x, 1 with y,
// 2 with the time bin; no kernel flip (= torch conv3d with weight.permute({0, 4, 1, 2, 3}),
// padding 1, evaluated at the active sites with inactive inputs 0). Output rows = input rows.
// The neighbour relation comes from a KernelMap built once per stage.
//
// `submanifold_conv3d` is forward only (no autograd graph). The backward (for L = sum(out * g)):
//   grad_in[q]   = sum_{p, r: nbr[p][r] == q} W[:, r]^T g[p]   (= sum_r W[:, mirror(r)]^T
//                  g[nbr[q][r]]: a gather per input row, see KernelMap::mirror)
//   grad_W[:, r] = sum_p g[p] in[nbr[p][r]]^T,   grad_b = sum_p g[p]
// as `submanifold_conv3d_bwd_ref` (plain loops, double) and `submanifold_conv3d_bwd_cpu` (float32,
// parallel, deterministic), and `submanifold_conv3d_autograd` (SubmConvFunction). float32 on the
// fast path; float64 (all arguments) runs the ref forward and backward (gradient checks). CPU.
#pragma once

#include <torch/torch.h>

#include <memory>

#include "premamba/kernel_map.hpp"

namespace premamba::ops {

/// Validates the arguments of the functions below; throws c10::Error naming the bad shape, dtype
/// or device: features [n, Cin] with n == kmap.size(), weight [Cout, 3, 3, 3, Cin], bias [Cout]
/// or undefined (no bias), all float32 or all float64, all CPU, kmap defined.
void check_submanifold_conv3d_args(const torch::Tensor& features, const KernelMap& kmap,
                                   const torch::Tensor& weight, const torch::Tensor& bias);

/// The definition in plain loops (double accumulation, one output element at a time). Slow; for
/// tests and the float64 path. Result in the input dtype.
torch::Tensor submanifold_conv3d_ref(const torch::Tensor& features,  // [n, Cin]
                                     const KernelMap& kmap,
                                     const torch::Tensor& weight,  // [Cout, 3, 3, 3, Cin]
                                     const torch::Tensor& bias);   // [Cout] or undefined
                                                                   // -> [n, Cout]

/// Fast CPU version (float32 only): direct gather loop over output rows in parallel
/// (at::parallel_for), weights repacked as [27, Cin, Cout], the accumulator row held in vector
/// registers for Cout in {8, 16, 32, 64} (a generic loop otherwise), float32 accumulation in the
/// fixed order bias, (tap, cin). Results do not depend on the thread count.
torch::Tensor submanifold_conv3d_cpu(const torch::Tensor& features,  // [n, Cin]
                                     const KernelMap& kmap,
                                     const torch::Tensor& weight,  // [Cout, 3, 3, 3, Cin]
                                     const torch::Tensor& bias);   // [Cout] or undefined
                                                                   // -> [n, Cout]

/// Dispatcher: validates, then runs the implementation for the features' device (CPU only for
/// now; float64 runs the ref). Non-contiguous inputs are accepted.
torch::Tensor submanifold_conv3d(const torch::Tensor& features,  // [n, Cin]
                                 const KernelMap& kmap,
                                 const torch::Tensor& weight,  // [Cout, 3, 3, 3, Cin]
                                 const torch::Tensor& bias);   // [Cout] or undefined
                                                               // -> [n, Cout]

/// Gradients of sum(out * grad_out); grad_bias undefined where there was no bias.
struct SubmConvGrads {
  torch::Tensor grad_input;   // [n, Cin]
  torch::Tensor grad_weight;  // [Cout, 3, 3, 3, Cin]
  torch::Tensor grad_bias;    // [Cout] or undefined
};

/// The forward's checks plus grad_out [n, Cout] of the features' dtype on the CPU.
void check_submanifold_conv3d_bwd_args(const torch::Tensor& features, const KernelMap& kmap,
                                       const torch::Tensor& weight, const torch::Tensor& bias,
                                       const torch::Tensor& grad_out);

/// The definition of the backward: plain loops scattering every (p, tap) pair, double
/// accumulation; float32 or float64, gradients in the input dtype. Validates like the forward.
SubmConvGrads submanifold_conv3d_bwd_ref(const torch::Tensor& features,  // [n, Cin]
                                         const KernelMap& kmap,
                                         const torch::Tensor& weight,     // [Cout, 3, 3, 3, Cin]
                                         const torch::Tensor& bias,       // [Cout] or undefined
                                         const torch::Tensor& grad_out);  // [n, Cout]

/// Fast CPU backward, float32: grad_input gathered per input row through the mirror tap in
/// parallel over rows; grad_weight in parallel over taps (each tap's pairs in row order);
/// grad_bias column sums in double. Results do not depend on the thread count.
SubmConvGrads submanifold_conv3d_bwd_cpu(const torch::Tensor& features,  // [n, Cin]
                                         const KernelMap& kmap,
                                         const torch::Tensor& weight,     // [Cout, 3, 3, 3, Cin]
                                         const torch::Tensor& bias,       // [Cout] or undefined
                                         const torch::Tensor& grad_out);  // [n, Cout]

/// The conv with autograd (SubmConvFunction): gradients for features, weight and bias. The
/// function keeps `kmap` alive until its backward has run. float32: forward
/// `submanifold_conv3d`, backward `_bwd_cpu`; float64: both through the ref. Without grad mode or
/// without an input that requires grad it is exactly `submanifold_conv3d` (no graph).
torch::Tensor submanifold_conv3d_autograd(const torch::Tensor& features,  // [n, Cin]
                                          std::shared_ptr<const KernelMap> kmap,
                                          const torch::Tensor& weight,  // [Cout, 3, 3, 3, Cin]
                                          const torch::Tensor& bias);   // [Cout] or undefined
                                                                        // -> [n, Cout]

}  // namespace premamba::ops
