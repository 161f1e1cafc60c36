// The fused Block forward (engine/fused.hpp): cpe -> residual, norm1 -> MS3M -> residual,
// norm2 -> MLP -> residual (PRE_Mamba.py:242-307), each part one pass over row tiles; and the
// fused STDF embedding.
#include <algorithm>
#include <cassert>
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "engine/fused.hpp"
#include "engine/parallel.hpp"
#include "premamba/flops.hpp"
#include "premamba/profile.hpp"

namespace premamba::engine {

DenseArgs pack_linear(PackedStore& s, const WeightSource& src, const std::string& name,
                      int64_t width, size_t* hw, size_t* hb) {
  const WeightView w = src.get_rank(name + ".weight", 2);
  const int64_t out = w.shape[0], in = w.shape[1], outp = round_up(out, width);
  *hw = s.reserve(size_t(in * outp));
  *hb = s.reserve(size_t(outp));
  for (int64_t i = 0; i < in; ++i)
    for (int64_t o = 0; o < out; ++o) s.at(*hw)[i * outp + o] = w.data[o * in + i];
  if (src.find(name + ".bias").data)
    std::copy_n(src.get(name + ".bias", {out}).data, out, s.at(*hb));
  return DenseArgs{nullptr, nullptr, in, outp};
}

namespace {

void copy_norm(PackedStore& s, const WeightSource& src, const std::string& name, int64_t C,
               size_t* hw, size_t* hb) {
  *hw = s.reserve(size_t(C));
  *hb = s.reserve(size_t(C));
  std::copy_n(src.get(name + ".weight", {C}).data, C, s.at(*hw));
  std::copy_n(src.get(name + ".bias", {C}).data, C, s.at(*hb));
}

}  // namespace

std::shared_ptr<PreparedBlock> prepare_block(const WeightSource& w, const KernelTable& kt) {
  auto pb = std::make_shared<PreparedBlock>();
  const int64_t W = kt.width;
  const WeightView cw = w.get_rank("cpe.0.weight", 5);  // [Cout, 3, 3, 3, Cin]
  const int64_t C = cw.shape[4];
  if (cw.shape != std::vector<int64_t>{C, 3, 3, 3, C})
    throw std::invalid_argument("fused Block: cpe.0.weight must be [C, 3, 3, 3, C], got " +
                                shape_string(cw.shape));
  pb->C = C;
  pb->Cp = round_up(C, W);
  pb->H = w.get_rank("mlp.0.fc1.weight", 2).shape[0];
  pb->Hp = round_up(pb->H, W);
  PackedStore& s = pb->store;
  const size_t h_cw = s.reserve(size_t(27 * C * pb->Cp)), h_cb = s.reserve(size_t(pb->Cp));
  for (int64_t o = 0; o < C; ++o)
    for (int r = 0; r < 27; ++r)
      for (int64_t c = 0; c < C; ++c)
        s.at(h_cw)[(r * C + c) * pb->Cp + o] = cw.data[(o * 27 + r) * C + c];
  std::copy_n(w.get("cpe.0.bias", {C}).data, C, s.at(h_cb));
  size_t h_lw, h_lb, h_1w, h_1b, h_2w, h_2b, h_cnw, h_cnb, h_n2w, h_n2b;
  pb->cpe_lin = pack_linear(s, w, "cpe.1", W, &h_lw, &h_lb);
  pb->fc1 = pack_linear(s, w, "mlp.0.fc1", W, &h_1w, &h_1b);
  pb->fc2 = pack_linear(s, w, "mlp.0.fc2", W, &h_2w, &h_2b);
  copy_norm(s, w, "cpe.2", C, &h_cnw, &h_cnb);
  copy_norm(s, w, "norm2.0", C, &h_n2w, &h_n2b);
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
  const PrefixedWeights mamba(w, "attn.mamba."), norm1(w, "norm1.0.");
  pb->mssm = prepare_mssm(mamba, &norm1, kt);
  return pb;
}

void block_forward(const KernelTable& kt, const PreparedBlock& pb, const float* feat,
                   const float* sparse, const KernelMapView& kmap, const MssmLayout& l,
                   float* out) {
  const int64_t n = kmap.n, C = pb.C;
  assert(l.n == n);
  const double nd = double(n), Cd = double(C), Hd = double(pb.H), f4 = 4;
  // One work array, reused across calls on this thread (fresh pages are expensive here): the
  // cpe's tail runs in place on the conv's rows (each tile is read before it is written), the
  // MS3M writes `out`, and the MLP runs in place there (a row's LayerNorm is taken before the
  // row is written).
  thread_local std::vector<float> work_rows;
  if (work_rows.size() < size_t(n * C)) work_rows.resize(size_t(n * C));
  float* conv = work_rows.data();  // [n, C]
  float* x = conv;                 // [n, C]
  float* y = out;                  // [n, C]
  assert(out != feat && out != sparse);
  {
    const double pairs = double(kmap.pairs);
    OpTimer t("engine.cpe.sparse_conv (SubMConv3d)", f4 * (pairs * Cd + nd * Cd) + 4 * pairs);
    flops::sparse_conv(pairs, nd, Cd, Cd, true);
    parallel_for(0, n, 64, [&](int64_t b, int64_t e) {
      kt.sparse_conv(sparse, C, kmap.nbr, pb.conv_w, pb.conv_b, C, pb.Cp, conv, b, e);
    });
  }
  {
    OpTimer t("engine.cpe.tail (Linear, LayerNorm, residual)", nd * f4 * 3 * Cd);
    flops::linear(nd, Cd, Cd, true);
    flops::layer_norm(nd * Cd);
    flops::elementwise(nd * Cd);
    parallel_for(0, n, 256, [&](int64_t b, int64_t e) {
      kt.cpe_tail(conv, feat, C, pb.cpe_lin, pb.cpe_ln_w, pb.cpe_ln_b, x, b, e);
    });
  }
  mssm_forward(kt, *pb.mssm, l, x, /*residual=*/true, y);  // [n, C]
  {
    OpTimer t("engine.mlp (LayerNorm, fc1, GELU, fc2, residual)", nd * f4 * 2 * Cd);
    flops::layer_norm(nd * Cd);
    flops::linear(nd, Cd, Hd, true);
    flops::elementwise(nd * Hd);
    flops::linear(nd, Hd, Cd, true);
    flops::elementwise(nd * Cd);
    parallel_for(0, n, 256, [&](int64_t b, int64_t e) {
      kt.mlp(y, C, pb.norm2_w, pb.norm2_b, pb.fc1, pb.fc2, out, b, e);
    });
  }
}

std::shared_ptr<PreparedStdf> prepare_stdf(const WeightSource& w, const KernelTable& kt,
                                           double bn_eps) {
  auto ps = std::make_shared<PreparedStdf>();
  StdfParams& p = ps->params;
  const WeightView stem_v = w.get_rank("stem.0.weight", 3);  // [C, 4, 3]
  const int64_t C = stem_v.shape[0], Cp = round_up(C, kt.width);
  const float* stem = w.get("stem.0.weight", {C, 4, 3}).data;
  const float* tn1 = w.get("tn_stem1.0.weight", {1, 1, 3}).data;
  const float* tn2 = w.get("tn_stem2.0.weight", {C, 1, 3}).data;
  const float* t = w.get("t_stem.0.weight", {1, 1, 3}).data;
  const float* fin = w.get("stem_final.0.weight", {C, C, 3}).data;
  p.C = C;
  p.Cp = Cp;
  PackedStore& s = ps->store;
  const size_t h_stem = s.reserve(size_t(3 * 4 * Cp)), h_tn2 = s.reserve(size_t(3 * Cp));
  const size_t h_fin = s.reserve(size_t(3 * C * Cp)), h_sc = s.reserve(size_t(Cp)),
               h_sh = s.reserve(size_t(Cp));
  for (int64_t o = 0; o < C; ++o)
    for (int k = 0; k < 3; ++k) {
      for (int c = 0; c < 4; ++c) s.at(h_stem)[(k * 4 + c) * Cp + o] = stem[(o * 4 + c) * 3 + k];
      s.at(h_tn2)[k * Cp + o] = tn2[o * 3 + k];
      for (int64_t c = 0; c < C; ++c) s.at(h_fin)[(k * C + c) * Cp + o] = fin[(o * C + c) * 3 + k];
    }
  for (int k = 0; k < 3; ++k) {
    p.tn1_w[k] = tn1[k];
    p.t_w[k] = t[k];
  }
  // Eval BatchNorm: (v - mean) / sqrt(var + eps) * gamma + beta = v * scale + shift.
  const float* mean = w.get("stem_final.1.running_mean", {C}).data;
  const float* var = w.get("stem_final.1.running_var", {C}).data;
  const float* gamma = w.get("stem_final.1.weight", {C}).data;
  const float* beta = w.get("stem_final.1.bias", {C}).data;
  for (int64_t o = 0; o < C; ++o) {
    const double scale = double(gamma[o]) / std::sqrt(double(var[o]) + bn_eps);
    s.at(h_sc)[o] = float(scale);
    s.at(h_sh)[o] = float(double(beta[o]) - double(mean[o]) * scale);
  }
  p.stem_w = s.at(h_stem);
  p.tn2_w = s.at(h_tn2);
  p.final_w = s.at(h_fin);
  p.bn_scale = s.at(h_sc);
  p.bn_shift = s.at(h_sh);
  return ps;
}

void stdf_forward(const KernelTable& kt, const PreparedStdf& ps, const float* feat,
                  const int64_t* order, int64_t n, float* out) {
  const double nd = double(n), Cd = double(ps.params.C);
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
  parallel_for(0, n, 256,
               [&](int64_t b, int64_t e) { kt.stdf(ps.params, order, n, feat, out, b, e); });
}

}  // namespace premamba::engine
