// The fused MS3M for training (premamba/ops/mssm_train.hpp): forward with saved activations and
// the backward of every phase, point-major over serialized positions, templated on the scalar
// (float32 for training, float64 for the gradient checks). The definition it is tested against
// is the reference modules' autograd (mssm.cpp) and central finite differences in double
// (tests/ops/test_mssm_train.cpp).
#include <ATen/Parallel.h>

#include <array>
#include <cmath>
#include <vector>

#include "engine/kernels.hpp"
#include "ops/mssm_single_ref.hpp"
#include "ops/mssm_train_internal.hpp"
#include "ops/train_gemm.hpp"
#include "ops/train_rows.hpp"
#include "ops/with_kernels.hpp"
#include "premamba/ops/selective_scan.hpp"
#include "premamba/profile.hpp"

namespace premamba::ops::mssm_train {

namespace {

constexpr int64_t K = kTaps;  // conv taps (d_conv 5), 'same' padding 2
constexpr int64_t kRankTile = 128;

using train_rows::kRowTile;
using train_rows::reduce_tasks;
using train_rows::sigmoid;
using train_rows::vmath;

/// (window, first rank, end rank) tiles of kRankTile ranks over [0, count(w)) of every window.
template <class Count>
std::vector<std::array<int64_t, 3>> rank_tasks(int64_t windows, Count count) {
  std::vector<std::array<int64_t, 3>> t;
  for (int64_t w = 0; w < windows; ++w) {
    const int64_t c = count(w);
    for (int64_t r0 = 0; r0 < c; r0 += kRankTile) t.push_back({w, r0, std::min(c, r0 + kRankTile)});
  }
  return t;
}

/// Read-only views of the layout (premamba/mssm.hpp MssmSequences).
struct Geometry {
  int64_t n, B, L, BT, BT_L;
  const int64_t* order;
  const int64_t* sptn;
  const int64_t* bb;               // [B + 1] batch bounds (serialized positions)
  const int64_t* wb;               // [BT + 1] window bounds (ranks of sptn)
  std::vector<int64_t> pos_batch;  // [n] batch element of each position
  std::vector<int64_t> up_begin;   // [BT + 1] first up row of each window
  int64_t cnt_b(int64_t b) const { return bb[b + 1] - bb[b]; }
  int64_t cnt_w(int64_t w) const { return wb[w + 1] - wb[w]; }
  /// Rows of adapt_up a window's real outputs read: its ranks and the 2 after (within BT_L).
  int64_t up_rows(int64_t w) const {
    const int64_t c = cnt_w(w);
    return c == 0 ? 0 : std::min(c + 2, BT_L);
  }
  int64_t pos(int64_t w, int64_t r) const { return sptn[wb[w] + r]; }
};

Geometry geometry(const MssmSequences& s) {
  Geometry g{s.n,
             s.B,
             s.L,
             s.BT,
             s.BT_L,
             s.order.data_ptr<int64_t>(),
             s.sptn_inds.data_ptr<int64_t>(),
             s.batch_begin.data(),
             s.window_begin.data(),
             {},
             {}};
  g.pos_batch.resize(size_t(g.n));
  for (int64_t b = 0; b < g.B; ++b)
    for (int64_t j = g.bb[b]; j < g.bb[b + 1]; ++j) g.pos_batch[size_t(j)] = b;
  g.up_begin.assign(size_t(g.BT) + 1, 0);
  for (int64_t w = 0; w < g.BT; ++w)
    g.up_begin[size_t(w) + 1] = g.up_begin[size_t(w)] + g.up_rows(w);
  return g;
}

/// The scan's inputs channel-major, zero-padded to the longest batch element.
struct ChannelMajor {
  torch::Tensor u, delta, z;  // [B, Di, L]
  torch::Tensor Bm, Cm;       // [B, N, L]
};

/// The fused op for one scalar type.
template <class T>
struct Fused {
  const Weights& w;
  const Geometry g;
  const int64_t C, Di, N, R, XP;
  // Weights as T arrays.
  const T *ln_w, *ln_b, *w_all, *conv_t, *conv_b, *single_t, *single_b, *up_t, *up_b, *down_t,
      *down_b, *pad_x, *pad_lx;

  Fused(const Weights& w_, const MssmSequences& s)
      : w(w_),
        g(geometry(s)),
        C(w_.C),
        Di(w_.Di),
        N(w_.N),
        R(w_.R),
        XP(w_.R + 2 * w_.N),
        ln_w(w_.ln_w.data_ptr<T>()),
        ln_b(w_.ln_b.data_ptr<T>()),
        w_all(w_.w_all.data_ptr<T>()),
        conv_t(w_.conv_t.data_ptr<T>()),
        conv_b(w_.conv_b.data_ptr<T>()),
        single_t(w_.single_t.data_ptr<T>()),
        single_b(w_.single_b.data_ptr<T>()),
        up_t(w_.up_t.data_ptr<T>()),
        up_b(w_.up_b.data_ptr<T>()),
        down_t(w_.down_t.data_ptr<T>()),
        down_b(w_.down_b.data_ptr<T>()),
        pad_x(w_.pad_x.data_ptr<T>()),
        pad_lx(w_.pad_lx.data_ptr<T>()) {}

