// MultiScaleStateSpaceModelBlock and MultiScaleStateSpaceModel (see mssm.hpp). Line numbers cite
// the official code at commit 1e85dc2: PRE_Mamba.py (the block) and mssm.py (the model).
#include "premamba/mssm.hpp"

#include <algorithm>
#include <cmath>
#include <vector>

#include "engine/fused_torch.hpp"
#include "model/counted.hpp"
#include "premamba/ops/mssm_train.hpp"
#include "premamba/ops/row_gather.hpp"
#include "premamba/ops/selective_scan.hpp"
#include "premamba/profile.hpp"

namespace premamba {

namespace {

torch::Tensor as_int64(const torch::Tensor& t) {
  return t.to(torch::kCPU, torch::kInt64).contiguous();
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Layout (PRE_Mamba.py:101-143 get_padding / serialized, 175-200 the padding in mssm_forward)

MssmSequences mssm_sequences(const torch::Tensor& order_in, const torch::Tensor& inverse_in,
                             const torch::Tensor& bt_in, const torch::Tensor& offset_in,
                             int64_t gather_num) {
  TORCH_CHECK(
      order_in.dim() == 1 && inverse_in.dim() == 1 && bt_in.dim() == 1 && offset_in.dim() == 1,
      "mssm_sequences: order, inverse, bt and offset must be 1-D, got ", order_in.sizes(), ", ",
      inverse_in.sizes(), ", ", bt_in.sizes(), ", ", offset_in.sizes());
  TORCH_CHECK(gather_num >= 1, "mssm_sequences: gather_num must be >= 1, got ", gather_num);
  MssmSequences s;
  s.n = order_in.size(0);
  s.B = offset_in.size(0);
  TORCH_CHECK(inverse_in.size(0) == s.n && bt_in.size(0) == s.n,
              "mssm_sequences: order, inverse and bt must have one entry per point, got ", s.n,
              ", ", inverse_in.size(0), ", ", bt_in.size(0));
  TORCH_CHECK(s.B >= 1, "mssm_sequences: offset is empty");
  s.order = as_int64(order_in);
  s.inverse = as_int64(inverse_in);
  const torch::Tensor bt = as_int64(bt_in);
  const torch::Tensor offset = as_int64(offset_in);
  const int64_t n = s.n, B = s.B;
  const int64_t* order = s.order.data_ptr<int64_t>();
  const int64_t* inverse = s.inverse.data_ptr<int64_t>();
  const int64_t* pbt = bt.data_ptr<int64_t>();
  const int64_t* off = offset.data_ptr<int64_t>();

  // order must be a permutation and inverse its inverse.
  for (int64_t j = 0; j < n; ++j) {
    TORCH_CHECK(order[j] >= 0 && order[j] < n && inverse[order[j]] == j,
                "mssm_sequences: inverse is not the inverse permutation of order (position ", j,
                ")");
  }
  // Batch element b owns points [off[b-1], off[b]) and, the codes carrying batch bits, the same
  // serialized positions (the official multi_feat_pad[multi_mask] = ... relies on it).
  std::vector<int64_t> count_b(static_cast<size_t>(B));
  for (int64_t b = 0; b < B; ++b) {
    const int64_t lo = b ? off[b - 1] : 0, hi = off[b];
    TORCH_CHECK(hi >= lo, "mssm_sequences: offset must be non-decreasing, got ", offset_in);
    count_b[size_t(b)] = hi - lo;
    for (int64_t j = lo; j < hi; ++j)
      TORCH_CHECK(order[j] >= lo && order[j] < hi, "mssm_sequences: serialized position ", j,
                  " holds point ", order[j], " of another batch element than ", b);
  }
  TORCH_CHECK(off[B - 1] == n, "mssm_sequences: offset ends at ", off[B - 1], " for ", n,
              " points");
  s.L = *std::max_element(count_b.begin(), count_b.end());

  // Windows (PRE_Mamba.py:135-142): space_bt = bt[sp_inds]; sptn_inds = the positions with
  // space_bt == w, ascending, for w = 0 .. BT-1 (a stable counting sort of space_bt).
  s.BT = B * gather_num;
  std::vector<int64_t> count_w(size_t(s.BT), 0);
  for (int64_t i = 0; i < n; ++i) {
    TORCH_CHECK(pbt[i] >= 0 && pbt[i] < s.BT, "mssm_sequences: bt[", i, "] = ", pbt[i],
                " is outside [0, B * gather_num = ", s.BT, ")");
    ++count_w[size_t(pbt[i])];
  }
  s.BT_L = *std::max_element(count_w.begin(), count_w.end());
  std::vector<int64_t> start_w(size_t(s.BT) + 1, 0);  // first rank of window w in sptn order
  for (int64_t w = 0; w < s.BT; ++w)
    start_w[size_t(w) + 1] = start_w[size_t(w)] + count_w[size_t(w)];
  s.window_begin = start_w;
  s.batch_begin.assign(size_t(B) + 1, 0);
  for (int64_t b = 0; b < B; ++b) s.batch_begin[size_t(b) + 1] = off[b];

  s.sptn_inds = torch::empty({n}, torch::kInt64);
  s.tn_inverse = torch::empty({n}, torch::kInt64);
  int64_t* sptn = s.sptn_inds.data_ptr<int64_t>();
  int64_t* tn_inv = s.tn_inverse.data_ptr<int64_t>();
  std::vector<int64_t> rank_in_window(static_cast<size_t>(n));  // by serialized position
  {
    std::vector<int64_t> next(start_w.begin(), start_w.end() - 1);
    for (int64_t j = 0; j < n; ++j) {
      const int64_t w = pbt[order[j]];
      rank_in_window[size_t(j)] = next[size_t(w)] - start_w[size_t(w)];
      sptn[next[size_t(w)]] = j;
      tn_inv[j] = next[size_t(w)]++;  // argsort(sptn_inds): sptn_inds is a permutation
    }
  }

  // Masks (PRE_Mamba.py:112-120): row (b, i) of the multi sequences is real when i < count_b[b];
  // row (w, i) of the single sequences when i < count_w[w].
  s.multi_mask = torch::zeros({B * s.L}, torch::kBool);
  s.single_mask = torch::zeros({s.BT * s.BT_L}, torch::kBool);
  bool* mm = s.multi_mask.data_ptr<bool>();
  bool* sm = s.single_mask.data_ptr<bool>();
  for (int64_t b = 0; b < B; ++b) std::fill(mm + b * s.L, mm + b * s.L + count_b[size_t(b)], true);
  for (int64_t w = 0; w < s.BT; ++w)
    std::fill(sm + w * s.BT_L, sm + w * s.BT_L + count_w[size_t(w)], true);

  // Point i sits at serialized position j = inverse[i]: multi row b * L + (j - off[b-1]) and
  // single row w * BT_L + (its rank among the positions of window w = bt[i]).
  s.multi_row_of_point = torch::empty({n}, torch::kInt64);
  s.single_row_of_point = torch::empty({n}, torch::kInt64);
  int64_t* mrow = s.multi_row_of_point.data_ptr<int64_t>();
  int64_t* srow = s.single_row_of_point.data_ptr<int64_t>();
  for (int64_t b = 0; b < B; ++b) {
    const int64_t lo = b ? off[b - 1] : 0;
    for (int64_t j = lo; j < off[b]; ++j) {
      const int64_t i = order[j];
      mrow[i] = b * s.L + (j - lo);
      srow[i] = pbt[i] * s.BT_L + rank_in_window[size_t(j)];
    }
  }
  return s;
}

// ---------------------------------------------------------------------------------------------
// MultiScaleStateSpaceModel (mssm.py:85-327)

MultiScaleStateSpaceModelImpl::MultiScaleStateSpaceModelImpl(int64_t d_model_, int64_t d_state_,
                                                             int64_t d_conv_, int64_t expand)
    : d_model(d_model_),
      d_state(d_state_),
      d_conv(d_conv_),
      d_inner(expand * d_model_),
      dt_rank((d_model_ + 15) / 16) {  // math.ceil(d_model / 16) (mssm.py:95)
  namespace nn = torch::nn;
  // Depthwise / grouped 'same' convolutions, kernel d_conv, padding d_conv // 2 (mssm.py:110-152).
  auto conv = [&](int64_t in, int64_t out) {
    return nn::Conv1d(
        nn::Conv1dOptions(in, out, d_conv).groups(d_inner).padding(d_conv / 2).bias(true));
  };
  norm = register_module("norm", nn::LayerNorm(nn::LayerNormOptions({d_model}).eps(1e-5)));
  in_proj =
      register_module("in_proj", nn::Linear(nn::LinearOptions(d_model, 2 * d_inner).bias(false)));
  conv1d = register_module("conv1d", conv(d_inner, d_inner));
  conv1d_single = register_module("conv1d_single", conv(d_inner, d_inner));
  x_proj = register_module(
      "x_proj", nn::Linear(nn::LinearOptions(d_inner, dt_rank + 2 * d_state).bias(false)));
  dt_proj = register_module("dt_proj", nn::Linear(nn::LinearOptions(dt_rank, d_inner).bias(true)));
  out_proj =
      register_module("out_proj", nn::Linear(nn::LinearOptions(d_inner, d_model).bias(false)));
  in_proj_single = register_module("in_proj_single",
                                   nn::Linear(nn::LinearOptions(d_model, d_inner).bias(false)));
  conv1d_single_adapt_up = register_module("conv1d_single_adapt_up", conv(d_inner, 2 * d_inner));
  conv1d_single_adapt_down =
      register_module("conv1d_single_adapt_down", conv(2 * d_inner, d_inner));
  // S4D-real A = 1..d_state per channel and D = 1 (mssm.py:158-191); dt_proj keeps LibTorch's
  // default init here (the official dt_init is for training from scratch; checkpoints overwrite).
  A_log = register_parameter(
      "A_log", torch::log(torch::arange(1, d_state + 1, torch::kFloat32)).repeat({d_inner, 1}));
  D = register_parameter("D", torch::ones({d_inner}));
}

torch::Tensor MultiScaleStateSpaceModelImpl::forward(const torch::Tensor& multi_x,
                                                     const torch::Tensor& single_x,
                                                     const MssmSequences& seq) {
  const int64_t B = seq.B, L = seq.L, BT = seq.BT, BT_L = seq.BT_L, Di = d_inner, N = d_state,
                R = dt_rank;
  TORCH_CHECK(multi_x.sizes() == (c10::IntArrayRef{B, L, d_model}),
              "MultiScaleStateSpaceModel: multi_x must be [B, L, C] = [", B, ", ", L, ", ", d_model,
              "], got ", multi_x.sizes());
  TORCH_CHECK(single_x.sizes() == (c10::IntArrayRef{BT, BT_L, d_model}),
              "MultiScaleStateSpaceModel: single_x must be [BT, BT_L, C] = [", BT, ", ", BT_L, ", ",
              d_model, "], got ", single_x.sizes());

  // Each op is timed for the per-op profile (premamba/profile.hpp); bytes: its tensors' sizes.
  const double f4 = 4, mL = double(B * L), sL = double(BT * BT_L), C = double(d_model),
               Dd = double(Di);
  // mssm.py:264-265: the same LayerNorm on both; padded (zero) rows become its bias beta.
  torch::Tensor multi_h, single_h;
  {
    OpTimer t("ref.mssm.layer_norm", f4 * 2 * C * (mL + sL));
    multi_h = counted::layer_norm(norm, multi_x);    // [B, L, C]
    single_h = counted::layer_norm(norm, single_x);  // [BT, BT_L, C]
  }

  // mssm.py:271-296: x, z = in_proj(multi) split in halves; sx uses the x half of in_proj's
  // weight on the singles; lx = in_proj_single(singles).
  torch::Tensor x, z, sx, lx;
  {
    OpTimer t("ref.mssm.in_proj (+ in_proj_single, transposes)",
              f4 * (C * (mL + sL) + 2 * Dd * mL + 2 * Dd * sL));
    const torch::Tensor xz = counted::linear(multi_h, in_proj->weight);  // [B, L, 2Di]
    x = xz.narrow(2, 0, Di).transpose(1, 2).contiguous();                // [B, Di, L]
    z = xz.narrow(2, Di, Di).transpose(1, 2).contiguous();               // [B, Di, L]
    sx = counted::linear(single_h, in_proj->weight.narrow(0, 0, Di))
             .transpose(1, 2)
             .contiguous();                                                       // [BT, Di, BT_L]
    lx = counted::linear(in_proj_single, single_h).transpose(1, 2).contiguous();  // [BT, Di, BT_L]
  }

  // mssm.py:298-303: 'same' convolutions (k5, pad 2, non-causal) along each sequence.
  torch::Tensor mc, gate, sf, lf;
  {
    OpTimer t("ref.mssm.conv1d (multi)", f4 * 2 * Dd * mL);
    mc = counted::conv1d(conv1d, x);  // [B, Di, L]
  }
  {
    OpTimer t("ref.mssm.sigmoid gate", f4 * 2 * Dd * mL);
    gate = counted::sigmoid(mc);  // [B, Di, L]
  }
  {
    OpTimer t("ref.mssm.conv1d_single (+ SiLU)", f4 * 2 * Dd * sL);
    sf = counted::silu(counted::conv1d(conv1d_single, sx));  // [BT, Di, BT_L]
  }
  torch::Tensor up;
  {
    OpTimer t("ref.mssm.conv1d_single_adapt_up (+ SiLU)", f4 * 3 * Dd * sL);
    up = counted::silu(counted::conv1d(conv1d_single_adapt_up, lx));  // [BT, 2Di, BT_L]
  }
  {
    OpTimer t("ref.mssm.conv1d_single_adapt_down", f4 * 3 * Dd * sL);
    lf = counted::conv1d(conv1d_single_adapt_down, up);  // [BT, Di, BT_L]
  }

  // mssm.py:235-252 single_transform: single rows -> [single_mask] -> [tn_inverse] (multi,
  // serialized order) -> zero-padded multi rows. Composed into one gather/scatter per point.
  auto to_multi = [&](const torch::Tensor& single) {  // [BT, Di, BT_L] -> [B, Di, L]
    const torch::Tensor rows = single.transpose(1, 2).reshape({BT * BT_L, Di});  // [BT*BT_L, Di]
    return ops::scatter_rows(ops::gather_rows(rows, seq.single_row_of_point),
                             seq.multi_row_of_point, B * L)
        .view({B, L, Di})
        .transpose(1, 2)
        .contiguous();
  };
  torch::Tensor sf_ms, lf_ms, u;
  {
    OpTimer t("ref.mssm.single_transform (gathers / scatters)", f4 * 4 * Dd * (mL + sL));
    sf_ms = to_multi(sf);  // [B, Di, L]
    lf_ms = to_multi(lf);  // [B, Di, L]
  }

  // mssm.py:317: u = SiLU(sigmoid(mc) * sf + mc).
  {
    OpTimer t("ref.mssm.gate * sf + mc, SiLU", f4 * 4 * Dd * mL);
    flops::elementwise(double(B * Di * L), 2);          // gate * sf + mc
    u = counted::silu(gate * sf_ms + mc).contiguous();  // [B, Di, L]
  }

  // mssm.py:193-233 ssm: x_dbl = x_proj(u) = [dt (R) | B (N) | C (N)] per step;
  // delta = dt_proj.weight @ dt (the bias enters the scan as delta_bias); B, C shared by channels.
  torch::Tensor delta, Bm, Cm;
  {
    OpTimer t("ref.mssm.x_proj, dt_proj (+ transposes)", f4 * mL * (3 * Dd + 2 * double(N)));
    const torch::Tensor x_dbl = counted::linear(u.transpose(1, 2), x_proj->weight);  // [B, L, R+2N]
    delta = counted::linear(x_dbl.narrow(2, 0, R), dt_proj->weight)
                .transpose(1, 2)
                .contiguous();                                    // [B, Di, L]
    Bm = x_dbl.narrow(2, R, N).transpose(1, 2).contiguous();      // [B, N, L]
    Cm = x_dbl.narrow(2, R + N, N).transpose(1, 2).contiguous();  // [B, N, L]
  }
  const torch::Tensor A = -torch::exp(A_log);  // parameters only: not counted // [Di, N]
  // Causal along the multi sequence (all windows interleaved); softplus(delta + bias), y *=
  // silu(z).
  torch::Tensor y;
  {
    OpTimer t("ref.mssm.selective_scan", f4 * mL * (4 * Dd + 2 * double(N)));
    y = ops::selective_scan_autograd(u, delta, A.contiguous(), Bm, Cm, D.contiguous(), z,
                                     dt_proj->bias.contiguous(), true);  // [B, Di, L]
  }

  // mssm.py:324-325: out_proj(y + local).
  OpTimer t("ref.mssm.out_proj (+ y + lf)", f4 * mL * (2 * Dd + C));
  flops::elementwise(double(B * Di * L));                         // y + local
  return counted::linear(out_proj, (y + lf_ms).transpose(1, 2));  // [B, L, C]
}

// ---------------------------------------------------------------------------------------------
// MultiScaleStateSpaceModelBlock (PRE_Mamba.py:86-215)

MultiScaleStateSpaceModelBlockImpl::MultiScaleStateSpaceModelBlockImpl(int64_t channels_,
                                                                       int64_t gather_num_,
                                                                       int64_t order_index_)
    : channels(channels_), gather_num(gather_num_), order_index(order_index_) {
  mamba = register_module("mamba", MultiScaleStateSpaceModel(channels, 16, 5));  // PRE_Mamba.py:99
}

torch::Tensor MultiScaleStateSpaceModelBlockImpl::forward(const torch::Tensor& feat,
                                                          const MssmSequences& seq) {
  TORCH_CHECK(feat.dim() == 2 && feat.size(0) == seq.n && feat.size(1) == channels,
              "MultiScaleStateSpaceModelBlock: feat must be [n, C] = [", seq.n, ", ", channels,
              "], got ", feat.sizes());
  TORCH_CHECK(seq.BT == seq.B * gather_num, "MultiScaleStateSpaceModelBlock: layout built for ",
              seq.BT / std::max<int64_t>(seq.B, 1), " windows, block has gather_num ", gather_num);
  const int64_t C = channels;
  if (fast_path_applies(*this, feat)) {
    const engine::KernelTable& kt = engine::kernels();
    const auto& pm = engine::prepared_for(
        fast_, *this, kt, [&] { return engine::prepare_mssm(*mamba, nullptr, kt); });
    return engine::mssm_forward(kt, pm, seq, feat, /*residual=*/false);
  }
  if (fused_training_applies(feat)) {
    // Training with the fast engine: the fused forward and backward (ops/mssm_train.hpp), one
    // autograd node instead of the ~60 of the modules below.
    return ops::mssm_block_fused(*mamba, feat, std::make_shared<const MssmSequences>(seq));
  }
  // PRE_Mamba.py:186-200: multi rows feat[sp_inds] and single rows feat[sp_inds[sptn_inds]],
  // scattered into zero-padded sequences.
  torch::Tensor multi, single;
  {
    OpTimer t("ref.mssm.pad (scatter to multi / single sequences)",
              4.0 * double(C) * double(seq.n + seq.B * seq.L + seq.BT * seq.BT_L));
    multi = ops::scatter_rows(feat, seq.multi_row_of_point, seq.B * seq.L)
                .view({seq.B, seq.L, C});  // [B, L, C]
    single = ops::scatter_rows(feat, seq.single_row_of_point, seq.BT * seq.BT_L)
                 .view({seq.BT, seq.BT_L, C});  // [BT, BT_L, C]
  }
  const torch::Tensor out = mamba->forward(multi, single, seq);  // [B, L, C]
  // PRE_Mamba.py:205-209: drop the padded rows ([multi_mask]) and undo the order ([sp_inverse]).
  OpTimer t("ref.mssm.unpad (gather back to point order)", 4.0 * double(C) * double(2 * seq.n));
  return ops::gather_rows(out.reshape({seq.B * seq.L, C}), seq.multi_row_of_point);  // [n, C]
}

torch::Tensor MultiScaleStateSpaceModelBlockImpl::forward(const torch::Tensor& feat,
                                                          const torch::Tensor& order,
                                                          const torch::Tensor& inverse,
                                                          const torch::Tensor& bt,
                                                          const torch::Tensor& offset) {
  return forward(feat, mssm_sequences(order, inverse, bt, offset, gather_num));
}

}  // namespace premamba
