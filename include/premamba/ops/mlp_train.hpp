// The MLP branch of a Block with its residual (PRE_Mamba.py:242-307: x + DropPath(fc2(GELU(
// fc1(norm2(x)))))) fused for training: one autograd node instead of the ~8 of the modules, the
// GELU through the engine's vector kernel, GEMMs through LibTorch (issue 32).
//
// Saved: the LayerNorm's xhat and 1/sigma, fc1's output h1 and GELU(h1). Recomputed in the
// backward: LN's output, GELU'(h1) = Phi(h1) + h1 phi(h1) with Phi(h1) = GELU(h1) / h1.
#pragma once

#include <torch/torch.h>

namespace premamba::ops {

/// out = x + keep[:, None] * fc2(GELU(fc1(norm(x)))) for x [n, C] float32 or float64; keep [n]
/// the DropPath row scales (mask / (1 - p)), or undefined for none. Gradients to x and the six
/// parameters (not keep).
torch::Tensor mlp_block_fused(const torch::Tensor& x, const torch::nn::LayerNormImpl& norm,
                              const torch::nn::LinearImpl& fc1, const torch::nn::LinearImpl& fc2,
                              const torch::Tensor& keep);

}  // namespace premamba::ops