  // Rows of the padded multi sequences as the convolution reads them (null: the convolution's
  // zero padding).
  const T* multi_row(const T* P, int64_t b, int64_t i) const {
    if (i < 0 || i >= g.L) return nullptr;
    if (i < g.cnt_b(b)) return P + (g.bb[b] + i) * 3 * Di;
    return pad_x;
  }

  /// The single phase's arrays of window w (uppre, upa: the [rows, 2, Di] arrays of all
  /// windows); the caller sets the forward's outputs or the backward's arrays.
  engine::SinglePhaseT<T> single_phase(int64_t w, const T* P, T* uppre, T* upa) const {
    engine::SinglePhaseT<T> a;
    a.Di = Di;
    a.pos = g.sptn + g.wb[w];
    a.cnt = g.cnt_w(w);
    a.rows = g.up_rows(w);
    a.BT_L = g.BT_L;
    a.P = P;
    a.pad_x = pad_x;
    a.pad_lx = pad_lx;
    a.single_t = single_t;
    a.single_b = single_b;
    a.up_t = up_t;
    a.up_b = up_b;
    a.down_t = down_t;
    a.down_b = down_b;
    a.uppre = uppre + g.up_begin[size_t(w)] * 2 * Di;
    a.upa = upa + g.up_begin[size_t(w)] * 2 * Di;
    return a;
  }
  /// float32 with Di a multiple of the vector width: the single phase's kernels; otherwise its
  /// definition (mssm_single_ref.cpp).
  bool single_kernels(const engine::KernelTable& kt) const {
    return std::is_same_v<T, float> && Di % kt.width == 0;
  }

  torch::Tensor forward(const torch::Tensor& a_in, Saved& sv) const {
    const int64_t n = g.n;
    const auto opt = a_in.options();
    const torch::Tensor a = a_in.contiguous();
    sv.xhat = torch::empty({n, C}, opt);
    sv.rstd = torch::empty({n}, opt);
    torch::Tensor h = torch::empty({n, C}, opt);  // [n, C] LN output by position
    {
      OpTimer t("fused.mssm.project (LN)", 3.0 * sizeof(T) * double(n * C));
      train_rows::layer_norm_forward(a.data_ptr<T>(), g.order, n, C, ln_w, ln_b,
                                     sv.xhat.data_ptr<T>(), sv.rstd.data_ptr<T>(), h.data_ptr<T>());
    }
    {
      OpTimer t("fused.mssm.project (in_proj GEMM)", sizeof(T) * double(n * (C + 3 * Di)));
      sv.P = train_gemm::mm(h, w.w_all.t());  // [n, 3Di] x | z | lx
    }
    const T* P = sv.P.data_ptr<T>();
    sv.mc = torch::empty({n, Di}, opt);
    {
      OpTimer t("fused.mssm.multi conv1d", 2.0 * sizeof(T) * double(n * Di));
      T* mc = sv.mc.data_ptr<T>();
      at::parallel_for(0, n, kRowTile, [&](int64_t j0, int64_t j1) {
        for (int64_t j = j0; j < j1; ++j) {
          const int64_t b = g.pos_batch[size_t(j)], i = j - g.bb[b];
          T* o = mc + j * Di;
          for (int64_t d = 0; d < Di; ++d) o[d] = conv_b[d];
          for (int64_t k = 0; k < K; ++k)
            if (const T* x = multi_row(P, b, i + k - 2))
              for (int64_t d = 0; d < Di; ++d) o[d] += conv_t[k * Di + d] * x[d];
        }
      });
    }
    sv.sfpre = torch::empty({n, Di}, opt);
    sv.uppre = torch::empty({g.up_begin.back(), 2, Di}, opt);
    sv.upa = torch::empty({g.up_begin.back(), 2, Di}, opt);
    sv.yl = torch::empty({n, Di}, opt);  // lf here, + y after the scan
    {
      OpTimer t("fused.mssm.single (conv1d_single, adapt_up, adapt_down)",
                5.0 * sizeof(T) * double(n * Di));
      T* up = sv.uppre.data_ptr<T>();
      T* upa = sv.upa.data_ptr<T>();
      T* sf = sv.sfpre.data_ptr<T>();
      T* lf = sv.yl.data_ptr<T>();
      const engine::KernelTable& kt = engine::kernels();
      const bool kernels = single_kernels(kt);
      const auto window = [&](int64_t w) {
        auto a = single_phase(w, P, up, upa);
        a.sfpre = sf;
        a.lf = lf;
        return a;
      };
      // body(arrays of the task's window, r0, r1) for every (window, rank range) task.
      const auto each_task = [&](const auto& tasks, const auto& body) {
        at::parallel_for(0, int64_t(tasks.size()), 1, [&](int64_t t0, int64_t t1) {
          for (int64_t t = t0; t < t1; ++t) {
            const auto [w, r0, r1] = tasks[size_t(t)];
            body(window(w), r0, r1);
          }
        });
      };
      each_task(rank_tasks(g.BT, [&](int64_t w) { return g.up_rows(w); }),
                [&](const auto& a, int64_t r0, int64_t r1) {
                  if constexpr (std::is_same_v<T, float>)
                    if (kernels) return kt.single_fwd_up(a, r0, r1);
                  single_fwd_up_ref(a, r0, r1);
                });
      each_task(rank_tasks(g.BT, [&](int64_t w) { return g.cnt_w(w); }),
                [&](const auto& a, int64_t r0, int64_t r1) {
                  if constexpr (std::is_same_v<T, float>)
                    if (kernels) return kt.single_fwd_out(a, r0, r1);
                  single_fwd_out_ref(a, r0, r1);
                });
    }
    sv.u = torch::empty({n, Di}, opt);
    {
      OpTimer t("fused.mssm.gate (sigmoid gate, SiLU)", 3.0 * sizeof(T) * double(n * Di));
      const T* mc = sv.mc.data_ptr<T>();
      const T* sf = sv.sfpre.data_ptr<T>();
      T* u = sv.u.data_ptr<T>();
      at::parallel_for(0, n, kRowTile, [&](int64_t j0, int64_t j1) {
        std::vector<T> gt(static_cast<size_t>(Di));
        for (int64_t j = j0; j < j1; ++j) {
          const T* m = mc + j * Di;
          T* o = u + j * Di;
          vmath(1, m, gt.data(), Di);
          vmath(2, sf + j * Di, o, Di);
          for (int64_t d = 0; d < Di; ++d) o[d] = gt[size_t(d)] * o[d] + m[d];
          vmath(2, o, o, Di);
        }
      });
    }
    {
      OpTimer t("fused.mssm.gate (x_proj, dt_proj GEMMs)", sizeof(T) * double(n * (2 * Di + XP)));
      sv.xdbl = train_gemm::mm(sv.u, w.xproj.t());                     // [n, R + 2N]
      sv.delta = train_gemm::mm(sv.xdbl.narrow(1, 0, R), w.dt_w.t());  // [n, Di]
    }
    {
      OpTimer t("fused.mssm.scan (selective scan, SiLU(z) gate, + lf)",
                4.0 * sizeof(T) * double(n * Di));
      scan_forward(sv);  // yl = y * SiLU(z) + lf
    }
    torch::Tensor out = torch::empty({n, C}, opt);
    {
      OpTimer t("fused.mssm.output (out_proj GEMM)", 2.0 * sizeof(T) * double(n * Di));
      out.index_copy_(0, sv.order, train_gemm::mm(sv.yl, w.out_w.t()));
    }
    return out;
  }

