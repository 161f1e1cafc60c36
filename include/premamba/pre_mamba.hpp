// The PRE-Mamba network (configs/event_rain/PRE_Mamba.py of the official code) as LibTorch
// modules whose names mirror the official module tree, so that a checkpoint's state-dict keys
// map 1:1 onto registered parameters (`load_into(model, checkpoint)`).
//
//   backbone.embedding            STDF                                    (stage 0, C = 16)
//   backbone.enc.enc0.block{0,1}  Block (cpe, norm1, attn, norm2, mlp)    (stage 0, C = 16)
//   backbone.enc.enc1.down        SerializedPooling 16 -> 32              (stage 1)
//   backbone.enc.enc1.block{0..3} Block                                   (stage 1, C = 32)
//   backbone.dec.dec0.up          SerializedUnpooling 32 -> 16            (stage 0)
//   backbone.dec.dec0.block{0,1}  Block                                   (stage 0, C = 16)
//   seg_head.0                    Linear 16 -> 2 (class 1 = rain)
#pragma once

#include <torch/torch.h>

#include <functional>
#include <memory>
#include <optional>
#include <random>
#include <vector>

#include "premamba/cloud.hpp"
#include "premamba/geometry.hpp"
#include "premamba/kernel_map.hpp"
#include "premamba/mssm.hpp"
#include "premamba/profile.hpp"  // StageProfile  // OrderPermutation
#include "premamba/stdf.hpp"

namespace premamba {

namespace engine {
struct PreparedBlock;
}

/// The points of one stage (the official `Point`): per-point tensors plus the stage caches that
/// every block of the stage reuses (serialization, kernel map).
struct PointState {
  torch::Tensor feat;         // [n, C] float32
  torch::Tensor sparse_feat;  // [n, C] what the next block's sparse conv reads (sparse_conv_feat)
  torch::Tensor coord;        // [n, 3] float32 (x, y, t_norm)
  torch::Tensor grid_coord;   // [n, 3] int64
  torch::Tensor batch;        // [n] int64
  torch::Tensor tn;           // [n] int64
  torch::Tensor bt;           // [n] int64 window-major index
  torch::Tensor offset;       // [B] int64 cumulative points per sample
  Serialization serial;       // [4, n] codes / orders / inverses
  std::shared_ptr<KernelMap> kmap;  // built on first use by the stage's first block
  const KernelMap& kernel_map();
  /// The MS3M sequence layout of order row k, built on first use and shared by every block of
  /// the stage that reads row k (enc0 and dec0 share stage 0's).
  std::vector<std::shared_ptr<MssmSequences>> mssm;  // [rows], null until built
  const MssmSequences& mssm_layout(int64_t k, int64_t gather_num);
};

/// spconv SubMConv3d(C, C, 3, bias) with KRSC weights [C, 3, 3, 3, C].
class SubMConv3dImpl : public torch::nn::Module {
 public:
  SubMConv3dImpl(int64_t in, int64_t out);
  /// Forward only (no graph), for callers that hold the map by reference.
  torch::Tensor forward(const torch::Tensor& x, const KernelMap& kmap);
  /// With autograd (ops::submanifold_conv3d_autograd): the graph keeps `kmap` alive.
  torch::Tensor forward(const torch::Tensor& x, std::shared_ptr<const KernelMap> kmap);
  torch::Tensor weight, bias;
};
TORCH_MODULE(SubMConv3d);

/// Block (PRE_Mamba.py:242-307): cpe -> residual, norm1 -> MS3M -> residual, norm2 -> MLP ->
/// residual.
class BlockImpl : public torch::nn::Module {
 public:
  BlockImpl(int64_t channels, int64_t order_index, int64_t gather_num = 5);
  void forward(PointState& p);

  int64_t order_index;
  /// DropPath rate of the attn and mlp branches in training mode (timm DropPath on the [n, C]
  /// features, so one draw per point: PRE_Mamba.py:288-304); set_drop_path sets the official
  /// linear rule.
  double drop_path = 0.0;
  // cpe = Sequential(SubMConv3d, Linear, LayerNorm) in the official code.
  SubMConv3d cpe_conv{nullptr};
  torch::nn::Linear cpe_linear{nullptr};
  torch::nn::LayerNorm cpe_norm{nullptr};
  torch::nn::Sequential norm1{nullptr}, norm2{nullptr};
  MultiScaleStateSpaceModelBlock attn{nullptr};
  torch::nn::Linear fc1{nullptr}, fc2{nullptr};

 private:
  /// The fast engine's packed weights (premamba/engine.hpp): in inference the whole block runs
  /// fused (src/engine/block_fused.cpp); made on first use and again when a parameter changes.
  std::shared_ptr<engine::PreparedBlock> fast_;
};
TORCH_MODULE(Block);

class SerializedPoolingImpl : public torch::nn::Module {
 public:
  SerializedPoolingImpl(int64_t in, int64_t out);
  /// Returns the pooled points; `cluster` gets the point -> cluster map (pooling_inverse).
  PointState forward(const PointState& p, OrderPermutation& perm, torch::Tensor& cluster);
  torch::nn::Linear proj{nullptr};
  torch::nn::Sequential norm{nullptr};  // BatchNorm1d(out, eps 1e-3)
  std::vector<int64_t> perm_used;       // the order permutation of the last forward pass
};
TORCH_MODULE(SerializedPooling);

class SerializedUnpoolingImpl : public torch::nn::Module {
 public:
  SerializedUnpoolingImpl(int64_t in, int64_t skip, int64_t out);
  /// feat = skip' + up'[cluster]; sparse_feat = skip' only (the official code does not refresh
  /// sparse_conv_feat after the sum).
  void forward(PointState& parent, const PointState& pooled, const torch::Tensor& cluster);
  torch::nn::Sequential proj{nullptr}, proj_skip{nullptr};
};
TORCH_MODULE(SerializedUnpooling);

/// Every intermediate a caller may want to see (tests, debugging); filled when passed.
struct ForwardTrace {
  torch::Tensor stdf_out, enc0_out, pooled_feat, enc1_out, unpool_feat, unpool_sparse, dec0_out;
  std::vector<torch::Tensor> block_out;  // in execution order: enc0 x2, enc1 x4, dec0 x2
  std::vector<int64_t> order_perm;
  PointState stage1;
  torch::Tensor pooling_inverse;
};

class PreMambaImpl : public torch::nn::Module {
 public:
  PreMambaImpl();
  /// Logits [n, 2] for points with feat [n, 5] (x, y, t_norm, p, tn), grid_coord [n, 3],
  /// tn [n], offset [B].
  torch::Tensor forward(const torch::Tensor& feat, const torch::Tensor& grid_coord,
                        const torch::Tensor& tn, const torch::Tensor& offset,
                        OrderPermutation& perm, ForwardTrace* trace = nullptr);

  StdfEmbedding embedding{nullptr};
  std::vector<Block> enc0, enc1, dec0;
  SerializedPooling down{nullptr};
  SerializedUnpooling up{nullptr};
  torch::nn::Linear seg_head{nullptr};
};
TORCH_MODULE(PreMamba);

}  // namespace premamba
