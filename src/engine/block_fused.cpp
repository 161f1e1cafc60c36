// The fused Block forward (engine/fused.hpp): cpe -> residual, norm1 -> MS3M -> residual,
// norm2 -> MLP -> residual (PRE_Mamba.py:242-307), each part one pass over row tiles.
#include <ATen/Parallel.h>

#include <cmath>

#include "engine/fused.hpp"
#include "premamba/flops.hpp"
#include "premamba/pre_mamba.hpp"
#include "premamba/profile.hpp"

namespace premamba::engine {

namespace {

torch::Tensor host(const torch::Tensor& t) {
  return t.detach().to(torch::kFloat32).contiguous();
}

/// Linear weight [out, in] -> [in, outp] (transposed, zero-padded) and bias [outp].
DenseArgs pack_linear(PackedStore& s, const torch::nn::LinearImpl& lin, int64_t width, size_t* hw,
                      size_t* hb) {
  const torch::Tensor w = host(lin.weight);
  const int64_t out = w.size(0), in = w.size(1), outp = round_up(out, width);
  *hw = s.reserve(size_t(in * outp));
  *hb = s.reserve(size_t(outp));
  for (int64_t i = 0; i < in; ++i)
    for (int64_t o = 0; o < out; ++o) s.at(*hw)[i * outp + o] = w.data_ptr<float>()[o * in + i];
  if (lin.bias.defined()) std::copy_n(host(lin.bias).data_ptr<float>(), out, s.at(*hb));
  return DenseArgs{nullptr, nullptr, in, outp};
}

void copy_norm(PackedStore& s, const torch::nn::LayerNormImpl& ln, size_t* hw, size_t* hb) {
  const torch::Tensor w = host(ln.weight), b = host(ln.bias);
  *hw = s.reserve(size_t(w.numel()));
  *hb = s.reserve(size_t(b.numel()));
  std::copy_n(w.data_ptr<float>(), w.numel(), s.at(*hw));
  std::copy_n(b.data_ptr<float>(), b.numel(), s.at(*hb));
}

const torch::nn::LayerNormImpl& only_norm(const torch::nn::Sequential& s) {
  return *s->ptr<torch::nn::LayerNormImpl>(0);
}

}  // namespace

std::shared_ptr<PreparedBlock> prepare_block(const BlockImpl& b, const KernelTable& kt) {
  auto pb = std::make_shared<PreparedBlock>();
  const int64_t W = kt.width;
  const torch::Tensor cw = host(b.cpe_conv->weight);  // [Cout, 3, 3, 3, Cin]
  const int64_t C = cw.size(4), Co = cw.size(0);
  TORCH_CHECK(C == Co, "fused Block: the cpe conv must keep the channels, got ", cw.sizes());
  pb->C = C;
  pb->Cp = round_up(C, W);
  pb->H = b.fc1->weight.size(0);
  pb->Hp = round_up(pb->H, W);
  PackedStore& s = pb->store;
  const size_t h_cw = s.reserve(size_t(27 * C * pb->Cp)), h_cb = s.reserve(size_t(pb->Cp));
  for (int64_t o = 0; o < C; ++o)
    for (int r = 0; r < 27; ++r)
      for (int64_t c = 0; c < C; ++c)
        s.at(h_cw)[(r * C + c) * pb->Cp + o] = cw.data_ptr<float>()[(o * 27 + r) * C + c];
  std::copy_n(host(b.cpe_conv->bias).data_ptr<float>(), C, s.at(h_cb));
  size_t h_lw, h_lb, h_1w, h_1b, h_2w, h_2b, h_cnw, h_cnb, h_n2w, h_n2b;
  pb->cpe_lin = pack_linear(s, *b.cpe_linear, W, &h_lw, &h_lb);
  pb->fc1 = pack_linear(s, *b.fc1, W, &h_1w, &h_1b);
  pb->fc2 = pack_linear(s, *b.fc2, W, &h_2w, &h_2b);
  copy_norm(s, *b.cpe_norm, &h_cnw, &h_cnb);
  copy_norm(s, only_norm(b.norm2), &h_n2w, &h_n2b);
  pb->conv_w = s.at(h_cw);
  pb->conv_b = s.at(h_cb);
  pb->cpe_lin.w = s.at(h_lw);
  pb->cpe_lin.bias = s.at(h_lb);
  pb->fc1.w = s.at(h_1w);
  pb->fc1.bias = s.at(h_1b);
  pb->fc2.w = s.at(h_2w);
  pb->fc2.bias = s.at(h_2b);
  pb->cpe_ln_w = s.at(h_cnw);
  pb->cpe_ln_b = s.at(h_cnb);
  pb->norm2_w = s.at(h_n2w);
  pb->norm2_b = s.at(h_n2b);
  pb->mssm = prepare_mssm(*b.attn->mamba, &only_norm(b.norm1), kt);
  return pb;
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
  const double nd = double(n), Cd = double(C), Hd = double(pb.H), f4 = 4;
  torch::Tensor conv = torch::empty({n, C}, torch::kFloat32);  // [n, C]
  {
    const double pairs = double(kmap.pair_count());
    OpTimer t("engine.cpe.sparse_conv (SubMConv3d)", f4 * (pairs * Cd + nd * Cd) + 4 * pairs);
    flops::sparse_conv(pairs, nd, Cd, Cd, true);
    const int32_t* nbr = kmap.neighbours().data_ptr<int32_t>();
    at::parallel_for(0, n, 64, [&](int64_t b, int64_t e) {
      kt.sparse_conv(sparse.data_ptr<float>(), C, nbr, pb.conv_w, pb.conv_b, C, pb.Cp,
                     conv.data_ptr<float>(), b, e);
    });
  }
  torch::Tensor x = torch::empty({n, C}, torch::kFloat32);  // [n, C]
  {
    OpTimer t("engine.cpe.tail (Linear, LayerNorm, residual)", nd * f4 * 3 * Cd);
    flops::linear(nd, Cd, Cd, true);
    flops::layer_norm(nd * Cd);
    flops::elementwise(nd * Cd);
    at::parallel_for(0, n, 256, [&](int64_t b, int64_t e) {
      kt.cpe_tail(conv.data_ptr<float>(), feat.data_ptr<float>(), C, pb.cpe_lin, pb.cpe_ln_w,
                  pb.cpe_ln_b, x.data_ptr<float>(), b, e);
    });
  }
  const torch::Tensor y = mssm_forward(kt, *pb.mssm, seq, x, /*residual=*/true);  // [n, C]
  torch::Tensor out = torch::empty({n, C}, torch::kFloat32);                      // [n, C]
  {
    OpTimer t("engine.mlp (LayerNorm, fc1, GELU, fc2, residual)", nd * f4 * 2 * Cd);
    flops::layer_norm(nd * Cd);
    flops::linear(nd, Cd, Hd, true);
    flops::elementwise(nd * Hd);
    flops::linear(nd, Hd, Cd, true);
    flops::elementwise(nd * Cd);
    at::parallel_for(0, n, 256, [&](int64_t b, int64_t e) {
      kt.mlp(y.data_ptr<float>(), C, pb.norm2_w, pb.norm2_b, pb.fc1, pb.fc2, out.data_ptr<float>(),
             b, e);
    });
  }
  return out;
}

}  // namespace premamba::engine