  /// Point-major rows [n, ld] (`channels` columns from src) to the channel-major [B, channels,
  /// L] layout of the scan, each batch element's positions in its first columns; the padding
  /// columns are left as they are.
  void to_channel_major(const T* src, int64_t ld, int64_t channels, T* dst) const {
    at::parallel_for(0, g.n, kRowTile, [&](int64_t j0, int64_t j1) {
      for (int64_t j = j0; j < j1; ++j) {
        const int64_t b = g.pos_batch[size_t(j)], i = j - g.bb[b];
        for (int64_t c = 0; c < channels; ++c) dst[(b * channels + c) * g.L + i] = src[j * ld + c];
      }
    });
  }
  /// The inverse: channel-major [B, channels, L] back to point-major rows [n, ld].
  void from_channel_major(const T* src, int64_t channels, T* dst, int64_t ld) const {
    at::parallel_for(0, g.n, kRowTile, [&](int64_t j0, int64_t j1) {
      for (int64_t j = j0; j < j1; ++j) {
        const int64_t b = g.pos_batch[size_t(j)], i = j - g.bb[b];
        for (int64_t c = 0; c < channels; ++c) dst[j * ld + c] = src[(b * channels + c) * g.L + i];
      }
    });
  }

  /// The scan's inputs channel-major and zero-padded to L (ops/selective_scan.hpp), from the
  /// saved point-major rows.
  ChannelMajor channel_major(const Saved& sv) const {
    const auto opt = sv.P.options();
    ChannelMajor cm{torch::zeros({g.B, Di, g.L}, opt), torch::zeros({g.B, Di, g.L}, opt),
                    torch::zeros({g.B, Di, g.L}, opt), torch::zeros({g.B, N, g.L}, opt),
                    torch::zeros({g.B, N, g.L}, opt)};
    const T* xd = sv.xdbl.data_ptr<T>();
    to_channel_major(sv.u.data_ptr<T>(), Di, Di, cm.u.data_ptr<T>());
    to_channel_major(sv.delta.data_ptr<T>(), Di, Di, cm.delta.data_ptr<T>());
    to_channel_major(sv.P.data_ptr<T>() + Di, 3 * Di, Di, cm.z.data_ptr<T>());
    to_channel_major(xd + R, XP, N, cm.Bm.data_ptr<T>());
    to_channel_major(xd + R + N, XP, N, cm.Cm.data_ptr<T>());
    return cm;
  }
  SelectiveScanParams scan_params(const ChannelMajor& cm) const {
    return selective_scan_params(cm.u, cm.delta, w.A, cm.Bm, cm.Cm, w.D, cm.z, w.dt_b, true,
                                 cm.u.scalar_type(), "mssm_fused");
  }

