// The single-window phase (mssm_single_ref.hpp) and its gradients:
//   sf = conv1d_single(x),  lf = adapt_down(SiLU(adapt_up(lx)))
// over each window's sequence of ranks, every convolution depthwise with K = 5 taps and 'same'
// padding 2, adapt_up giving 2 outputs per channel (PRE_Mamba.py's MS3M local path).
#include "ops/mssm_single_ref.hpp"

#include <vector>

#include "ops/train_rows.hpp"

namespace premamba::ops {

namespace {

constexpr int64_t K = 5, H = 2;

/// Row of rank q (column block col of P's 3Di): a real row, the padded row, or null for the
/// zero padding outside [0, BT_L).
template <class T>
const T* rank_row(const engine::SinglePhaseT<T>& a, int64_t q, int col) {
  if (q < 0 || q >= a.BT_L) return nullptr;
  if (q < a.cnt) return a.P + a.pos[q] * 3 * a.Di + col * a.Di;
  return col == 0 ? a.pad_x : a.pad_lx;
}

}  // namespace

template <class T>
void single_fwd_up_ref(const engine::SinglePhaseT<T>& a, int64_t r0, int64_t r1) {
  const int64_t Di = a.Di;
  for (int64_t r = r0; r < r1; ++r) {
    T* o = a.uppre + r * 2 * Di;  // [2, Di]
    for (int64_t c = 0; c < 2 * Di; ++c) o[c] = a.up_b[c];
    for (int64_t k = 0; k < K; ++k)
      if (const T* lx = rank_row(a, r + k - H, 2))
        for (int64_t e = 0; e < 2; ++e)
          for (int64_t d = 0; d < Di; ++d) o[e * Di + d] += a.up_t[(e * K + k) * Di + d] * lx[d];
    train_rows::vmath(2, o, a.upa + r * 2 * Di, 2 * Di);
  }
}

template <class T>
void single_fwd_out_ref(const engine::SinglePhaseT<T>& a, int64_t r0, int64_t r1) {
  const int64_t Di = a.Di;
  for (int64_t r = r0; r < r1; ++r) {
    const int64_t j = a.pos[r];
    T* s = a.sfpre + j * Di;
    T* l = a.lf + j * Di;
    for (int64_t d = 0; d < Di; ++d) {
      s[d] = a.single_b[d];
      l[d] = a.down_b[d];
    }
    for (int64_t k = 0; k < K; ++k) {
      if (const T* x = rank_row(a, r + k - H, 0))
        for (int64_t d = 0; d < Di; ++d) s[d] += a.single_t[k * Di + d] * x[d];
      const int64_t q = r + k - H;
      if (q < 0 || q >= a.rows) continue;
      const T* u = a.upa + q * 2 * Di;
      for (int64_t e = 0; e < 2; ++e)
        for (int64_t d = 0; d < Di; ++d) l[d] += a.down_t[(e * K + k) * Di + d] * u[e * Di + d];
    }
  }
}

template <class T>
void single_bwd_up_ref(const engine::SinglePhaseT<T>& a, int64_t r0, int64_t r1, T* d_up_t,
                       T* d_up_b) {
  const int64_t Di = a.Di;
  std::vector<T> sig(static_cast<size_t>(2 * Di));
  for (int64_t r = r0; r < r1; ++r) {
    const T* pre = a.uppre + r * 2 * Di;
    T* o = a.dup + r * 2 * Di;
    for (int64_t c = 0; c < 2 * Di; ++c) o[c] = 0;
    for (int64_t k = 0; k < K; ++k) {  // adapt_down's outputs that read this row
      const int64_t ro = r - k + H;
      if (ro < 0 || ro >= a.cnt) continue;
      const T* gl = a.dyl + a.pos[ro] * Di;
      for (int64_t e = 0; e < 2; ++e)
        for (int64_t d = 0; d < Di; ++d) o[e * Di + d] += a.down_t[(e * K + k) * Di + d] * gl[d];
    }
    train_rows::vmath(1, pre, sig.data(), 2 * Di);  // SiLU' = s (1 + x (1 - s))
    for (int64_t c = 0; c < 2 * Di; ++c)
      o[c] *= sig[size_t(c)] * (T(1) + pre[c] * (T(1) - sig[size_t(c)]));
    for (int64_t c = 0; c < 2 * Di; ++c) d_up_b[c] += o[c];
    for (int64_t k = 0; k < K; ++k)
      if (const T* lx = rank_row(a, r + k - H, 2))
        for (int64_t e = 0; e < 2; ++e)
          for (int64_t d = 0; d < Di; ++d) d_up_t[(e * K + k) * Di + d] += o[e * Di + d] * lx[d];
  }
}

template <class T>
void single_bwd_input_ref(const engine::SinglePhaseT<T>& a, int64_t q0, int64_t q1, T* d_pad_x,
                          T* d_pad_lx) {
  const int64_t Di = a.Di;
  for (int64_t q = q0; q < q1; ++q) {
    const bool real = q < a.cnt;
    T* dx = real ? a.dP + a.pos[q] * 3 * Di : d_pad_x;
    T* dlx = real ? a.dP + a.pos[q] * 3 * Di + 2 * Di : d_pad_lx;
    if (real)
      for (int64_t d = 0; d < Di; ++d) dlx[d] = 0;
    for (int64_t k = 0; k < K; ++k) {
      const int64_t ro = q - k + H;  // the outputs that read row q
      if (ro >= 0 && ro < a.cnt) {
        const T* gs = a.dsf + a.pos[ro] * Di;
        for (int64_t d = 0; d < Di; ++d) dx[d] += a.single_t[k * Di + d] * gs[d];
      }
      if (ro >= 0 && ro < a.rows) {
        const T* gu = a.dup + ro * 2 * Di;
        for (int64_t e = 0; e < 2; ++e)
          for (int64_t d = 0; d < Di; ++d) dlx[d] += a.up_t[(e * K + k) * Di + d] * gu[e * Di + d];
      }
    }
  }
}

template <class T>
void single_bwd_weights_ref(const engine::SinglePhaseT<T>& a, int64_t r0, int64_t r1, T* d_single_t,
                            T* d_single_b, T* d_down_t, T* d_down_b) {
  const int64_t Di = a.Di;
  for (int64_t r = r0; r < r1; ++r) {
    const int64_t j = a.pos[r];
    const T* gs = a.dsf + j * Di;
    const T* gl = a.dyl + j * Di;
    for (int64_t k = 0; k < K; ++k) {
      if (const T* x = rank_row(a, r + k - H, 0))
        for (int64_t d = 0; d < Di; ++d) d_single_t[k * Di + d] += gs[d] * x[d];
      const int64_t q = r + k - H;
      if (q < 0 || q >= a.rows) continue;
      const T* u = a.upa + q * 2 * Di;
      for (int64_t e = 0; e < 2; ++e)
        for (int64_t d = 0; d < Di; ++d) d_down_t[(e * K + k) * Di + d] += gl[d] * u[e * Di + d];
    }
    for (int64_t d = 0; d < Di; ++d) {
      d_single_b[d] += gs[d];
      d_down_b[d] += gl[d];
    }
  }
}

#define PREMAMBA_SINGLE_BWD(T)                                                                     \
  template void single_fwd_up_ref<T>(const engine::SinglePhaseT<T>&, int64_t, int64_t);            \
  template void single_fwd_out_ref<T>(const engine::SinglePhaseT<T>&, int64_t, int64_t);           \
  template void single_bwd_up_ref<T>(const engine::SinglePhaseT<T>&, int64_t, int64_t, T*, T*);    \
  template void single_bwd_input_ref<T>(const engine::SinglePhaseT<T>&, int64_t, int64_t, T*, T*); \
  template void single_bwd_weights_ref<T>(const engine::SinglePhaseT<T>&, int64_t, int64_t, T*,    \
                                          T*, T*, T*);
PREMAMBA_SINGLE_BWD(float)
PREMAMBA_SINGLE_BWD(double)
#undef PREMAMBA_SINGLE_BWD

}  // namespace premamba::ops
