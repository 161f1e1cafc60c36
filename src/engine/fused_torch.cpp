// The LibTorch side of the fast engine (fused_torch.hpp): module parameters as named weights,
// tensors in and out of the pointer-level forwards of fused.hpp.
#include "engine/fused_torch.hpp"

#include "premamba/pre_mamba.hpp"

namespace premamba {

bool fast_path_applies(const torch::nn::Module& m, const torch::Tensor& x) {
  return inference_engine() == InferenceEngine::fast && !m.is_training() &&
         !torch::GradMode::is_enabled() && x.defined() && x.scalar_type() == torch::kFloat32 &&
         x.device().is_cpu();
}

bool fused_training_applies(const torch::Tensor& x) {
  return inference_engine() == InferenceEngine::fast && torch::GradMode::is_enabled() &&
         x.defined() && x.device().is_cpu() &&
         (x.scalar_type() == torch::kFloat32 || x.scalar_type() == torch::kFloat64);
}

}  // namespace premamba

namespace premamba::engine {

ParamKey param_key(const torch::nn::Module& m, int width) {
  ParamKey k;
  k.width = width;
  for (const auto& p : m.parameters(/*recurse=*/true))
    k.params.emplace_back(p.data_ptr(), int64_t(p._version()));
  for (const auto& b : m.buffers(/*recurse=*/true))
    k.params.emplace_back(b.data_ptr(), int64_t(b._version()));
  return k;
}

ModuleWeights::ModuleWeights(const torch::nn::Module& m) {
  for (const auto& p : m.named_parameters(/*recurse=*/true))
    tensors_[p.key()] = p.value().detach().to(torch::kFloat32).contiguous();
  for (const auto& b : m.named_buffers(/*recurse=*/true))
    if (b.value().is_floating_point())
      tensors_[b.key()] = b.value().detach().to(torch::kFloat32).contiguous();
}

WeightView ModuleWeights::find(const std::string& name) const {
  const auto it = tensors_.find(name);
  if (it == tensors_.end()) return {};
  return WeightView{it->second.data_ptr<float>(), it->second.sizes().vec()};
}

std::shared_ptr<PreparedMssm> prepare_mssm(const MultiScaleStateSpaceModelImpl& m,
                                           const torch::nn::LayerNormImpl* norm1,
                                           const KernelTable& kt) {
  TORCH_CHECK(m.d_conv == MssmParams::K, "fused MS3M: d_conv must be ", MssmParams::K, ", got ",
              m.d_conv);
  const ModuleWeights w(m);
  if (!norm1) return prepare_mssm(w, nullptr, kt);
  const ModuleWeights n1(*norm1);
  return prepare_mssm(w, &n1, kt);
}

std::shared_ptr<PreparedStdf> prepare_stdf(const StdfEmbeddingImpl& m, const KernelTable& kt) {
  const auto& bn = *m.stem_final->ptr(1)->as<torch::nn::BatchNorm1dImpl>();
  return prepare_stdf(ModuleWeights(m), kt, bn.options.eps());
}

std::shared_ptr<PreparedBlock> prepare_block(const BlockImpl& b, const KernelTable& kt) {
  TORCH_CHECK(b.attn->mamba->d_conv == MssmParams::K, "fused Block: d_conv must be ",
              MssmParams::K);
  return prepare_block(ModuleWeights(b), kt);
}

MssmLayout layout_of(const MssmSequences& seq) {
  TORCH_CHECK(int64_t(seq.batch_begin.size()) == seq.B + 1 &&
                  int64_t(seq.window_begin.size()) == seq.BT + 1,
              "fused MS3M: the layout has no batch / window bounds");
  return MssmLayout{seq.n,
                    seq.B,
                    seq.L,
                    seq.BT,
                    seq.BT_L,
                    seq.order.data_ptr<int64_t>(),
                    seq.batch_begin.data(),
                    seq.sptn_inds.data_ptr<int64_t>(),
                    seq.window_begin.data()};
}

torch::Tensor mssm_forward(const KernelTable& kt, const PreparedMssm& pm, const MssmSequences& seq,
                           const torch::Tensor& x_in, bool residual) {
  const int64_t n = seq.n, C = pm.params.C;
  TORCH_CHECK(x_in.dim() == 2 && x_in.size(0) == n && x_in.size(1) == C,
              "fused MS3M: x must be [n, C] = [", n, ", ", C, "], got ", x_in.sizes());
  const torch::Tensor x = x_in.contiguous();
  torch::Tensor out = torch::empty({n, C}, torch::kFloat32);  // [n, C]
  if (n == 0) return out;
  mssm_forward(kt, pm, layout_of(seq), x.data_ptr<float>(), residual, out.data_ptr<float>());
  return out;
}

torch::Tensor stdf_forward(const KernelTable& kt, const PreparedStdf& ps,
                           const torch::Tensor& feat_in, const torch::Tensor& order_in) {
  const int64_t n = feat_in.size(0), C = ps.params.C;
  TORCH_CHECK(feat_in.dim() == 2 && feat_in.size(1) == 5 && order_in.numel() == n,
              "fused STDF: feat must be [n, 5] and order [n], got ", feat_in.sizes(), " and ",
              order_in.sizes());
  const torch::Tensor feat = feat_in.to(torch::kFloat32).contiguous();
  const torch::Tensor order = order_in.to(torch::kInt64).contiguous();
  torch::Tensor out = torch::empty({n, C}, torch::kFloat32);  // [n, C]
  stdf_forward(kt, ps, feat.data_ptr<float>(), order.data_ptr<int64_t>(), n, out.data_ptr<float>());
  return out;
}

torch::Tensor block_forward(const KernelTable& kt, const PreparedBlock& pb,
                            const torch::Tensor& feat_in, const torch::Tensor& sparse_in,
                            const KernelMap& kmap, const MssmSequences& seq) {
  const int64_t n = feat_in.size(0), C = pb.C;
  TORCH_CHECK(feat_in.dim() == 2 && feat_in.size(1) == C && sparse_in.sizes() == feat_in.sizes(),
              "fused Block: feat and sparse_feat must be [n, ", C, "], got ", feat_in.sizes(),
              " and ", sparse_in.sizes());
  TORCH_CHECK(kmap.size() == n && seq.n == n, "fused Block: ", n, " points but the kernel map has ",
              kmap.size(), " and the layout ", seq.n);
  const torch::Tensor feat = feat_in.contiguous(), sparse = sparse_in.contiguous();
  torch::Tensor out = torch::empty({n, C}, torch::kFloat32);  // [n, C]
  if (n == 0) return out;
  const KernelMapView kv{n, kmap.neighbours().data_ptr<int32_t>(), kmap.pair_count()};
  block_forward(kt, pb, feat.data_ptr<float>(), sparse.data_ptr<float>(), kv, layout_of(seq),
                out.data_ptr<float>());
  return out;
}

}  // namespace premamba::engine
