// The fused MS3M forward (engine/fused.hpp): the semantics of MultiScaleStateSpaceModel
// (mssm.py:255-327, see mssm.hpp) computed point-major on the real rows only.
//
// What the padding can change: padded rows of the single sequences hold LN(0) = beta, so their
// x and lx are constants (pad_x, pad_lx); a real row reads the rows within the receptive field
// of the convolutions next to it: 2 rows for conv1d_single, 4 for adapt_up followed by
// adapt_down (adapt_up's outputs are recomputed on the 2 padded rows after a window's end, the
// rows beyond BT_L are the convolutions' zero padding). The multi sequence of a batch element is
// padded the same way (its depthwise conv sees pad_x); the scan is causal and the padding comes
// last, so no padded step reaches a real one. Everything else is per row. So the engine
// computes the n real rows plus those halos and nothing of the B * L + BT * BT_L padded rows.
//
// Phases (each parallel over tiles whose bounds do not depend on the thread count, so the
// result does not either):
//   1. project  per position: LN(norm1(x)) -> x | z | lx                  (one product C -> 3Di)
//   2. single   per (window, rank tile): sf = SiLU(conv1d_single(x)), lf = down(SiLU(up(lx)))
//   3. gate     per (batch element, position tile): mc = conv1d(x), u = SiLU(sigmoid(mc) sf + mc),
//               x_dbl = x_proj(u), dt = softplus(dt_proj(x_dbl[:R]) + bias), B, C
//   4. scan     per (batch element, channel vector): h, y = C.h + D u, y * SiLU(z) + lf
//   5. output   per position: out[order[j]] = x + out_proj(y)
#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <memory>

#include "engine/fused.hpp"
#include "premamba/flops.hpp"
#include "premamba/profile.hpp"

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

size_t PackedStore::reserve(size_t n) {
  const size_t h = data_.size();
  data_.resize(h + n, 0.f);
  return h;
}

namespace {

/// Contiguous float32 copy of a parameter for reading.
torch::Tensor host(const torch::Tensor& t) {
  return t.detach().to(torch::kFloat32).contiguous();
}

}  // namespace

