// Internal interface of the fused MS3M for training (premamba/ops/mssm_train.hpp): the weights
// laid out for the point-major kernels, the activations the forward saves, and the two passes
// (mssm_train_cpu.cpp). The autograd node (mssm_train_autograd.cpp) owns one Weights and one
// Saved per call.
#pragma once

#include <torch/torch.h>

#include <vector>

#include "premamba/mssm.hpp"

namespace premamba::ops::mssm_train {

constexpr int64_t kTaps = 5;  // d_conv of every MS3M convolution, 'same' padding 2

/// The 18 parameters in the scalar type of the pass, in the layouts the kernels read.
struct Weights {
  int64_t C = 0, Di = 0, N = 0, R = 0;
  torch::Tensor ln_w, ln_b;          // [C] mamba.norm
  torch::Tensor w_all;               // [3Di, C] in_proj (x | z) and in_proj_single (lx) rows
  torch::Tensor conv_t, conv_b;      // [K, Di], [Di] conv1d (depthwise), taps major
  torch::Tensor single_t, single_b;  // [K, Di], [Di] conv1d_single
  torch::Tensor up_t, up_b;          // [2, K, Di], [2, Di] adapt_up: output 2g + e reads g
  torch::Tensor down_t, down_b;      // [2, K, Di], [Di]    adapt_down: output g reads 2g + e
  torch::Tensor xproj;               // [R + 2N, Di]
  torch::Tensor dt_w, dt_b;          // [Di, R], [Di]
  torch::Tensor A, D;                // [Di, N] -exp(A_log), [Di]
  torch::Tensor A_t;                 // [N, Di] A transposed (the engine's scan kernel)
  torch::Tensor out_w;               // [C, Di]
  torch::Tensor pad_x, pad_lx;       // [Di] x and lx of a padded row: W_x beta, W_single beta
};

/// What the forward keeps for the backward (by serialized position unless said).
struct Saved {
  torch::Tensor order;               // [n] int64 position -> point
  torch::Tensor xhat, rstd;          // [n, C], [n] the LayerNorm's normalised rows, 1 / sigma
  torch::Tensor P;                   // [n, 3Di] x | z | lx
  torch::Tensor mc, sfpre;           // [n, Di] conv1d(x), conv1d_single(x) before SiLU
  torch::Tensor uppre, upa;          // [up rows, 2, Di] adapt_up before / after SiLU (window
                                     // rows + halo)
  torch::Tensor u, xdbl, delta, yl;  // [n, Di], [n, R + 2N], [n, Di] dt_proj(x_dbl[:R]) (no
                                     // bias), [n, Di] y * SiLU(z) + lf
  torch::Tensor ckpt;                // [chunks, N, Di] the scan's states before every
                                     // engine::kScanChunk-th step (float32 fast path only)
  std::vector<int64_t> ckpt_begin;   // [B + 1] first chunk of each batch element
};

/// Casts and lays out the parameters (mssm_fused_parameters order) in `dtype`.
Weights prepare_weights(const std::vector<torch::Tensor>& params, c10::ScalarType dtype);
/// out [n, C] in point order for a = norm1(features) [n, C] in point order.
torch::Tensor forward(const Weights& w, const MssmSequences& seq, const torch::Tensor& a,
                      Saved& saved);
/// [d a, then the 18 parameter gradients] of sum(out * dout), in the weights' dtype.
std::vector<torch::Tensor> backward(const Weights& w, const MssmSequences& seq, const Saved& saved,
                                    const torch::Tensor& dout);

}  // namespace premamba::ops::mssm_train
