#include "premamba/stdf.hpp"

#include "engine/fused_torch.hpp"
#include "model/counted.hpp"

namespace premamba {

namespace {
torch::nn::Conv1d conv(int64_t in, int64_t out) {
  return torch::nn::Conv1d(torch::nn::Conv1dOptions(in, out, 3).padding(1).bias(false));
}
}  // namespace

StdfEmbeddingImpl::StdfEmbeddingImpl(int64_t c) {
  stem = register_module("stem", torch::nn::Sequential(conv(4, c)));
  tn_stem1 = register_module("tn_stem1", torch::nn::Sequential(conv(1, 1)));
  tn_stem2 = register_module("tn_stem2", torch::nn::Sequential(conv(1, c)));
  t_stem = register_module("t_stem", torch::nn::Sequential(conv(1, 1)));
  stem_final = register_module(
      "stem_final",
      torch::nn::Sequential(conv(c, c),
                            torch::nn::BatchNorm1d(torch::nn::BatchNorm1dOptions(c).eps(1e-3))));
}

std::pair<torch::Tensor, torch::Tensor> pad_sequences(const torch::Tensor& rows,
                                                      const torch::Tensor& order,
                                                      const torch::Tensor& offset) {
  // order holds point indices sorted by (batch, code): sample b occupies positions
  // [offset[b-1], offset[b]) of it.
  const int64_t n = rows.size(0), B = offset.size(0);
  const torch::Tensor off = offset.to(torch::kInt64).cpu();
  const int64_t* po = off.data_ptr<int64_t>();
  int64_t L = 0;
  for (int64_t b = 0; b < B; ++b) L = std::max(L, po[b] - (b ? po[b - 1] : 0));
  // Flat position of the j-th point of sample b in the [B, L] grid.
  torch::Tensor flat_of_pos = torch::empty({n}, torch::kInt64);  // [n] by serialized position
  int64_t* pf = flat_of_pos.data_ptr<int64_t>();
  for (int64_t b = 0; b < B; ++b)
    for (int64_t j = b ? po[b - 1] : 0; j < po[b]; ++j) pf[j] = b * L + (j - (b ? po[b - 1] : 0));
  torch::Tensor pos_of_point = torch::empty({n}, torch::kInt64);
  pos_of_point.index_put_({order}, flat_of_pos);  // [n] point -> flat position
  torch::Tensor padded = torch::zeros({B * L, rows.size(1)}, rows.options());
  padded.index_copy_(0, pos_of_point, rows);
  return {padded.view({B, L, rows.size(1)}).transpose(1, 2).contiguous(),
          pos_of_point};  // [B, C, L]
}

torch::Tensor StdfEmbeddingImpl::forward(const torch::Tensor& feat, const torch::Tensor& order,
                                         const torch::Tensor& offset) {
  namespace F = torch::nn::functional;
  TORCH_CHECK(feat.dim() == 2 && feat.size(1) == 5, "STDF expects feat [n, 5], got ", feat.sizes());
  if (offset.size(0) == 1 && fast_path_applies(*this, feat)) {
    // One sample (the test protocol's case): the fused engine. Batches keep the reference, whose
    // zero padding between samples is part of the official semantics (golden/README.md).
    const engine::KernelTable& kt = engine::kernels();
    const auto& ps =
        engine::prepared_for(fast_, *this, kt, [&] { return engine::prepare_stdf(*this, kt); });
    return engine::stdf_forward(kt, ps, feat, order);
  }
  // Sequences [B, 5, L]: channels x, y, t_norm, p, tn.
  auto [seq, pos] = pad_sequences(feat, order, offset);
  const torch::Tensor xytp = seq.slice(1, 0, 4);  // [B, 4, L]
  const torch::Tensor t = seq.slice(1, 2, 3);     // [B, 1, L]
  // tn + 1 where there are points; padding stays 0 (get_tn_sparse_feat adds 1 before padding).
  const torch::Tensor valid = torch::zeros({seq.size(0) * seq.size(2)}, feat.options())
                                  .index_fill_(0, pos, 1.0)
                                  .view({seq.size(0), 1, seq.size(2)});
  const torch::Tensor tn1 = (seq.slice(1, 4, 5) + 1) * valid;  // [B, 1, L]
  // Every Sequential here starts with its Conv1d (stem_final adds a BatchNorm).
  const auto conv = [](torch::nn::Sequential m, const torch::Tensor& x) {
    const auto& c = *m->ptr<torch::nn::Conv1dImpl>(0);
    counted::count(c, x);
    counted::native_convolutions_if_differentiated(c, x);
    return counted::gelu(m->forward(x));
  };
  const torch::Tensor s = conv(stem, xytp);     // [B, C, L]
  const torch::Tensor a = conv(tn_stem1, tn1);  // [B, 1, L]
  const torch::Tensor b = conv(tn_stem2, tn1);  // [B, C, L]
  const torch::Tensor c = conv(t_stem, t);      // [B, 1, L]
  flops::elementwise(double(s.numel()), 5);     // s + b + s * a + s * c
  const torch::Tensor f = s + b + s * a + s * c;
  flops::batch_norm(double(f.numel()));
  const torch::Tensor out =
      torch::dropout(conv(stem_final, f), dropout, is_training());  // [B, C, L]
  // Back to point order.
  const int64_t C = out.size(1);
  return out.transpose(1, 2).reshape({-1, C}).index_select(0, pos);  // [n, C]
}

}  // namespace premamba
