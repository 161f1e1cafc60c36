// The LibTorch modules' way into the fast engine (fused.hpp): their parameters as named
// weights, the packed weights cached per module (packed again when a parameter changes: the
// cache key holds every parameter's storage and version counter), and the fused forwards on
// tensors.
#pragma once

#include <torch/torch.h>

#include <map>
#include <memory>
#include <string>

#include "engine/fused.hpp"
#include "premamba/engine.hpp"
#include "premamba/kernel_map.hpp"
#include "premamba/mssm.hpp"
#include "premamba/stdf.hpp"

namespace premamba {
class BlockImpl;

/// True when a module in this state may take the fast path for input x: the fast engine is
/// selected, the module is in eval mode, autograd is off and x is a float32 CPU tensor.
bool fast_path_applies(const torch::nn::Module& m, const torch::Tensor& x);

/// True when the Block's parts that have a fused training pass (ops/mssm_train.hpp,
/// ops/mlp_train.hpp) take it for input x: the fast engine is selected, autograd records, and x
/// is a float32 or float64 CPU tensor (float64: the gradient checks).
bool fused_training_applies(const torch::Tensor& x);
}  // namespace premamba

namespace premamba::engine {

ParamKey param_key(const torch::nn::Module& m, int width);

/// A module's parameters and buffers (recursively, by their state-dict names) as float32
/// contiguous copies.
class ModuleWeights final : public WeightSource {
 public:
  explicit ModuleWeights(const torch::nn::Module& m);
  WeightView find(const std::string& name) const override;

 private:
  std::map<std::string, torch::Tensor> tensors_;
};

std::shared_ptr<PreparedMssm> prepare_mssm(const MultiScaleStateSpaceModelImpl& m,
                                           const torch::nn::LayerNormImpl* norm1,
                                           const KernelTable& kt);
std::shared_ptr<PreparedStdf> prepare_stdf(const StdfEmbeddingImpl& m, const KernelTable& kt);
std::shared_ptr<PreparedBlock> prepare_block(const BlockImpl& b, const KernelTable& kt);

/// The kernels' view of an MS3M layout (its tensors stay owned by `seq`).
MssmLayout layout_of(const MssmSequences& seq);

/// The fused forwards on tensors: x [n, C] -> [n, C]; feat [n, 5], order [n] -> [n, C];
/// the block's feat, sparse_feat [n, C] -> [n, C].
torch::Tensor mssm_forward(const KernelTable& kt, const PreparedMssm& pm, const MssmSequences& seq,
                           const torch::Tensor& x, bool residual);
torch::Tensor stdf_forward(const KernelTable& kt, const PreparedStdf& ps, const torch::Tensor& feat,
                           const torch::Tensor& order);
torch::Tensor block_forward(const KernelTable& kt, const PreparedBlock& pb,
                            const torch::Tensor& feat, const torch::Tensor& sparse_feat,
                            const KernelMap& kmap, const MssmSequences& seq);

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

}  // namespace premamba::engine
