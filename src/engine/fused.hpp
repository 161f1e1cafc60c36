// The fast engine's drivers without LibTorch (mssm_fused.cpp, block_fused.cpp): weights packed
// once from named arrays (weights.hpp), and the fused forwards over raw point-major rows. The
// LibTorch modules reach them through fused_torch.hpp; the runtime calls them directly.
#pragma once

#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "engine/kernels.hpp"
#include "engine/weights.hpp"

namespace premamba::engine {

/// Identity of a module's parameters: storage and version of each (an optimiser step bumps the
/// version, a load replaces the storage), plus the kernel width the weights were packed for
/// (fused_torch.hpp's param_key fills it; the runtime's weights never change).
struct ParamKey {
  std::vector<std::pair<const void*, int64_t>> params;
  int width = 0;
  bool operator==(const ParamKey& o) const { return width == o.width && params == o.params; }
};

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

/// Packs Linear "name.weight" [out, in] as [in, outp] (transposed, zero-padded to the kernel
/// width) and "name.bias" as [outp] (zeros when the layer has none) into `s`; returns the
/// arguments with null pointers: set w and bias from the handles once the store stops growing.
DenseArgs pack_linear(PackedStore& s, const WeightSource& src, const std::string& name,
                      int64_t width, size_t* hw, size_t* hb);

struct PreparedMssm {
  ParamKey key;
  PackedStore store;
  MssmParams params;
};

/// Packs an MS3M (`attn.mamba`: names "norm.weight", "in_proj.weight", ... under `w`) and,
/// when `norm1` is given, the block's norm1 ("weight", "bias" under it: the fused block folds
/// it in) for `kt`. Throws std::invalid_argument naming a missing or mis-shaped weight.
std::shared_ptr<PreparedMssm> prepare_mssm(const WeightSource& w, const WeightSource* norm1,
                                           const KernelTable& kt);

/// The fused MS3M over the points of x [n, C] (point order, C = params.C): writes
/// MS3M(norm1(x)) (+ x when `residual`) to out [n, C]. `l` is the layout of the block's order.
void mssm_forward(const KernelTable& kt, const PreparedMssm& pm, const MssmLayout& l,
                  const float* x, bool residual, float* out);

/// STDF (B = 1): packed weights ("stem.0.weight", ..., "stem_final.1.running_var") and the
/// fused forward over feat [n, 5] in point order with the z-order serialization order [n];
/// writes out [n, C] in point order.
struct PreparedStdf {
  ParamKey key;
  PackedStore store;
  StdfParams params;
};
/// stem_final's BatchNorm1d eps (stdf.cpp, the official code's default for BatchNorm1d in
/// pointcept's embedding: 1e-3).
constexpr double kStdfBatchNormEps = 1e-3;
std::shared_ptr<PreparedStdf> prepare_stdf(const WeightSource& w, const KernelTable& kt,
                                           double bn_eps = kStdfBatchNormEps);
void stdf_forward(const KernelTable& kt, const PreparedStdf& ps, const float* feat,
                  const int64_t* order, int64_t n, float* out);

/// The whole Block in the engine: cpe (SubMConv3d, Linear, LayerNorm, residual), MS3M with
/// norm1 and the residual, MLP with norm2 and the residual.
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
/// Names under `w` as a Block's state dict: "cpe.0.weight", ..., "mlp.0.fc2.bias".
std::shared_ptr<PreparedBlock> prepare_block(const WeightSource& w, const KernelTable& kt);

/// A stage's submanifold kernel map as the block reads it (kernel_map.hpp).
struct KernelMapView {
  int64_t n = 0;
  const int32_t* nbr = nullptr;  // [n, 27] input row per tap, -1 where none
  int64_t pairs = 0;             // valid (row, tap) pairs (the FLOP count)
};

/// The block's output for features feat [n, C] and sparse-conv input sparse [n, C] into
/// out [n, C] (distinct from both).
void block_forward(const KernelTable& kt, const PreparedBlock& pb, const float* feat,
                   const float* sparse, const KernelMapView& kmap, const MssmLayout& l, float* out);

}  // namespace premamba::engine