namespace premamba::engine {

std::shared_ptr<PreparedStdf> prepare_stdf(const StdfEmbeddingImpl& m, const KernelTable& kt) {
  auto ps = std::make_shared<PreparedStdf>();
  StdfParams& p = ps->params;
  const auto conv_w = [](const torch::nn::Sequential& s) {
    return host(s->ptr<torch::nn::Conv1dImpl>(0)->weight);  // [out, in, 3]
  };
  const torch::Tensor stem = conv_w(m.stem), tn1 = conv_w(m.tn_stem1), tn2 = conv_w(m.tn_stem2),
                      t = conv_w(m.t_stem), fin = conv_w(m.stem_final);
  const int64_t C = stem.size(0), Cp = round_up(C, kt.width);
  p.C = C;
  p.Cp = Cp;
  PackedStore& s = ps->store;
  const size_t h_stem = s.reserve(size_t(3 * 4 * Cp)), h_tn2 = s.reserve(size_t(3 * Cp));
  const size_t h_fin = s.reserve(size_t(3 * C * Cp)), h_sc = s.reserve(size_t(Cp)),
               h_sh = s.reserve(size_t(Cp));
  for (int64_t o = 0; o < C; ++o)
    for (int k = 0; k < 3; ++k) {
      for (int c = 0; c < 4; ++c)
        s.at(h_stem)[(k * 4 + c) * Cp + o] = stem.data_ptr<float>()[(o * 4 + c) * 3 + k];
      s.at(h_tn2)[k * Cp + o] = tn2.data_ptr<float>()[o * 3 + k];
      for (int64_t c = 0; c < C; ++c)
        s.at(h_fin)[(k * C + c) * Cp + o] = fin.data_ptr<float>()[(o * C + c) * 3 + k];
    }
  for (int k = 0; k < 3; ++k) {
    p.tn1_w[k] = tn1.data_ptr<float>()[k];
    p.t_w[k] = t.data_ptr<float>()[k];
  }
  // Eval BatchNorm: (v - mean) / sqrt(var + eps) * gamma + beta = v * scale + shift.
  const auto& bn = *m.stem_final->ptr(1)->as<torch::nn::BatchNorm1dImpl>();
  const torch::Tensor mean = host(bn.running_mean), var = host(bn.running_var),
                      gamma = host(bn.weight), beta = host(bn.bias);
  for (int64_t o = 0; o < C; ++o) {
    const double scale = double(gamma.data_ptr<float>()[o]) /
                         std::sqrt(double(var.data_ptr<float>()[o]) + bn.options.eps());
    s.at(h_sc)[o] = float(scale);
    s.at(h_sh)[o] =
        float(double(beta.data_ptr<float>()[o]) - double(mean.data_ptr<float>()[o]) * scale);
  }
  p.stem_w = s.at(h_stem);
  p.tn2_w = s.at(h_tn2);
  p.final_w = s.at(h_fin);
  p.bn_scale = s.at(h_sc);
  p.bn_shift = s.at(h_sh);
  return ps;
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
  const double nd = double(n), Cd = double(C);
  // As the reference counts: stem 4 -> C, tn_stem1, tn_stem2, t_stem, stem_final C -> C (k3).
  flops::conv1d(1, nd, 4, Cd, 3, 1, false);
  flops::conv1d(1, nd, 1, 1, 3, 1, false);
  flops::conv1d(1, nd, 1, Cd, 3, 1, false);
  flops::conv1d(1, nd, 1, 1, 3, 1, false);
  flops::conv1d(1, nd, Cd, Cd, 3, 1, false);
  flops::elementwise(nd * (2 * Cd + 2));  // four GELUs
  flops::elementwise(nd * Cd, 5);         // s + b + s a + s c
  flops::batch_norm(nd * Cd);
  flops::elementwise(nd * Cd);  // the last GELU
  at::parallel_for(0, n, 256, [&](int64_t b, int64_t e) {
    kt.stdf(ps.params, order.data_ptr<int64_t>(), n, feat.data_ptr<float>(), out.data_ptr<float>(),
            b, e);
  });
  return out;
}

}  // namespace premamba::engine