std::shared_ptr<PreparedMssm> prepare_mssm(const MultiScaleStateSpaceModelImpl& m,
                                           const torch::nn::LayerNormImpl* norm1,
                                           const KernelTable& kt) {
  auto pm = std::make_shared<PreparedMssm>();
  const int64_t W = kt.width, C = m.d_model, Di = m.d_inner, N = m.d_state, R = m.dt_rank;
  constexpr int K = MssmParams::K;
  TORCH_CHECK(m.d_conv == K, "fused MS3M: d_conv must be ", K, ", got ", m.d_conv);
  TORCH_CHECK(N <= 64, "fused MS3M: at most 64 states, got ", N);
  MssmParams& p = pm->params;
  p.C = C;
  p.Cp = round_up(C, W);
  p.Di = Di;
  p.Dp = round_up(Di, W);
  p.N = N;
  p.R = R;
  p.XPp = round_up(R + 2 * N, W);
  const int64_t Dp = p.Dp, Cp = p.Cp, XPp = p.XPp;
  PackedStore& s = pm->store;
  const size_t h_n1w = s.reserve(size_t(C)), h_n1b = s.reserve(size_t(C));
  const size_t h_lnw = s.reserve(size_t(C)), h_lnb = s.reserve(size_t(C));
  const size_t h_win = s.reserve(size_t(C * 3 * Dp));
  const size_t h_padx = s.reserve(size_t(Dp)), h_padlx = s.reserve(size_t(Dp));
  const size_t h_cw = s.reserve(size_t(K * Dp)), h_cb = s.reserve(size_t(Dp));
  const size_t h_sw = s.reserve(size_t(K * Dp)), h_sb = s.reserve(size_t(Dp));
  const size_t h_uw = s.reserve(size_t(2 * K * Dp)), h_ub = s.reserve(size_t(2 * Dp));
  const size_t h_dw = s.reserve(size_t(2 * K * Dp)), h_db = s.reserve(size_t(Dp));
  const size_t h_xp = s.reserve(size_t(Dp * XPp));
  const size_t h_dt = s.reserve(size_t(R * Dp)), h_bdt = s.reserve(size_t(Dp));
  const size_t h_A = s.reserve(size_t(N * Dp)), h_D = s.reserve(size_t(Dp));
  const size_t h_out = s.reserve(size_t(Dp * Cp));

  if (norm1) {
    const torch::Tensor w = host(norm1->weight), b = host(norm1->bias);
    std::copy_n(w.data_ptr<float>(), C, s.at(h_n1w));
    std::copy_n(b.data_ptr<float>(), C, s.at(h_n1b));
  }
  const torch::Tensor lnw = host(m.norm->weight), lnb = host(m.norm->bias);  // [C]
  std::copy_n(lnw.data_ptr<float>(), C, s.at(h_lnw));
  std::copy_n(lnb.data_ptr<float>(), C, s.at(h_lnb));
  const float* beta = lnb.data_ptr<float>();
  {
    const torch::Tensor wi = host(m.in_proj->weight);         // [2Di, C]
    const torch::Tensor ws = host(m.in_proj_single->weight);  // [Di, C]
    const float* a = wi.data_ptr<float>();
    const float* b = ws.data_ptr<float>();
    float* w = s.at(h_win);
    for (int64_t c = 0; c < C; ++c)
      for (int64_t d = 0; d < Di; ++d) {
        w[c * 3 * Dp + d] = a[d * C + c];
        w[c * 3 * Dp + Dp + d] = a[(Di + d) * C + c];
        w[c * 3 * Dp + 2 * Dp + d] = b[d * C + c];
      }
    for (int64_t d = 0; d < Di; ++d) {  // the projections of a padded row LN(0) = beta
      double x = 0, l = 0;
      for (int64_t c = 0; c < C; ++c) {
        x += double(a[d * C + c]) * beta[c];
        l += double(b[d * C + c]) * beta[c];
      }
      s.at(h_padx)[d] = float(x);
      s.at(h_padlx)[d] = float(l);
    }
  }
  auto depthwise = [&](const torch::nn::Conv1dImpl& conv, size_t hw, size_t hb) {
    const torch::Tensor w = host(conv.weight), b = host(conv.bias);  // [Di, 1, K], [Di]
    for (int64_t d = 0; d < Di; ++d) {
      for (int k = 0; k < K; ++k) s.at(hw)[k * Dp + d] = w.data_ptr<float>()[d * K + k];
      s.at(hb)[d] = b.data_ptr<float>()[d];
    }
  };
  depthwise(*m.conv1d, h_cw, h_cb);
  depthwise(*m.conv1d_single, h_sw, h_sb);
  {
    // adapt_up: [2Di, 1, K], groups Di: output 2g + e reads input g.
    const torch::Tensor w = host(m.conv1d_single_adapt_up->weight);
    const torch::Tensor b = host(m.conv1d_single_adapt_up->bias);
    for (int64_t g = 0; g < Di; ++g)
      for (int e = 0; e < 2; ++e) {
        for (int k = 0; k < K; ++k)
          s.at(h_uw)[(e * K + k) * Dp + g] = w.data_ptr<float>()[(2 * g + e) * K + k];
        s.at(h_ub)[e * Dp + g] = b.data_ptr<float>()[2 * g + e];
      }
    // adapt_down: [Di, 2, K], groups Di: output g reads inputs 2g + e.
    const torch::Tensor v = host(m.conv1d_single_adapt_down->weight);
    const torch::Tensor c = host(m.conv1d_single_adapt_down->bias);
    for (int64_t g = 0; g < Di; ++g) {
      for (int e = 0; e < 2; ++e)
        for (int k = 0; k < K; ++k)
          s.at(h_dw)[(e * K + k) * Dp + g] = v.data_ptr<float>()[(g * 2 + e) * K + k];
      s.at(h_db)[g] = c.data_ptr<float>()[g];
    }
  }
  {
    const torch::Tensor xp = host(m.x_proj->weight);  // [R + 2N, Di]
    for (int64_t o = 0; o < R + 2 * N; ++o)
      for (int64_t d = 0; d < Di; ++d) s.at(h_xp)[d * XPp + o] = xp.data_ptr<float>()[o * Di + d];
    const torch::Tensor dw = host(m.dt_proj->weight), db = host(m.dt_proj->bias);  // [Di, R]
    for (int64_t d = 0; d < Di; ++d) {
      for (int64_t r = 0; r < R; ++r) s.at(h_dt)[r * Dp + d] = dw.data_ptr<float>()[d * R + r];
      s.at(h_bdt)[d] = db.data_ptr<float>()[d];
    }
    // A = -exp(A_log) as the reference computes it (in float32, by torch).
    const torch::Tensor A = host(-torch::exp(m.A_log.detach()));  // [Di, N]
    for (int64_t d = 0; d < Di; ++d)
      for (int64_t n = 0; n < N; ++n) s.at(h_A)[n * Dp + d] = A.data_ptr<float>()[d * N + n];
    const torch::Tensor Dk = host(m.D);
    std::copy_n(Dk.data_ptr<float>(), Di, s.at(h_D));
    const torch::Tensor wo = host(m.out_proj->weight);  // [C, Di]
    for (int64_t d = 0; d < Di; ++d)
      for (int64_t c = 0; c < C; ++c) s.at(h_out)[d * Cp + c] = wo.data_ptr<float>()[c * Di + d];
  }
  p.norm1_w = norm1 ? s.at(h_n1w) : nullptr;
  p.norm1_b = norm1 ? s.at(h_n1b) : nullptr;
  p.ln_w = s.at(h_lnw);
  p.ln_b = s.at(h_lnb);
  p.w_in = s.at(h_win);
  p.pad_x = s.at(h_padx);
  p.pad_lx = s.at(h_padlx);
  p.conv_w = s.at(h_cw);
  p.conv_b = s.at(h_cb);
  p.single_w = s.at(h_sw);
  p.single_b = s.at(h_sb);
  p.up_w = s.at(h_uw);
  p.up_b = s.at(h_ub);
  p.down_w = s.at(h_dw);
  p.down_b = s.at(h_db);
  p.w_xproj = s.at(h_xp);
  p.w_dt = s.at(h_dt);
  p.b_dt = s.at(h_bdt);
  p.A = s.at(h_A);
  p.Dskip = s.at(h_D);
  p.w_out = s.at(h_out);
  return pm;
}

