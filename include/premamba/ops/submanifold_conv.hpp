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
// Forward only, no autograd graph: the result never requires grad (a backward / autograd wrapper
// will reuse the KernelMap, see KernelMap::mirror). float32, CPU.
#pragma once

#include <torch/torch.h>

#include "premamba/kernel_map.hpp"

namespace premamba::ops {

/// Validates the arguments of the functions below; throws c10::Error naming the bad shape, dtype
/// or device: features [n, Cin] float32 with n == kmap.size(), weight [Cout, 3, 3, 3, Cin]
/// float32, bias [Cout] float32 or undefined (no bias), all CPU, kmap defined.
void check_submanifold_conv3d_args(const torch::Tensor& features, const KernelMap& kmap,
                                   const torch::Tensor& weight, const torch::Tensor& bias);

/// The definition in plain loops (double accumulation, one output element at a time). Slow; for
/// tests.
torch::Tensor submanifold_conv3d_ref(const torch::Tensor& features,  // [n, Cin]
                                     const KernelMap& kmap,
                                     const torch::Tensor& weight,  // [Cout, 3, 3, 3, Cin]
                                     const torch::Tensor& bias);   // [Cout] or undefined
                                                                   // -> [n, Cout]

/// Fast CPU version: direct gather loop over output rows in parallel (at::parallel_for), weights
/// repacked as [27, Cin, Cout], the accumulator row held in vector registers for Cout in
/// {8, 16, 32, 64} (a generic loop otherwise), float32 accumulation in the fixed order bias,
/// (tap, cin). Results do not depend on the thread count.
torch::Tensor submanifold_conv3d_cpu(const torch::Tensor& features,  // [n, Cin]
                                     const KernelMap& kmap,
                                     const torch::Tensor& weight,  // [Cout, 3, 3, 3, Cin]
                                     const torch::Tensor& bias);   // [Cout] or undefined
                                                                   // -> [n, Cout]

/// Dispatcher: validates, then runs the implementation for the features' device (CPU only for
/// now). Non-contiguous inputs are accepted.
torch::Tensor submanifold_conv3d(const torch::Tensor& features,  // [n, Cin]
                                 const KernelMap& kmap,
                                 const torch::Tensor& weight,  // [Cout, 3, 3, 3, Cin]
                                 const torch::Tensor& bias);   // [Cout] or undefined
                                                               // -> [n, Cout]

}  // namespace premamba::ops
