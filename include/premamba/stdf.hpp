// STDF embedding (PRE_Mamba.py:487-575): 1-D convolutions along the z-order sequence of every
// sample, mixing the (x, y, t, p) stream with the window index tn and the time t.
#pragma once

#include <torch/torch.h>

#include <memory>

namespace premamba {

namespace engine {
struct PreparedStdf;
}

/// Submodules named as the official module tree (backbone.embedding.*), so that checkpoint keys
/// map 1:1: stem.0 [C,4,3], tn_stem1.0 [1,1,3], tn_stem2.0 [C,1,3], t_stem.0 [1,1,3],
/// stem_final.0 [C,C,3] + stem_final.1 BatchNorm1d(C, eps 1e-3). No biases.
class StdfEmbeddingImpl : public torch::nn::Module {
 public:
  explicit StdfEmbeddingImpl(int64_t channels = 16);
  /// Dropout after stem_final in training mode (PRE_Mamba.py:513, 567: nn.Dropout(0.3)).
  double dropout = 0.3;
  /// feat [n, 5] (x, y, t_norm, p, tn) in point order; order [n] the z-order serialization
  /// (row 0) of the points; offset [B] cumulative points per sample. Returns [n, C] in point order.
  torch::Tensor forward(const torch::Tensor& feat, const torch::Tensor& order,
                        const torch::Tensor& offset);

  torch::nn::Sequential stem{nullptr}, tn_stem1{nullptr}, tn_stem2{nullptr}, t_stem{nullptr},
      stem_final{nullptr};

 private:
  /// The fast engine's packed weights (premamba/engine.hpp; one sample, B = 1, runs fused).
  std::shared_ptr<engine::PreparedStdf> fast_;
};
TORCH_MODULE(StdfEmbedding);

/// Rows of a point-order tensor [n, C] laid out as [B, C, L] sequences in `order`, each sample
/// padded with zeros at its end to the longest one (L), as the official code pads a batch.
/// Returns the padded tensor and, for every point, its flat position b * L + j.
std::pair<torch::Tensor, torch::Tensor> pad_sequences(const torch::Tensor& rows,
                                                      const torch::Tensor& order,
                                                      const torch::Tensor& offset);

}  // namespace premamba
