// The MS3M of a Block (`attn`: MultiScaleStateSpaceModelBlock and its `mamba`) fused for
// training: one forward over the points in serialized order that saves what the backward needs,
// and one backward that runs the same phases in reverse (issue 32; the semantics are the
// reference modules' in mssm.cpp, PRE_Mamba.py:86-215 and mssm.py:255-327).
//
// Point-major throughout ([n, channels] by serialized position), the padded rows of the multi and
// single sequences never materialised: a padded row holds LN(0) = beta, so its x and lx are the
// constants pad_x = W_x beta and pad_lx = W_single beta, and only the convolutions next to a
// sequence's end read them (the engine's argument, src/engine/mssm_fused.cpp). The backward
// gathers their gradients into d pad_x and d pad_lx and hands them to W_x, W_single and beta.
//
// Phases, forward (backward in reverse):
//   1. project  a[order] -> LN -> P = h [W_x | W_z | W_single]^T (x | z | lx)      one GEMM
//   2. multi    mc = conv1d(x) along each batch element (pad_x after its end)
//   3. single   per window: sf = SiLU(conv1d_single(x)); up = SiLU(adapt_up(lx)) on the window's
//               rows and its 2-row halo; lf = adapt_down(up)
//   4. gate     u = SiLU(sigmoid(mc) sf + mc); x_dbl = u W_xproj^T; delta = x_dbl[:R] W_dt^T
//   5. scan     the selective scan over each batch element's sequence: float32 forward the
//               engine's mssm_scan over the point-major rows, backward selective_scan_bwd_cpu on
//               channel-major copies; float64 selective_scan_ref / _bwd_ref
//   6. output   out[order[j]] = (y + lf) W_out^T
// Saved (per sample and block): xhat and rstd of the LN, P, mc, the pre-activations of
// conv1d_single and adapt_up and SiLU(up), u, x_dbl, delta and y + lf. Recomputed in the
// backward (cheaper than storing): h = xhat gamma + beta, the sigmoids of mc, sf, v and up, the
// scan's channel-major inputs.
//
// Reductions over points (weight gradients) run over tiles whose bounds do not depend on the
// thread count and are summed in tile order, GEMMs are LibTorch's: the same inputs and thread
// count give the same bits.
#pragma once

#include <torch/torch.h>

#include <memory>

#include "premamba/mssm.hpp"

namespace premamba::ops {

/// MultiScaleStateSpaceModelBlock's forward (mamba of `m`) with the fused backward as one
/// autograd node: a = norm1(features) [n, C] in point order, float32 or float64 (the module's
/// parameters are read in a's dtype; their gradients come back in their own). Returns [n, C]
/// in point order. `seq` is the layout of the block's order row (kept alive by the graph).
torch::Tensor mssm_block_fused(MultiScaleStateSpaceModelImpl& m, const torch::Tensor& a,
                               std::shared_ptr<const MssmSequences> seq);

/// The fused forward and backward without autograd (tests, benchmarks): `grads` receives the
/// gradients of sum(out * dout) with respect to a (first) and the 18 parameters of `m` in the
/// order of mssm_fused_parameters().
torch::Tensor mssm_fused_forward_backward(const MultiScaleStateSpaceModelImpl& m,
                                          const torch::Tensor& a, const MssmSequences& seq,
                                          const torch::Tensor& dout,
                                          std::vector<torch::Tensor>* grads);

/// The 18 parameters of `m` in the fused op's order: norm.{weight, bias}, in_proj.weight,
/// in_proj_single.weight, conv1d.{weight, bias}, conv1d_single.{weight, bias},
/// conv1d_single_adapt_up.{weight, bias}, conv1d_single_adapt_down.{weight, bias},
/// x_proj.weight, dt_proj.{weight, bias}, A_log, D, out_proj.weight.
std::vector<torch::Tensor> mssm_fused_parameters(const MultiScaleStateSpaceModelImpl& m);

}  // namespace premamba::ops