  /// sv.yl holds lf; adds y * SiLU(z). float32 with Di a multiple of the vector width: the
  /// engine's scan kernel over point-major rows (engine/kernels.hpp mssm_scan, the one inference
  /// runs); otherwise the op's definition (float64: selective_scan_ref) on channel-major copies.
  void scan_forward(Saved& sv) const {
    const int64_t n = g.n;
    const engine::KernelTable& kt = engine::kernels();
    if constexpr (std::is_same_v<T, float>) {
      if (Di % kt.width == 0) {
        engine::MssmParams ep;
        ep.C = ep.Cp = C;
        ep.Di = ep.Dp = Di;
        ep.N = N;
        ep.R = R;
        const Weights& wt = w;
        ep.A = wt.A_t.data_ptr<float>();
        ep.Dskip = wt.D.data_ptr<float>();
        const engine::MssmLayout l{n, g.B, g.L, g.BT, g.BT_L, g.order, g.bb, g.sptn, g.wb};
        torch::Tensor dt = sv.delta + w.dt_b;  // [n, Di] softplus(delta + bias) below
        torch::Tensor bc = sv.xdbl.narrow(1, R, 2 * N).contiguous();  // [n, 2N] B | C
        const torch::Tensor lf = sv.yl.clone();
        sv.yl.copy_(sv.u);  // the kernel overwrites u with y * SiLU(z) + lf
        float* pdt = dt.data_ptr<float>();
        at::parallel_for(0, n, kRowTile, [&](int64_t j0, int64_t j1) {
          vmath(3, pdt + j0 * Di, pdt + j0 * Di, (j1 - j0) * Di);
        });
        engine::MssmBuffers buf;
        buf.P = sv.P.data_ptr<float>();
        buf.U = sv.yl.data_ptr<float>();
        buf.LF = const_cast<float*>(lf.data_ptr<float>());
        buf.DT = pdt;
        buf.ld_dt = Di;
        buf.BC = bc.data_ptr<float>();
        if (N == engine::kScanStates) {  // the states the backward restarts from
          sv.ckpt_begin.assign(size_t(g.B) + 1, 0);
          for (int64_t b = 0; b < g.B; ++b)
            sv.ckpt_begin[size_t(b) + 1] =
                sv.ckpt_begin[size_t(b)] +
                (g.cnt_b(b) + engine::kScanChunk - 1) / engine::kScanChunk;
          sv.ckpt = torch::empty({sv.ckpt_begin.back(), N, Di}, sv.P.options());
          buf.ckpt = sv.ckpt.data_ptr<float>();
          buf.ckpt_begin = sv.ckpt_begin.data();
        }
        const int64_t vecs = Di / kt.width;
        at::parallel_for(0, g.B * vecs, 1, [&](int64_t b, int64_t e) {
          for (int64_t i = b; i < e; ++i) kt.mssm_scan(ep, l, buf, i / vecs, (i % vecs) * kt.width);
        });
        return;
      }
    }
    const ChannelMajor cm = channel_major(sv);
    const SelectiveScanParams sp = scan_params(cm);
    const torch::Tensor y_cm =
        std::is_same_v<T, float> ? selective_scan_cpu(sp) : selective_scan_ref(sp);  // [B, Di, L]
    torch::Tensor y = torch::empty({n, Di}, sv.yl.options());
    from_channel_major(y_cm.data_ptr<T>(), Di, y.data_ptr<T>(), Di);
    sv.yl.add_(y);
  }

