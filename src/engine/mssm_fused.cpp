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
#include <algorithm>
#include <array>
#include <cassert>
#include <cmath>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "engine/fused.hpp"
#include "engine/parallel.hpp"
#include "premamba/flops.hpp"
#include "premamba/profile.hpp"

namespace premamba::engine {

size_t PackedStore::reserve(size_t n) {
  const size_t h = data_.size();
  data_.resize(h + n, 0.f);
  return h;
}

std::shared_ptr<PreparedMssm> prepare_mssm(const WeightSource& w, const WeightSource* norm1,
                                           const KernelTable& kt) {
  auto pm = std::make_shared<PreparedMssm>();
  constexpr int K = MssmParams::K;
  const WeightView a_log = w.get_rank("A_log", 2);             // [Di, N]
  const WeightView in_proj = w.get_rank("in_proj.weight", 2);  // [2Di, C]
  const WeightView dt_w = w.get_rank("dt_proj.weight", 2);     // [Di, R]
  const int64_t W = kt.width, C = in_proj.shape[1], Di = a_log.shape[0], N = a_log.shape[1],
                R = dt_w.shape[1];
  if (in_proj.shape[0] != 2 * Di || dt_w.shape[0] != Di)
    throw std::invalid_argument("fused MS3M: in_proj.weight " + shape_string(in_proj.shape) +
                                " and dt_proj.weight " + shape_string(dt_w.shape) +
                                " do not match A_log " + shape_string(a_log.shape));
  if (N > 64)
    throw std::invalid_argument("fused MS3M: at most 64 states, got " + std::to_string(N));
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
    std::copy_n(norm1->get("weight", {C}).data, C, s.at(h_n1w));
    std::copy_n(norm1->get("bias", {C}).data, C, s.at(h_n1b));
  }
  std::copy_n(w.get("norm.weight", {C}).data, C, s.at(h_lnw));
  const float* beta = w.get("norm.bias", {C}).data;  // [C]
  std::copy_n(beta, C, s.at(h_lnb));
  {
    const float* a = in_proj.data;                                  // [2Di, C]
    const float* b = w.get("in_proj_single.weight", {Di, C}).data;  // [Di, C]
    float* win = s.at(h_win);
    for (int64_t c = 0; c < C; ++c)
      for (int64_t d = 0; d < Di; ++d) {
        win[c * 3 * Dp + d] = a[d * C + c];
        win[c * 3 * Dp + Dp + d] = a[(Di + d) * C + c];
        win[c * 3 * Dp + 2 * Dp + d] = b[d * C + c];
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
  auto depthwise = [&](const std::string& name, size_t hw, size_t hb) {
    const float* cw = w.get(name + ".weight", {Di, 1, K}).data;  // [Di, 1, K]
    const float* cb = w.get(name + ".bias", {Di}).data;          // [Di]
    for (int64_t d = 0; d < Di; ++d) {
      for (int k = 0; k < K; ++k) s.at(hw)[k * Dp + d] = cw[d * K + k];
      s.at(hb)[d] = cb[d];
    }
  };
  depthwise("conv1d", h_cw, h_cb);
  depthwise("conv1d_single", h_sw, h_sb);
  {
    const float* uw = w.get("conv1d_single_adapt_up.weight", {2 * Di, 1, K}).data;
    const float* ub = w.get("conv1d_single_adapt_up.bias", {2 * Di}).data;
    for (int64_t g = 0; g < Di; ++g)
      for (int e = 0; e < 2; ++e) {
        for (int k = 0; k < K; ++k) s.at(h_uw)[(e * K + k) * Dp + g] = uw[(2 * g + e) * K + k];
        s.at(h_ub)[e * Dp + g] = ub[2 * g + e];
      }
    const float* dw = w.get("conv1d_single_adapt_down.weight", {Di, 2, K}).data;
    const float* db = w.get("conv1d_single_adapt_down.bias", {Di}).data;
    for (int64_t g = 0; g < Di; ++g) {
      for (int e = 0; e < 2; ++e)
        for (int k = 0; k < K; ++k) s.at(h_dw)[(e * K + k) * Dp + g] = dw[(g * 2 + e) * K + k];
      s.at(h_db)[g] = db[g];
    }
  }
  {
    const float* xp = w.get("x_proj.weight", {R + 2 * N, Di}).data;  // [R + 2N, Di]
    for (int64_t o = 0; o < R + 2 * N; ++o)
      for (int64_t d = 0; d < Di; ++d) s.at(h_xp)[d * XPp + o] = xp[o * Di + d];
    const float* dtb = w.get("dt_proj.bias", {Di}).data;  // [Di]
    for (int64_t d = 0; d < Di; ++d) {
      for (int64_t r = 0; r < R; ++r) s.at(h_dt)[r * Dp + d] = dt_w.data[d * R + r];
      s.at(h_bdt)[d] = dtb[d];
    }
    // A = -exp(A_log), rounded once from double (the reference's float32 exp is within an ulp).
    for (int64_t d = 0; d < Di; ++d)
      for (int64_t n = 0; n < N; ++n)
        s.at(h_A)[n * Dp + d] = float(-std::exp(double(a_log.data[d * N + n])));
    std::copy_n(w.get("D", {Di}).data, Di, s.at(h_D));
    const float* wo = w.get("out_proj.weight", {C, Di}).data;  // [C, Di]
    for (int64_t d = 0; d < Di; ++d)
      for (int64_t c = 0; c < C; ++c) s.at(h_out)[d * Cp + c] = wo[c * Di + d];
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

namespace {

/// Work space of one MS3M forward, reused across calls on this thread and grown to the largest
/// chunk seen (a chunk's, not a sample's: its size does not depend on the points). Plain
/// new[], never initialised: every element is written before it is read.
struct MssmWork {
  std::unique_ptr<float[]> p;
  size_t n = 0;
  float* get(size_t need) {
    if (n < need) {
      p.reset();
      p.reset(new float[need]);
      n = need;
    }
    return p.get();
  }
};

/// One chunk's single-phase task: ranks [r0, r1) of a window, their rows from rows[off] (2H
/// ranks before r0 first), their output rows from out_row[out].
struct SingleTask {
  int64_t r0, r1, off, out;
};

}  // namespace

void mssm_forward(const KernelTable& kt, const PreparedMssm& pm, const MssmLayout& l,
                  const float* xp, bool residual, float* op) {
  const MssmParams& p = pm.params;
  const int64_t n = l.n, C = p.C, Dp = p.Dp, N = p.N, W = kt.width, ld = 3 * Dp;
  assert(l.batch_begin && l.win_begin);
  // Chunks read rows of xp that earlier chunks have already written to op.
  assert(xp != op);
  if (n == 0) return;
  constexpr int K = MssmParams::K, H = K / 2;
  // The sequences run chunk by chunk (positions [a, e) of one batch element): every phase but
  // the scan is local to a few rows around its own (the multi conv reads H positions either
  // side, the single path 2H ranks of the same window), and the scan carries its N states from
  // one chunk to the next. So the work space is a chunk's rows, not the sample's (which was
  // most of derain's memory), and the chunk's rows stay in the cache between the phases. Results do
  // not depend on the chunk size: every row is computed by the same operations in the same
  // order as over the whole sequence.
  // 8192 positions: as fast as 1024-4096 on the 3.26 M-event drive (one run, 2 threads), and
  // fewer of the phases' barriers, which cost the most when other work shares the cores.
  constexpr int64_t kChunk = 8192;
  const int64_t rows_max = std::min(kChunk, n) + 2 * H;  // positions [a - H, e + H)
  // Single-path rows outside the chunk's positions: at most 2H ranks either side per window.
  const int64_t halo_max = 4 * H * l.BT;
  const size_t need =
      size_t(rows_max) * size_t(5 * Dp + 2 * N) + size_t(halo_max + 2) * ld + size_t(N * Dp);
  thread_local MssmWork work;
  float* wp = work.get(need);
  MssmBuffers buf;
  buf.P = wp;                               // [rows_max, 3Dp], row j - base
  buf.SF = buf.P + rows_max * ld;           // [rows_max, Dp]
  buf.LF = buf.SF + rows_max * Dp;          // [rows_max, Dp]
  buf.BC = buf.LF + rows_max * Dp;          // [rows_max, 2N]
  float* halo = buf.BC + rows_max * 2 * N;  // [halo_max, 3Dp] projected rows of other positions
  float* pad_row = halo + halo_max * ld;    // [3Dp] x | - | lx of a padded rank
  float* zero_row = pad_row + ld;           // [3Dp] the convolutions' zero padding
  float* state = zero_row + ld;             // [N, Dp] the scan's states between chunks
  // Storage shared with buffers dead by then: U over SF (the gate reads sf of its own row, then
  // writes u there), DT over P's lx columns (lx is read by the single phase only, which has
  // finished for this chunk; the halo rows are separate).
  buf.U = buf.SF;           // [rows_max, Dp]
  buf.DT = buf.P + 2 * Dp;  // [rows_max, 3Dp], Dp columns used
  buf.ld_dt = ld;
  std::fill(pad_row, pad_row + ld, 0.f);
  std::copy(p.pad_x, p.pad_x + Dp, pad_row);
  std::copy(p.pad_lx, p.pad_lx + Dp, pad_row + 2 * Dp);
  std::fill(zero_row, zero_row + ld, 0.f);

  std::vector<int64_t> cursor(size_t(l.BT), 0);  // per window: first rank not yet computed
  std::vector<const float*> rows;                // single-path row of each rank, per window
  std::vector<int64_t> out_row;                  // local row of each computed rank
  std::vector<int64_t> halo_points;              // point rows of the halo rows
  std::vector<SingleTask> tasks;
  const double Di = double(p.Di), Cd = double(C), f4 = 4.0;
  const double XP = double(p.R + 2 * N), R = double(p.R);
  const int64_t vecs = Dp / W;

  for (int64_t b = 0; b < l.B; ++b) {
    const int64_t lo = l.batch_begin[b], hi = l.batch_begin[b + 1];
    std::fill(state, state + N * Dp, 0.f);
    for (int64_t a = lo; a < hi; a += kChunk) {
      const int64_t e = std::min(hi, a + kChunk);
      const int64_t base = a - H;                                          // local row 0
      const int64_t jp0 = std::max(lo, a - H), jp1 = std::min(hi, e + H);  // projected rows
      const double nd = double(e - a);

      // The single path's ranks of this chunk and the rows they read.
      rows.clear();
      out_row.clear();
      halo_points.clear();
      tasks.clear();
      double up_rows = 0;
      for (int64_t w = 0; w < l.BT; ++w) {
        const int64_t* pos = l.sptn + l.win_begin[w];
        const int64_t cnt = l.win_begin[w + 1] - l.win_begin[w];
        const int64_t ra = cursor[size_t(w)];
        int64_t rb = ra;
        while (rb < cnt && pos[rb] < e) ++rb;
        if (rb == ra) continue;
        cursor[size_t(w)] = rb;
        assert(pos[ra] >= a);
        const int64_t off = int64_t(rows.size());
        for (int64_t q = ra - 2 * H; q < rb + 2 * H; ++q) {
          if (q < 0 || q >= l.BT_L) {
            rows.push_back(zero_row);
          } else if (q >= cnt) {
            rows.push_back(pad_row);
          } else if (pos[q] >= jp0 && pos[q] < jp1) {
            rows.push_back(buf.P + (pos[q] - base) * ld);
          } else {
            rows.push_back(halo + int64_t(halo_points.size()) * ld);
            halo_points.push_back(l.order[pos[q]]);
          }
        }
        const int64_t out = int64_t(out_row.size());
        for (int64_t q = ra; q < rb; ++q) out_row.push_back(pos[q] - base);
        constexpr int64_t kRanks = 128;
        for (int64_t r0 = ra; r0 < rb; r0 += kRanks) {
          const int64_t r1 = std::min(rb, r0 + kRanks);
          tasks.push_back({r0, r1, off + (r0 - ra), out + (r0 - ra)});
        }
        // adapt_up rows as the definition has them: the window's ranks and the H padded ones
        // after its end (within BT_L); the H-row halo a task recomputes is not counted, so the
        // count does not depend on the tiling.
        up_rows += double(rb - ra);
        if (rb == cnt) up_rows += double(std::min(cnt + H, l.BT_L) - cnt);
      }
      assert(int64_t(halo_points.size()) <= halo_max);
      {
        // FLOPs as the reference counts them (flops.hpp), over the chunk's rows.
        OpTimer t("engine.mssm.project (norm1, LN, in_proj | in_proj_single)",
                  nd * f4 * (Cd + 3 * Di));
        if (p.norm1_w) flops::layer_norm(nd * Cd);
        flops::layer_norm(nd * Cd);
        flops::linear(nd, Cd, 3 * Di, false);
        MssmLayout sub = l;
        sub.order = l.order + jp0;
        MssmBuffers main_rows = buf;
        main_rows.P = buf.P + (jp0 - base) * ld;
        parallel_for(0, jp1 - jp0, 256, [&](int64_t j0, int64_t j1) {
          kt.mssm_project(p, sub, xp, main_rows, j0, j1);
        });
        if (!halo_points.empty()) {
          MssmLayout hl = l;
          hl.order = halo_points.data();
          MssmBuffers hb = buf;
          hb.P = halo;
          kt.mssm_project(p, hl, xp, hb, 0, int64_t(halo_points.size()));
        }
      }
      {
        OpTimer t("engine.mssm.single (conv1d_single, adapt_up, adapt_down)",
                  nd * f4 * (2 * Di + 2 * Di));
        flops::conv1d(1, nd, Di, Di, 5, Di, true);
        flops::elementwise(nd * Di);
        flops::conv1d(1, up_rows, Di, 2 * Di, 5, Di, true);
        flops::elementwise(up_rows * 2 * Di);
        flops::conv1d(1, nd, 2 * Di, Di, 5, Di, true);
        parallel_for(0, int64_t(tasks.size()), 1, [&](int64_t t0, int64_t t1) {
          for (int64_t i = t0; i < t1; ++i) {
            const SingleTask& k = tasks[size_t(i)];
            kt.mssm_single(p, rows.data() + k.off, k.r0, k.r1, l.BT_L, out_row.data() + k.out,
                           buf.SF, buf.LF);
          }
        });
      }
      {
        constexpr int64_t kRows = 256;
        OpTimer t("engine.mssm.gate (conv1d, sigmoid gate, SiLU, x_proj, dt_proj, softplus)",
                  nd * f4 * (Di + Di + Di + Di + 2 * N));
        flops::conv1d(1, nd, Di, Di, 5, Di, true);
        flops::elementwise(nd * Di, 4);  // sigmoid, gate * sf + mc, SiLU
        flops::linear(nd, Di, XP, false);
        flops::linear(nd, R, Di, false);
        // The chunk as a batch element of its own, in local rows: the multi conv's padding
        // rule (pad_x after hi, zeros beyond L) reads positions relative to lo.
        const int64_t bounds[2] = {lo - base, hi - base};
        MssmLayout sub = l;
        sub.B = 1;
        sub.batch_begin = bounds;
        parallel_for(a - base, e - base, kRows,
                     [&](int64_t j0, int64_t j1) { kt.mssm_gate(p, sub, buf, 0, j0, j1); });
      }
      {
        OpTimer t("engine.mssm.scan (selective scan, D skip, SiLU(z) gate, + lf)",
                  nd * f4 * (5 * Di + 2 * N));
        flops::selective_scan(1, Di, nd, double(N), true, true);
        flops::elementwise(nd * Di);  // + lf
        parallel_for(0, vecs, 1, [&](int64_t v0, int64_t v1) {
          for (int64_t v = v0; v < v1; ++v)
            kt.mssm_scan_rows(p, buf, a - base, e - base, v * W, state);
        });
      }
      {
        OpTimer t("engine.mssm.output (out_proj, residual)", nd * f4 * (Di + 2 * Cd));
        flops::linear(nd, Di, Cd, false);
        if (residual) flops::elementwise(nd * Cd);
        const float* resid = residual ? xp : nullptr;
        MssmLayout sub = l;
        sub.order = l.order + a;
        MssmBuffers out_rows = buf;
        out_rows.U = buf.U + (a - base) * Dp;
        parallel_for(0, e - a, 256, [&](int64_t j0, int64_t j1) {
          kt.mssm_output(p, sub, out_rows, resid, op, j0, j1);
        });
      }
    }
  }
}

}  // namespace premamba::engine
