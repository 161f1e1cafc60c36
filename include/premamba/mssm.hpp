// The multi-scale state space model of PRE-Mamba: MultiScaleStateSpaceModelBlock (the `attn` of
// every Block, PRE_Mamba.py:86-215) and the MultiScaleStateSpaceModel inside it (`attn.mamba`,
// mssm.py:85-327).
//
// The block sees the points of a stage twice, both in the serialization order row
// k = order_index of the block:
//   * the multi sequence: all points of a batch element, i.e. all windows interleaved in the
//     serialized order, padded with zero rows at the end to the longest batch element;
//   * the single sequences: one per (batch element, window), the points of that window in the
//     serialized order, padded at the end to the largest window.
// The multi sequence drives the selective scan; the single ones give a gate (conv1d_single) and
// a local term (conv1d_single_adapt_up/down) that are brought back to multi order.
//
// Modules and parameter names mirror the official tree, so
// `load_into(block, ck, "backbone.enc.enc0.block0.attn.")` loads its 18 tensors: mamba.A_log,
// mamba.D, mamba.{norm, conv1d, conv1d_single, dt_proj, conv1d_single_adapt_up,
// conv1d_single_adapt_down}.{weight, bias} and mamba.{in_proj, x_proj, out_proj,
// in_proj_single}.weight (no biases).
//
// In inference (eval mode, no autograd, float32) the block runs the fast engine's fused MS3M
// (src/engine/mssm_fused.cpp) unless the reference engine is selected (premamba/engine.hpp);
// the module code below is the reference and the training path.
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <memory>
#include <vector>

namespace premamba {

namespace engine {
struct PreparedMssm;
}

/// The index layout of one serialization order row: how points go into the padded multi and
/// single sequences and back. Integer geometry only; depends on the order row, bt and offset, not
/// on the features, so a stage computes it once per order row and every block using that row
/// reuses it (PRE_Mamba.py:101-143 recomputes it in every block).
struct MssmSequences {
  int64_t n = 0;     // points
  int64_t B = 0;     // batch elements
  int64_t L = 0;     // multi sequence length: the largest batch element
  int64_t BT = 0;    // single sequences: B * gather_num (one per batch element and window)
  int64_t BT_L = 0;  // single sequence length: the largest window

  // As the official code names them (PRE_Mamba.py:101-143, mssm.py:235-252):
  torch::Tensor order;        // [n] int64 sp_inds: serialized position -> point
  torch::Tensor inverse;      // [n] int64 sp_inverse: point -> serialized position
  torch::Tensor multi_mask;   // [B * L] bool: real rows of the padded multi sequences
  torch::Tensor single_mask;  // [BT * BT_L] bool: real rows of the padded single sequences
  torch::Tensor sptn_inds;    // [n] int64 serialized positions grouped by window (bt), ascending
  torch::Tensor tn_inverse;   // [n] int64 argsort(sptn_inds)

  // Bounds for the fast engine: batch element b owns serialized positions
  // [batch_begin[b], batch_begin[b + 1]); window w's single sequence is
  // sptn_inds[window_begin[w] .. window_begin[w + 1]).
  std::vector<int64_t> batch_begin;   // [B + 1]
  std::vector<int64_t> window_begin;  // [BT + 1]

  // Precomposed gathers used by the forward pass:
  torch::Tensor multi_row_of_point;   // [n] int64 point -> row of the flat [B * L] multi sequence
  torch::Tensor single_row_of_point;  // [n] int64 point -> row of the flat [BT * BT_L] singles
};

/// Builds the layout of order row k. order, inverse: [n] int64 (serialized_order[k] and
/// serialized_inverse[k]); bt: [n] int64 window-major index batch * gather_num + tn, in
/// [0, B * gather_num); offset: [B] int64 cumulative point counts. Throws c10::Error when the
/// arguments disagree (sizes, a non-permutation, a batch element not contiguous in the order,
/// bt out of range).
///
/// The official code sizes the single masks with len(bincount(bt)) and reshapes with
/// B * gather_num, so it needs the last batch element to contain window gather_num - 1; here both
/// are B * gather_num, which is the same whenever the official code runs, and an empty window
/// is just an all-padding sequence.
MssmSequences mssm_sequences(const torch::Tensor& order, const torch::Tensor& inverse,
                             const torch::Tensor& bt, const torch::Tensor& offset,
                             int64_t gather_num = 5);

/// `attn.mamba`: mssm.py MultiScaleStateSpaceModel with d_state 16, d_conv 5 (PRE_Mamba.py:99),
/// expand 2, dt_rank ceil(C / 16), conv biases.
class MultiScaleStateSpaceModelImpl : public torch::nn::Module {
 public:
  explicit MultiScaleStateSpaceModelImpl(int64_t d_model, int64_t d_state = 16, int64_t d_conv = 5,
                                         int64_t expand = 2);
  /// multi_x [B, L, C] and single_x [BT, BT_L, C]: the padded sequences (padding rows 0) laid
  /// out by `seq`. Returns [B, L, C] (padded rows included; they hold garbage).
  torch::Tensor forward(const torch::Tensor& multi_x, const torch::Tensor& single_x,
                        const MssmSequences& seq);

  int64_t d_model, d_state, d_conv, d_inner, dt_rank;
  torch::nn::LayerNorm norm{nullptr};
  torch::nn::Linear in_proj{nullptr}, in_proj_single{nullptr}, x_proj{nullptr}, dt_proj{nullptr},
      out_proj{nullptr};
  torch::nn::Conv1d conv1d{nullptr}, conv1d_single{nullptr}, conv1d_single_adapt_up{nullptr},
      conv1d_single_adapt_down{nullptr};
  torch::Tensor A_log;  // [d_inner, d_state]
  torch::Tensor D;      // [d_inner]
};
TORCH_MODULE(MultiScaleStateSpaceModel);

/// `attn`: PRE_Mamba.py MultiScaleStateSpaceModelBlock. Takes x = norm1(features) in point order
/// and returns the model output in point order (the Block adds the residual).
class MultiScaleStateSpaceModelBlockImpl : public torch::nn::Module {
 public:
  MultiScaleStateSpaceModelBlockImpl(int64_t channels, int64_t gather_num = 5,
                                     int64_t order_index = 0);
  /// feat [n, C] float32 in point order; seq: the layout of this block's order row
  /// (mssm_sequences of serialized_order[order_index % 4]). Returns [n, C] in point order.
  torch::Tensor forward(const torch::Tensor& feat, const MssmSequences& seq);
  /// The same, building the layout first.
  torch::Tensor forward(const torch::Tensor& feat, const torch::Tensor& order,
                        const torch::Tensor& inverse, const torch::Tensor& bt,
                        const torch::Tensor& offset);

  int64_t channels, gather_num, order_index;
  MultiScaleStateSpaceModel mamba{nullptr};

 private:
  /// The fast engine's packed weights (premamba/engine.hpp), made on the first inference call
  /// and again when a parameter changes.
  std::shared_ptr<engine::PreparedMssm> fast_;
};
TORCH_MODULE(MultiScaleStateSpaceModelBlock);

}  // namespace premamba