  /// The scan's backward: ddelta, du [n, Di], dz (stride 3Di), dB | dC into dxdbl's columns
  /// [R, R + 2N), and gr[15..17] (delta_bias, A_log, D). float32 with N = 16 and Di a multiple
  /// of the vector width: the engine's point-major kernel (engine/kernels.hpp ScanBwdRows);
  /// otherwise the op's backward (float64: selective_scan_bwd_ref) on channel-major copies.
  void scan_backward(const Saved& sv, const torch::Tensor& dyl, torch::Tensor& ddelta,
                     torch::Tensor& du, T* dz, torch::Tensor& dxdbl,
                     std::vector<torch::Tensor>& gr) const {
    const auto opt = sv.P.options();
    T* pdx = dxdbl.data_ptr<T>();
    if constexpr (std::is_same_v<T, float>) {
      const engine::KernelTable& kt = engine::kernels();
      if (N == engine::kScanStates && Di % kt.width == 0) {
        const torch::Tensor A_t = w.A_t.contiguous();
        engine::ScanBwdRows r;
        r.ld = Di;
        r.u = sv.u.data_ptr<float>();
        r.delta = sv.delta.data_ptr<float>();
        r.dout = dyl.data_ptr<float>();
        r.z = sv.P.data_ptr<float>() + Di;
        r.ld_z = 3 * Di;
        r.BC = sv.xdbl.data_ptr<float>() + R;
        r.ld_bc = XP;
        r.A = A_t.data_ptr<float>();
        r.ld_A = Di;
        r.bias = w.dt_b.data_ptr<float>();
        r.skip = w.D.data_ptr<float>();
        r.du = du.data_ptr<float>();
        r.ddelta = ddelta.data_ptr<float>();
        r.dz = dz;
        const auto f64 = torch::TensorOptions().dtype(torch::kFloat64);
        torch::Tensor dA = torch::empty({Di, N}, f64), dD = torch::empty({Di}, f64),
                      dbias = torch::empty({Di}, f64);
        selective_scan_bwd_rows_with(kt, r, g.bb, g.B, Di, pdx + R, XP, dA.data_ptr<double>(),
                                     dD.data_ptr<double>(), dbias.data_ptr<double>(),
                                     sv.ckpt.defined() ? sv.ckpt.data_ptr<float>() : nullptr,
                                     sv.ckpt_begin.data());
        gr[15] = dbias.to(torch::kFloat32);
        gr[16] = dA.to(torch::kFloat32) * w.A;  // A = -exp(A_log)
        gr[17] = dD.to(torch::kFloat32);
        return;
      }
    }
    torch::Tensor dy_cm = torch::zeros({g.B, Di, g.L}, opt);
    to_channel_major(dyl.data_ptr<T>(), Di, Di, dy_cm.data_ptr<T>());
    const ChannelMajor cm = channel_major(sv);
    const SelectiveScanParams sp = scan_params(cm);
    const SelectiveScanGrads sg = std::is_same_v<T, float> ? selective_scan_bwd_cpu(sp, dy_cm)
                                                           : selective_scan_bwd_ref(sp, dy_cm);
    gr[15] = sg.ddelta_bias;
    gr[16] = sg.dA * w.A;  // A = -exp(A_log)
    gr[17] = sg.dD;
    from_channel_major(sg.ddelta.data_ptr<T>(), Di, ddelta.data_ptr<T>(), Di);
    from_channel_major(sg.du.data_ptr<T>(), Di, du.data_ptr<T>(), Di);
    from_channel_major(sg.dz.data_ptr<T>(), Di, dz, 3 * Di);
    from_channel_major(sg.dB.data_ptr<T>(), N, pdx + R, XP);
    from_channel_major(sg.dC.data_ptr<T>(), N, pdx + R + N, XP);
  }