torch::Tensor mssm_forward(const KernelTable& kt, const PreparedMssm& pm, const MssmSequences& seq,
                           const torch::Tensor& x_in, bool residual) {
  const MssmParams& p = pm.params;
  const int64_t n = seq.n, C = p.C, Dp = p.Dp, N = p.N, W = kt.width;
  TORCH_CHECK(x_in.dim() == 2 && x_in.size(0) == n && x_in.size(1) == C,
              "fused MS3M: x must be [n, C] = [", n, ", ", C, "], got ", x_in.sizes());
  TORCH_CHECK(int64_t(seq.batch_begin.size()) == seq.B + 1 &&
                  int64_t(seq.window_begin.size()) == seq.BT + 1,
              "fused MS3M: the layout has no batch / window bounds");
  const torch::Tensor x = x_in.contiguous();
  torch::Tensor out = torch::empty({n, C}, torch::kFloat32);  // [n, C]
  if (n == 0) return out;
  const MssmLayout l{n,
                     seq.B,
                     seq.L,
                     seq.BT,
                     seq.BT_L,
                     seq.order.data_ptr<int64_t>(),
                     seq.batch_begin.data(),
                     seq.sptn_inds.data_ptr<int64_t>(),
                     seq.window_begin.data()};

  // Work buffers, reused across calls on this thread (fresh pages are expensive here). Grown
  // by half again when too small and never initialised (every element is written before it is
  // read): a std::vector's resize would copy the old contents and zero the new, touching every
  // fresh page of a buffer of hundreds of MiB each time a sample is a little larger.
  struct WorkBuffer {
    std::unique_ptr<float[]> p;
    size_t n = 0;
  };
  thread_local WorkBuffer ws;
  const size_t need = size_t(n) * size_t(5 * Dp + 2 * N);
  if (ws.n < need) {
    ws.p.reset();
    ws.n = std::max(need, ws.n + ws.n / 2);
    ws.p.reset(new float[ws.n]);
  }
  MssmBuffers buf;
  buf.P = ws.p.get();           // [n, 3Dp]
  buf.SF = buf.P + n * 3 * Dp;  // [n, Dp]
  buf.LF = buf.SF + n * Dp;     // [n, Dp]
  buf.BC = buf.LF + n * Dp;     // [n, 2N]
  // Storage shared with buffers dead by then (a 7Dp + 2N workspace becomes 5Dp + 2N: fewer
  // fresh pages, which cost more than the arithmetic on this kind of VM): U over SF (the gate
  // reads sf of its own row, then writes u there), DT over P's lx columns (lx is read by the
  // single phase only, which has finished).
  buf.U = buf.SF;           // [n, Dp]
  buf.DT = buf.P + 2 * Dp;  // [n, 3Dp], Dp columns used
  buf.ld_dt = 3 * Dp;
  const float* xp = x.data_ptr<float>();
  float* op = out.data_ptr<float>();
  const double Di = double(p.Di), Cd = double(C), nd = double(n), f4 = 4.0;

  // FLOPs as the reference counts them (flops.hpp), over the rows computed here.
  {
    OpTimer t("engine.mssm.project (norm1, LN, in_proj | in_proj_single)", nd * f4 * (Cd + 3 * Di));
    if (p.norm1_w) flops::layer_norm(nd * Cd);
    flops::layer_norm(nd * Cd);
    flops::linear(nd, Cd, 3 * Di, false);
    at::parallel_for(0, n, 256,
                     [&](int64_t b, int64_t e) { kt.mssm_project(p, l, xp, buf, b, e); });
  }
  {
    // Tasks: (window, tile of ranks); adapt_up is recomputed on the 2-row halo of each tile.
    constexpr int64_t kRanks = 128;
    std::vector<std::array<int64_t, 3>> tasks;
    double up_rows = 0;
    for (int64_t w = 0; w < l.BT; ++w) {
      const int64_t cnt = l.win_begin[w + 1] - l.win_begin[w];
      for (int64_t r0 = 0; r0 < cnt; r0 += kRanks) {
        const int64_t r1 = std::min(cnt, r0 + kRanks);
        tasks.push_back({w, r0, r1});
        up_rows += double(std::min(r1 + 2, l.BT_L) - std::max<int64_t>(r0 - 2, 0));
      }
    }
    OpTimer t("engine.mssm.single (conv1d_single, adapt_up, adapt_down)",
              nd * f4 * (2 * Di + 2 * Di));
    flops::conv1d(1, nd, Di, Di, 5, Di, true);
    flops::elementwise(nd * Di);
    flops::conv1d(1, up_rows, Di, 2 * Di, 5, Di, true);
    flops::elementwise(up_rows * 2 * Di);
    flops::conv1d(1, nd, 2 * Di, Di, 5, Di, true);
    at::parallel_for(0, int64_t(tasks.size()), 1, [&](int64_t b, int64_t e) {
      for (int64_t i = b; i < e; ++i)
        kt.mssm_single(p, l, buf, tasks[i][0], tasks[i][1], tasks[i][2]);
    });
  }
  {
    constexpr int64_t kRows = 256;
    std::vector<std::array<int64_t, 3>> tasks;
    for (int64_t b = 0; b < l.B; ++b)
      for (int64_t j = l.batch_begin[b]; j < l.batch_begin[b + 1]; j += kRows)
        tasks.push_back({b, j, std::min(l.batch_begin[b + 1], j + kRows)});
    const double XP = double(p.R + 2 * N), R = double(p.R);
    OpTimer t("engine.mssm.gate (conv1d, sigmoid gate, SiLU, x_proj, dt_proj, softplus)",
              nd * f4 * (Di + Di + Di + Di + 2 * N));
    flops::conv1d(1, nd, Di, Di, 5, Di, true);
    flops::elementwise(nd * Di, 4);  // sigmoid, gate * sf + mc, SiLU
    flops::linear(nd, Di, XP, false);
    flops::linear(nd, R, Di, false);
    at::parallel_for(0, int64_t(tasks.size()), 1, [&](int64_t b, int64_t e) {
      for (int64_t i = b; i < e; ++i)
        kt.mssm_gate(p, l, buf, tasks[i][0], tasks[i][1], tasks[i][2]);
    });
  }
  {
    const int64_t vecs = Dp / W;
    OpTimer t("engine.mssm.scan (selective scan, D skip, SiLU(z) gate, + lf)",
              nd * f4 * (5 * Di + 2 * N));
    flops::selective_scan(1, Di, nd, double(N), true, true);
    flops::elementwise(nd * Di);  // + lf
    at::parallel_for(0, l.B * vecs, 1, [&](int64_t b, int64_t e) {
      for (int64_t i = b; i < e; ++i) kt.mssm_scan(p, l, buf, i / vecs, (i % vecs) * W);
    });
  }
  {
    OpTimer t("engine.mssm.output (out_proj, residual)", nd * f4 * (Di + 2 * Cd));
    flops::linear(nd, Di, Cd, false);
    if (residual) flops::elementwise(nd * Cd);
    const float* resid = residual ? xp : nullptr;
    at::parallel_for(0, n, 256,
                     [&](int64_t b, int64_t e) { kt.mssm_output(p, l, buf, resid, op, b, e); });
  }
  return out;
}

}  // namespace premamba::engine
