// Internal interface of the fast engine's drivers (mssm_fused.cpp, block_fused.cpp): weights
// prepared once per module (and again when a parameter changes: the cache key holds every
// parameter's storage and version counter), and the fused forwards the modules call.
#pragma once

#include <torch/torch.h>

#include <memory>
#include <utility>
#include <vector>

#include "engine/kernels.hpp"
#include "premamba/engine.hpp"
#include "premamba/kernel_map.hpp"
#include "premamba/mssm.hpp"
#include "premamba/stdf.hpp"

namespace premamba {
class BlockImpl;
}

namespace premamba::engine {

/// Identity of a module's parameters: storage and version of each (an optimiser step bumps the
/// version, a load replaces the storage), plus the kernel width the weights were packed for.
struct ParamKey {
  std::vector<std::pair<const void*, int64_t>> params;
  int width = 0;
  bool operator==(const ParamKey& o) const { return width == o.width && params == o.params; }
};
ParamKey param_key(const torch::nn::Module& m, int width);

/// Owning store of packed weights: float arrays laid out once, pointers fixed afterwards.
class PackedStore {
 public:
  /// Reserves `n` zeroed floats; returns its handle (an offset, valid across later reserves).
  size_t reserve(size_t n);
  float* at(size_t handle) { return data_.data() + handle; }
  const float* at(size_t handle) const { return data_.data() + handle; }

 private:
  std::vector<float> data_;
};

struct PreparedMssm {
  ParamKey key;
  PackedStore store;
  MssmParams params;
};

/// Packs `m` (and the block's norm1 when given: the fused block folds it in) for `kt`.
std::shared_ptr<PreparedMssm> prepare_mssm(const MultiScaleStateSpaceModelImpl& m,
                                           const torch::nn::LayerNormImpl* norm1,
                                           const KernelTable& kt);

/// The fused MS3M over the points of x [n, C] (point order): returns MS3M(norm1(x)) (+ x when
/// `residual`), [n, C]. `seq` is the layout of the block's order row.
torch::Tensor mssm_forward(const KernelTable& kt, const PreparedMssm& pm, const MssmSequences& seq,
                           const torch::Tensor& x, bool residual);

/// STDF (B = 1): packed weights and the fused forward over feat [n, 5] in point order with the
/// z-order serialization `order` [n]; returns [n, C] in point order.
struct PreparedStdf {
  ParamKey key;
  PackedStore store;
  StdfParams params;
};
std::shared_ptr<PreparedStdf> prepare_stdf(const StdfEmbeddingImpl& m, const KernelTable& kt);
torch::Tensor stdf_forward(const KernelTable& kt, const PreparedStdf& ps, const torch::Tensor& feat,
                           const torch::Tensor& order);

/// The packed weights of module `m` for `kt`, kept in `slot`: packed again by `make()` when the
/// slot is empty or any parameter of `m` changed since (the key is computed once per call).
/// What every module's fast path goes through.
template <class Prepared, class Make>
const Prepared& prepared_for(std::shared_ptr<Prepared>& slot, const torch::nn::Module& m,
                             const KernelTable& kt, Make make) {
  ParamKey key = param_key(m, kt.width);
  if (!slot || !(slot->key == key)) {
    slot = make();
    slot->key = std::move(key);
  }
  return *slot;
}

/// The whole Block in the engine: cpe (SubMConv3d, Linear, LayerNorm, residual), MS3M with
/// norm1 and the residual, MLP with norm2 and the residual. Writes p.feat and p.sparse_feat.
/// `kmap` is the stage's kernel map and `seq` the block's layout.
struct PreparedBlock {
  ParamKey key;
  PackedStore store;
  int64_t C = 0, Cp = 0, H = 0, Hp = 0;
  const float* conv_w = nullptr;  // [27, C, Cp] SubMConv3d taps (KRSC -> tap-major, Cout last)
  const float* conv_b = nullptr;  // [Cp]
  DenseArgs cpe_lin{}, fc1{}, fc2{};
  const float *cpe_ln_w = nullptr, *cpe_ln_b = nullptr, *norm2_w = nullptr, *norm2_b = nullptr;
  std::shared_ptr<PreparedMssm> mssm;  // with norm1 folded in
};
std::shared_ptr<PreparedBlock> prepare_block(const BlockImpl& b, const KernelTable& kt);
/// Returns the block's output [n, C] for features `feat` and sparse-conv input `sparse_feat`.
torch::Tensor block_forward(const KernelTable& kt, const PreparedBlock& pb,
                            const torch::Tensor& feat, const torch::Tensor& sparse_feat,
                            const KernelMap& kmap, const MssmSequences& seq);

}  // namespace premamba::engine