  /// Gradients of sum(out * dout): [da, the 18 parameters] (fused op order), in T.
  std::vector<torch::Tensor> backward(const Saved& sv, const torch::Tensor& dout_in) const {
    const int64_t n = g.n, B = g.B, L = g.L;
    const auto opt = sv.P.options();
    std::vector<torch::Tensor> gr(19);
    const torch::Tensor dout_s = dout_in.to(opt.dtype()).contiguous().index_select(0, sv.order);
    torch::Tensor dyl;
    {
      OpTimer t("fused.mssm.output backward (GEMMs)", 3.0 * sizeof(T) * double(n * Di));
      gr[18] = train_gemm::mm_tn(dout_s, sv.yl);  // [C, Di]
      dyl = train_gemm::mm(dout_s, w.out_w);      // [n, Di]: the gradient of y and of lf
    }
    const T* pdyl = dyl.data_ptr<T>();
    torch::Tensor dP = torch::empty({n, 3 * Di}, opt);  // [n, 3Di] dx | dz | dlx
    torch::Tensor ddelta = torch::empty({n, Di}, opt), du = torch::empty({n, Di}, opt),
                  dxdbl = torch::empty({n, XP}, opt);
    T* pdP = dP.data_ptr<T>();
    {
      OpTimer t("fused.mssm.scan backward", 6.0 * sizeof(T) * double(n * Di));
      scan_backward(sv, dyl, ddelta, du, pdP + Di, dxdbl, gr);
    }
    {
      OpTimer t("fused.mssm.gate backward (GEMMs)", 6.0 * sizeof(T) * double(n * Di));
      gr[14] = train_gemm::mm_tn(ddelta, sv.xdbl.narrow(1, 0, R));  // [Di, R] dt_proj.weight
      train_gemm::mm_into(dxdbl.narrow(1, 0, R), ddelta, w.dt_w, 0.f);
      gr[13] = train_gemm::mm_tn(dxdbl, sv.u);  // [R + 2N, Di] x_proj.weight
      train_gemm::mm_into(du, dxdbl, w.xproj, 1.f);
    }
    torch::Tensor dmc = torch::empty({n, Di}, opt), dsf = torch::empty({n, Di}, opt);
    {
      OpTimer t("fused.mssm.gate backward (sigmoid gate, SiLU)", 5.0 * sizeof(T) * double(n * Di));
      const T *mc = sv.mc.data_ptr<T>(), *sfp = sv.sfpre.data_ptr<T>(), *pdu = du.data_ptr<T>();
      T *pdm = dmc.data_ptr<T>(), *pds = dsf.data_ptr<T>();
      at::parallel_for(0, n, kRowTile, [&](int64_t j0, int64_t j1) {
        std::vector<T> buf(static_cast<size_t>(4 * Di));
        T *gt = buf.data(), *ss = gt + Di, *sf = ss + Di, *sv_ = sf + Di;
        for (int64_t j = j0; j < j1; ++j) {
          const int64_t o = j * Di;
          vmath(1, mc + o, gt, Di);   // sigmoid(mc)
          vmath(1, sfp + o, ss, Di);  // sigmoid(sf before SiLU)
          for (int64_t d = 0; d < Di; ++d) {
            sf[d] = sfp[o + d] * ss[d];
            sv_[d] = gt[d] * sf[d] + mc[o + d];  // v
          }
          vmath(1, sv_, sv_, Di);  // sigmoid(v)
          for (int64_t d = 0; d < Di; ++d) {
            const T v = gt[d] * sf[d] + mc[o + d], s = sv_[d];
            const T dv = pdu[o + d] * s * (T(1) + v * (T(1) - s));
            pdm[o + d] = dv + dv * sf[d] * gt[d] * (T(1) - gt[d]);
            pds[o + d] = dv * gt[d] * ss[d] * (T(1) + sfp[o + d] * (T(1) - ss[d]));
          }
        }
      });
    }
    const T* P = sv.P.data_ptr<T>();
    std::vector<T> dpad_x(size_t(Di), T(0)), dpad_lx(size_t(Di), T(0));
    std::vector<T> dconv((K + 1) * size_t(Di), T(0));  // [K, Di] taps | [Di] bias
    {
      OpTimer t("fused.mssm.multi conv1d backward", 3.0 * sizeof(T) * double(n * Di));
      const T* pdm = dmc.data_ptr<T>();
      // dx of the real rows (gather form: each input row sums the outputs that read it).
      at::parallel_for(0, n, kRowTile, [&](int64_t j0, int64_t j1) {
        for (int64_t j = j0; j < j1; ++j) {
          const int64_t b = g.pos_batch[size_t(j)], i = j - g.bb[b], cnt = g.cnt_b(b);
          T* o = pdP + j * 3 * Di;
          for (int64_t d = 0; d < Di; ++d) o[d] = 0;
          for (int64_t k = 0; k < K; ++k) {
            const int64_t io = i - k + 2;
            if (io < 0 || io >= cnt) continue;
            const T* gm = pdm + (g.bb[b] + io) * Di;
            for (int64_t d = 0; d < Di; ++d) o[d] += conv_t[k * Di + d] * gm[d];
          }
        }
      });
      for (int64_t b = 0; b < B; ++b) {  // the padded rows after each batch element
        const int64_t cnt = g.cnt_b(b);
        for (int64_t i = cnt; i < std::min(cnt + 2, L); ++i)
          for (int64_t k = 0; k < K; ++k) {
            const int64_t io = i - k + 2;
            if (io < 0 || io >= cnt) continue;
            const T* gm = pdm + (g.bb[b] + io) * Di;
            for (int64_t d = 0; d < Di; ++d) dpad_x[size_t(d)] += conv_t[k * Di + d] * gm[d];
          }
      }
      const int64_t tiles = (n + kRowTile - 1) / kRowTile;
      reduce_tasks<T>(tiles, (K + 1) * Di, dconv.data(), [&](int64_t t, T* part) {
        for (int64_t j = t * kRowTile; j < std::min(n, (t + 1) * kRowTile); ++j) {
          const int64_t b = g.pos_batch[size_t(j)], i = j - g.bb[b];
          const T* gm = pdm + j * Di;
          for (int64_t k = 0; k < K; ++k)
            if (const T* x = multi_row(P, b, i + k - 2))
              for (int64_t d = 0; d < Di; ++d) part[k * Di + d] += gm[d] * x[d];
          for (int64_t d = 0; d < Di; ++d) part[K * Di + d] += gm[d];
        }
      });
    }
    // Single phase. Partial row of a task: single taps [K, Di] | single bias [Di] | down taps
    // [2, K, Di] | down bias [Di] | up taps [2, K, Di] | up bias [2, Di] | d pad_x | d pad_lx.
    const int64_t o_sb = K * Di, o_dt = o_sb + Di, o_db = o_dt + 2 * K * Di, o_ut = o_db + Di,
                  o_ub = o_ut + 2 * K * Di, o_px = o_ub + 2 * Di, o_pl = o_px + Di,
                  width = o_pl + Di;
    std::vector<T> dsingle(size_t(width), T(0));
    {
      OpTimer t("fused.mssm.single backward", 8.0 * sizeof(T) * double(n * Di));
      const T* up = sv.uppre.data_ptr<T>();
      const T* upa = sv.upa.data_ptr<T>();
      torch::Tensor dup_t = torch::empty({g.up_begin.back(), 2, Di}, opt);  // d adapt_up pre-act.
      T* dup = dup_t.data_ptr<T>();
      const T* pds = dsf.data_ptr<T>();
      const engine::KernelTable& kt = engine::kernels();
      const bool kernels = single_kernels(kt);
      const auto window = [&](int64_t w) {
        auto a = single_phase(w, P, const_cast<T*>(up), const_cast<T*>(upa));  // read only here
        a.dyl = pdyl;
        a.dsf = pds;
        a.dup = dup + g.up_begin[size_t(w)] * 2 * Di;
        a.dP = pdP;
        return a;
      };
      const auto up_tasks = rank_tasks(g.BT, [&](int64_t w) { return g.up_rows(w); });
      reduce_tasks<T>(int64_t(up_tasks.size()), width, dsingle.data(), [&](int64_t t, T* part) {
        const auto [w, r0, r1] = up_tasks[size_t(t)];
        const auto a = window(w);
        if constexpr (std::is_same_v<T, float>)
          if (kernels) return kt.single_bwd_up(a, r0, r1, part + o_ut, part + o_ub);
        single_bwd_up_ref(a, r0, r1, part + o_ut, part + o_ub);
      });
      const auto tasks = rank_tasks(g.BT, [&](int64_t w) { return g.cnt_w(w); });
      reduce_tasks<T>(int64_t(tasks.size()), width, dsingle.data(), [&](int64_t t, T* part) {
        const auto [w, r0, r1] = tasks[size_t(t)];
        const auto a = window(w);
        // Inputs q of this task, and for the window's last task its padded rows after cnt.
        const int64_t q1 = r1 < a.cnt ? r1 : std::min(a.rows + 2, g.BT_L);
        if constexpr (std::is_same_v<T, float>)
          if (kernels) {
            kt.single_bwd_input(a, r0, q1, part + o_px, part + o_pl);
            kt.single_bwd_weights(a, r0, r1, part, part + o_sb, part + o_dt, part + o_db);
            return;
          }
        single_bwd_input_ref(a, r0, q1, part + o_px, part + o_pl);
        single_bwd_weights_ref(a, r0, r1, part, part + o_sb, part + o_dt, part + o_db);
      });
      for (int64_t d = 0; d < Di; ++d) {
        dpad_x[size_t(d)] += dsingle[size_t(o_px + d)];
        dpad_lx[size_t(d)] += dsingle[size_t(o_pl + d)];
      }
    }
    // Projection and LayerNorm.
    torch::Tensor dh;
    {
      OpTimer t("fused.mssm.project backward (GEMMs)", 4.0 * sizeof(T) * double(n * 3 * Di));
      const torch::Tensor h = sv.xhat * w.ln_w + w.ln_b;  // [n, C] recomputed
      torch::Tensor dw_all = train_gemm::mm_tn(dP, h);    // [3Di, C]
      const torch::Tensor beta = w.ln_b;
      const torch::Tensor gpx = torch::from_blob(dpad_x.data(), {Di}, opt).clone();
      const torch::Tensor gpl = torch::from_blob(dpad_lx.data(), {Di}, opt).clone();
      dw_all.narrow(0, 0, Di).add_(torch::outer(gpx, beta));
      dw_all.narrow(0, 2 * Di, Di).add_(torch::outer(gpl, beta));
      gr[3] = dw_all.narrow(0, 0, 2 * Di).contiguous();
      gr[4] = dw_all.narrow(0, 2 * Di, Di).contiguous();
      gr[2] = w.w_all.narrow(0, 0, Di).t().mv(gpx) + w.w_all.narrow(0, 2 * Di, Di).t().mv(gpl);
      dh = train_gemm::mm(dP, w.w_all);  // [n, C]
    }
    {
      OpTimer t("fused.mssm.project backward (LN)", 4.0 * sizeof(T) * double(n * C));
      const T *pdh = dh.data_ptr<T>(), *xh = sv.xhat.data_ptr<T>(), *rs = sv.rstd.data_ptr<T>();
      torch::Tensor da_s = torch::empty({n, C}, opt);
      T* pda = da_s.data_ptr<T>();
      std::vector<T> dln(size_t(2 * C), T(0));
      train_rows::layer_norm_backward(pdh, xh, rs, n, C, ln_w, pda, dln.data());
      gr[0] = torch::zeros({n, C}, opt).index_copy_(0, sv.order, da_s);
      gr[1] = torch::from_blob(dln.data(), {C}, opt).clone();
      gr[2] = gr[2] + torch::from_blob(dln.data() + C, {C}, opt);
    }
    // Depthwise weights back to the modules' layouts.
    const auto taps = [&](const T* v) {  // [K, Di] -> [Di, 1, K]
      return torch::from_blob(const_cast<T*>(v), {K, Di}, opt).t().reshape({Di, 1, K}).clone();
    };
    const auto vec = [&](const T* v, int64_t m) {
      return torch::from_blob(const_cast<T*>(v), {m}, opt).clone();
    };
    gr[5] = taps(dconv.data());
    gr[6] = vec(dconv.data() + K * Di, Di);
    gr[7] = taps(dsingle.data());
    gr[8] = vec(dsingle.data() + o_sb, Di);
    // adapt_up [2Di, 1, K], output 2g + e; taps held [2, K, Di] (e, k, g), bias [2, Di].
    gr[9] = torch::from_blob(dsingle.data() + o_ut, {2, K, Di}, opt)
                .permute({2, 0, 1})
                .reshape({2 * Di, 1, K})
                .clone();
    gr[10] = torch::from_blob(dsingle.data() + o_ub, {2, Di}, opt).t().reshape({2 * Di}).clone();
    // adapt_down [Di, 2, K], output g reads 2g + e; taps held [2, K, Di].
    gr[11] = torch::from_blob(dsingle.data() + o_dt, {2, K, Di}, opt)
                 .permute({2, 0, 1})
                 .reshape({Di, 2, K})
                 .clone();
    gr[12] = vec(dsingle.data() + o_db, Di);
    return gr;
  }
};

}  // namespace

Weights prepare_weights(const std::vector<torch::Tensor>& p, c10::ScalarType dtype) {
  TORCH_CHECK(p.size() == 18, "mssm_fused: expected 18 parameters, got ", p.size());
  Weights w;
  const auto as = [&](const torch::Tensor& t) { return t.detach().to(dtype).contiguous(); };
  w.ln_w = as(p[0]);
  w.ln_b = as(p[1]);
  w.C = w.ln_w.size(0);
  const torch::Tensor in_proj = as(p[2]);  // [2Di, C]
  w.Di = in_proj.size(0) / 2;
  const int64_t Di = w.Di;
  TORCH_CHECK(in_proj.sizes() == (c10::IntArrayRef{2 * Di, w.C}),
              "mssm_fused: in_proj.weight must be [2Di, C], got ", in_proj.sizes());
  TORCH_CHECK(p[4].dim() == 3 && p[4].size(2) == kTaps, "mssm_fused: conv1d must have ", kTaps,
              " taps, got ", p[4].sizes());
  w.w_all = torch::cat({in_proj, as(p[3])}, 0).contiguous();  // [3Di, C]
  w.conv_t = as(p[4]).reshape({Di, kTaps}).t().contiguous();  // [K, Di]
  w.conv_b = as(p[5]);
  w.single_t = as(p[6]).reshape({Di, kTaps}).t().contiguous();
  w.single_b = as(p[7]);
  // adapt_up [2Di, 1, K] with output o = 2g + e -> [2, K, Di]; bias [2Di] -> [2, Di].
  w.up_t = as(p[8]).reshape({Di, 2, kTaps}).permute({1, 2, 0}).contiguous();
  w.up_b = as(p[9]).reshape({Di, 2}).t().contiguous();
  // adapt_down [Di, 2, K] (output g reads 2g + e) -> [2, K, Di].
  w.down_t = as(p[10]).permute({1, 2, 0}).contiguous();
  w.down_b = as(p[11]);
  w.xproj = as(p[12]);  // [R + 2N, Di]
  w.dt_w = as(p[13]);   // [Di, R]
  w.dt_b = as(p[14]);
  w.R = w.dt_w.size(1);
  const torch::Tensor A_log = as(p[15]);  // [Di, N]
  w.N = A_log.size(1);
  TORCH_CHECK(w.xproj.sizes() == (c10::IntArrayRef{w.R + 2 * w.N, Di}),
              "mssm_fused: x_proj.weight must be [R + 2N, Di], got ", w.xproj.sizes());
  w.A = (-torch::exp(A_log)).contiguous();
  w.A_t = w.A.t().contiguous();
  w.D = as(p[16]);
  w.out_w = as(p[17]);  // [C, Di]
  // The projections of a padded row, LN(0) = beta (mssm.py pads with zeros before the norm).
  w.pad_x = w.w_all.narrow(0, 0, Di).mv(w.ln_b).contiguous();
  w.pad_lx = w.w_all.narrow(0, 2 * Di, Di).mv(w.ln_b).contiguous();
  return w;
}

torch::Tensor forward(const Weights& w, const MssmSequences& seq, const torch::Tensor& a,
                      Saved& saved) {
  TORCH_CHECK(a.dim() == 2 && a.size(0) == seq.n && a.size(1) == w.C, "mssm_fused: a must be [",
              seq.n, ", ", w.C, "], got ", a.sizes());
  TORCH_CHECK(a.scalar_type() == w.ln_w.scalar_type(), "mssm_fused: a is ", a.scalar_type(),
              ", the weights ", w.ln_w.scalar_type());
  saved.order = seq.order;
  if (a.scalar_type() == torch::kFloat64) return Fused<double>(w, seq).forward(a, saved);
  TORCH_CHECK(a.scalar_type() == torch::kFloat32, "mssm_fused: a must be float32 or float64, got ",
              a.scalar_type());
  return Fused<float>(w, seq).forward(a, saved);
}

std::vector<torch::Tensor> backward(const Weights& w, const MssmSequences& seq, const Saved& saved,
                                    const torch::Tensor& dout) {
  TORCH_CHECK(dout.dim() == 2 && dout.size(0) == seq.n && dout.size(1) == w.C,
              "mssm_fused: the output gradient must be [", seq.n, ", ", w.C, "], got ",
              dout.sizes());
  if (w.ln_w.scalar_type() == torch::kFloat64) return Fused<double>(w, seq).backward(saved, dout);
  return Fused<float>(w, seq).backward(saved, dout);
}

}  // namespace premamba::ops::mssm_train
