// The engine's kernels, written once over a GCC/Clang vector of W floats. Included by
// kernels_<isa>.cpp inside its own namespace with PM_W (floats per vector) and PM_NAME (the
// table's name) defined; every function is static, so each instruction set's copy is its own.
// Element-wise math is the tree's one fast float32 exp (common/fast_math.hpp, shared with the
// scan and the filters: about 1 ulp by Cody-Waite reduction and a degree-7 polynomial), softplus
// with the kernel's threshold 20, erf by a rational approximation (|error| < 2e-7), sigmoid / SiLU
// through exp.

constexpr int W = PM_W;
typedef float V __attribute__((vector_size(W * 4)));
typedef int32_t VI __attribute__((vector_size(W * 4)));

static inline V vload(const float* p) {
  V v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
static inline void vstore(float* p, V v) {
  std::memcpy(p, &v, sizeof v);
}
static inline V vset(float x) {
  return V{} + x;
}
static inline V vmin(V a, V b) {
  return a < b ? a : b;
}
static inline V vmax(V a, V b) {
  return a > b ? a : b;
}
static inline int64_t imin(int64_t a, int64_t b) {
  return a < b ? a : b;
}
static inline void zero_fill(float* p, int64_t n) {
  std::memset(p, 0, size_t(n) * sizeof(float));
}

static inline V vexp(V x) {
  // common/fast_math.hpp's exp_approx, the AVX-512 build with its rounding and scaling
  // instructions.
#if PM_W == 16 && defined(__AVX512F__)
  // AVX-512: round with vrndscaleps and scale with vscalefps: 14 operations instead of 17, the
  // same value. The clamps stay: above 88, inf would turn into NaN in vrecip's Newton step;
  // far below -87 the reduction loses r (exp(-1e30) would come out inf), and the results
  // between would be denormals, slow on some CPUs.
  x = vmax(vmin(x, vset(88.f)), vset(-87.f));
  const V kf = (V)_mm512_roundscale_ps((__m512)(x * vset(1.44269504088896341f)),
                                       _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  const V r = (x - kf * vset(0.693145751953125f)) - kf * vset(1.428606765330187e-06f);
  V p = vset(1.f / 5040.f);
  p = p * r + vset(1.f / 720.f);
  p = p * r + vset(1.f / 120.f);
  p = p * r + vset(1.f / 24.f);
  p = p * r + vset(1.f / 6.f);
  p = p * r + vset(0.5f);
  p = p * r + vset(1.f);
  p = p * r + vset(1.f);
  return (V)_mm512_scalef_ps((__m512)p, (__m512)kf);
#else
  return fastmath::exp_approx<V, VI>(x);
#endif
}
/// 1 / x to about 1 ulp: the hardware estimate (14 bits on AVX-512, 12 on AVX) refined by one
/// Newton step (r (2 - x r): 23+ bits), a plain division elsewhere. The activations below divide
/// once per element, and a vector division costs several FMAs' time.
static inline V vrecip(V x) {
#if PM_W == 16 && defined(__AVX512F__)
  const V r = (V)_mm512_maskz_rcp14_ps(__mmask16(0xFFFF), (__m512)x);
  return r * (vset(2.f) - x * r);
#elif PM_W == 8 && defined(__AVX__)
  const V r = (V)_mm256_rcp_ps((__m256)x);
  return r * (vset(2.f) - x * r);
#else
  return vset(1.f) / x;
#endif
}
static inline V vsigmoid(V x) {
  return vrecip(vset(1.f) + vexp(-x));
}
static inline V vsilu(V x) {
  return x * vrecip(vset(1.f) + vexp(-x));
}
/// log1p(v), v in [0, 1] (common/fast_math.hpp).
static inline V vlog1p_unit(V v) {
  return fastmath::log1p_unit(v);
}
static inline V vsoftplus(V x) {
  const V ax = vmax(x, -x);
  const V sp = vmax(x, V{}) + vlog1p_unit(vexp(-ax));
  return x > vset(20.f) ? x : sp;
}
/// erfc(a) for a >= 0: t exp(q(t) - a^2), t = 1 / (1 + a / 2), the Chebyshev-fitted erfc of
/// Numerical Recipes (erfcc; fractional error < 1.2e-7 everywhere).
static inline V verfc_pos(V a) {
  const V t = vrecip(vset(1.f) + vset(0.5f) * a);
  V p = vset(0.17087277f);
  p = p * t + vset(-0.82215223f);
  p = p * t + vset(1.48851587f);
  p = p * t + vset(-1.13520398f);
  p = p * t + vset(0.27886807f);
  p = p * t + vset(-0.18628806f);
  p = p * t + vset(0.09678418f);
  p = p * t + vset(0.37409196f);
  p = p * t + vset(1.00002368f);
  p = p * t + vset(-1.26551223f);
  return t * vexp(p - a * a);
}
/// GELU(x) = x Phi(x) = x erfc(-x / sqrt 2) / 2: for x < 0 straight from erfc (no cancellation
/// in the negative tail, where 1 + erf would lose every digit), else x (2 - erfc(x / sqrt 2)) / 2.
static inline V vgelu(V x) {
  const V a = vmax(x, -x) * vset(0.70710678118654752f);
  const V ec = verfc_pos(a);
  return vset(0.5f) * x * (x < V{} ? ec : vset(2.f) - ec);
}

// ---------------------------------------------------------------------------------------------
// Dense rows: register blocks of RB rows x NV vectors; the k loop innermost, so every output
// element sums its K products in order k = 0..K-1 after the bias (independent of the blocking).

template <int NV, int RB>
static inline void dense_block(const float* in, int64_t ldi, const DenseArgs& d, float* out,
                               int64_t ldo, int64_t c0, int64_t i) {
  V acc[RB][NV];
  for (int v = 0; v < NV; ++v) {
    const V b = d.bias ? vload(d.bias + c0 + v * W) : V{};
    for (int r = 0; r < RB; ++r) acc[r][v] = b;
  }
  for (int64_t k = 0; k < d.K; ++k) {
    V w[NV];
    for (int v = 0; v < NV; ++v) w[v] = vload(d.w + k * d.Np + c0 + v * W);
    for (int r = 0; r < RB; ++r) {
      const V a = vset(in[(i + r) * ldi + k]);
      for (int v = 0; v < NV; ++v) acc[r][v] += a * w[v];
    }
  }
  for (int r = 0; r < RB; ++r)
    for (int v = 0; v < NV; ++v) vstore(out + (i + r) * ldo + c0 + v * W, acc[r][v]);
}

template <int NV>
static void dense_cols(const float* in, int64_t ldi, const DenseArgs& d, float* out, int64_t ldo,
                       int64_t c0, int64_t m) {
  int64_t i = 0;
  for (; i + 4 <= m; i += 4) dense_block<NV, 4>(in, ldi, d, out, ldo, c0, i);
  for (; i < m; ++i) dense_block<NV, 1>(in, ldi, d, out, ldo, c0, i);
}

/// out[i, :Np] = bias + in[i, :K] W for i < m (out rows of stride ldo >= Np).
static void dense_padded(const float* in, int64_t ldi, const DenseArgs& d, float* out, int64_t ldo,
                         int64_t m) {
  constexpr int64_t kCols = 4 * W;
  for (int64_t c0 = 0; c0 < d.Np; c0 += kCols) {
    switch (imin(4, (d.Np - c0) / W)) {
      case 4: dense_cols<4>(in, ldi, d, out, ldo, c0, m); break;
      case 3: dense_cols<3>(in, ldi, d, out, ldo, c0, m); break;
      case 2: dense_cols<2>(in, ldi, d, out, ldo, c0, m); break;
      default: dense_cols<1>(in, ldi, d, out, ldo, c0, m); break;
    }
  }
}

/// Per-thread scratch that grows and is reused (no allocation once warm). Plain malloc, not
/// std::vector: a standard-library template instantiated here would be compiled for this
/// instruction set and could be the copy the linker keeps for the whole program.
struct Scratch {
  float* p[4] = {nullptr, nullptr, nullptr, nullptr};
  size_t n[4] = {0, 0, 0, 0};
  ~Scratch() {
    for (float* q : p) std::free(q);
  }
};
static float* scratch(int slot, size_t floats) {
  thread_local Scratch s;
  if (s.n[slot] < floats) {
    std::free(s.p[slot]);
    s.p[slot] = static_cast<float*>(std::malloc(floats * sizeof(float)));
    s.n[slot] = s.p[slot] ? floats : 0;
  }
  return s.p[slot];
}

/// Row-wise LayerNorm over C (biased variance, eps 1e-5, as torch). The sums run in 4 partial
/// sums (element c to partial c % 4, added in order), so that the row is not one long chain of
/// dependent additions.
static inline float sum4(const float* v, int64_t n) {
  float s[4] = {0.f, 0.f, 0.f, 0.f};
  int64_t c = 0;
  for (; c + 4 <= n; c += 4)
    for (int q = 0; q < 4; ++q) s[q] += v[c + q];
  for (; c < n; ++c) s[0] += v[c];
  return (s[0] + s[1]) + (s[2] + s[3]);
}
static inline void layer_norm_row(const float* x, int64_t C, const float* g, const float* b,
                                  float* out) {
  const float mean = sum4(x, C) / float(C);
  float d[4] = {0.f, 0.f, 0.f, 0.f};
  int64_t c = 0;
  for (; c + 4 <= C; c += 4)
    for (int q = 0; q < 4; ++q) d[q] += (x[c + q] - mean) * (x[c + q] - mean);
  for (; c < C; ++c) d[0] += (x[c] - mean) * (x[c] - mean);
  const float var = ((d[0] + d[1]) + (d[2] + d[3])) / float(C);
  const float rstd = 1.f / std::sqrt(var + 1e-5f);
  for (c = 0; c < C; ++c) out[c] = (x[c] - mean) * rstd * g[c] + b[c];
}

static constexpr int64_t kTile = 64;  // rows per scratch tile inside a kernel call

// ---------------------------------------------------------------------------------------------
// MS3M

static void mssm_project(const MssmParams& p, const MssmLayout& l, const float* feat,
                         MssmBuffers& buf, int64_t j0, int64_t j1) {
  const int64_t C = p.C, ld = 3 * p.Dp;
  float* h = scratch(0, size_t(kTile * C));  // [kTile, C]
  float* tmp = scratch(1, size_t(C));
  const DenseArgs d{p.w_in, nullptr, C, ld};
  for (int64_t t0 = j0; t0 < j1; t0 += kTile) {
    const int64_t m = imin(kTile, j1 - t0);
    for (int64_t i = 0; i < m; ++i) {
      const float* x = feat + l.order[t0 + i] * C;
      if (p.norm1_w) {
        layer_norm_row(x, C, p.norm1_w, p.norm1_b, tmp);
        x = tmp;
      }
      layer_norm_row(x, C, p.ln_w, p.ln_b, h + i * C);
    }
    dense_padded(h, C, d, buf.P + t0 * ld, ld, m);
  }
}

static void mssm_single(const MssmParams& p, const float* const* rows, int64_t r0, int64_t r1,
                        int64_t BT_L, const int64_t* out_row, float* SF, float* LF) {
  constexpr int K = MssmParams::K, H = K / 2;  // taps, half width (2)
  const int64_t Dp = p.Dp;
  const int64_t T = r1 - r0;
  // rk[q - r0]: the x | z | lx row of rank q, q in [r0 - 2H, r1 + 2H).
  const float* const* rk = rows + 2 * H;
  // a = SiLU(adapt_up(lx)) at ranks [r0 - H, r1 + H): even / odd outputs of each group.
  const int64_t TA = T + 2 * H;
  float* a = scratch(1, size_t(2 * TA * Dp));  // [2, TA, Dp]
  // The driver's rows are a chunk's, mostly in cache, but a window's ranks sit a few rows apart:
  // fetch a few ranks ahead.
  constexpr int64_t kAhead = 4;
  const auto prefetch_rank = [&](int64_t q) {
    if (q >= r1 + 2 * H) return;
    const float* base = rk[q - r0];
    for (int64_t c = 0; c < Dp; c += 16) {
      __builtin_prefetch(base + c);
      __builtin_prefetch(base + 2 * Dp + c);
    }
  };
  for (int64_t i = 0; i < TA; ++i) {
    const int64_t q = r0 - H + i;
    prefetch_rank(q + H + kAhead);
    float* ae = a + i * Dp;
    float* ao = a + (TA + i) * Dp;
    if (q < 0 || q >= BT_L) {  // the down convolution's own zero padding
      zero_fill(ae, Dp);
      zero_fill(ao, Dp);
      continue;
    }
    const float* in[K];
    for (int k = 0; k < K; ++k) in[k] = rk[q + k - H - r0] + 2 * Dp;
    for (int64_t c = 0; c < Dp; c += W) {
      V e = vload(p.up_b + c), o = vload(p.up_b + Dp + c);
      for (int k = 0; k < K; ++k) {
        const V x = vload(in[k] + c);
        e += vload(p.up_w + k * Dp + c) * x;
        o += vload(p.up_w + (K + k) * Dp + c) * x;
      }
      vstore(ae + c, vsilu(e));
      vstore(ao + c, vsilu(o));
    }
  }
  for (int64_t r = r0; r < r1; ++r) {
    const int64_t i = r - r0 + H;  // row of rank r in a
    float* sf = SF + out_row[r - r0] * Dp;
    float* lf = LF + out_row[r - r0] * Dp;
    const float* in[K];
    for (int k = 0; k < K; ++k) in[k] = rk[r + k - H - r0];
    const float* ae = a + (i - H) * Dp;
    const float* ao = a + (TA + i - H) * Dp;
    for (int64_t c = 0; c < Dp; c += W) {
      V s = vload(p.single_b + c), f = vload(p.down_b + c);
      for (int k = 0; k < K; ++k) {
        s += vload(p.single_w + k * Dp + c) * vload(in[k] + c);
        f += vload(p.down_w + k * Dp + c) * vload(ae + k * Dp + c);
        f += vload(p.down_w + (K + k) * Dp + c) * vload(ao + k * Dp + c);
      }
      vstore(sf + c, vsilu(s));
      vstore(lf + c, f);
    }
  }
}

static void mssm_gate(const MssmParams& p, const MssmLayout& l, MssmBuffers& buf, int64_t b,
                      int64_t j0, int64_t j1) {
  constexpr int K = MssmParams::K, H = K / 2;
  const int64_t Dp = p.Dp, ld = 3 * Dp, N = p.N, R = p.R;
  const int64_t lo = l.batch_begin[b], hi = l.batch_begin[b + 1];
  float* zero = scratch(0, size_t(Dp));
  zero_fill(zero, Dp);
  auto xrow = [&](int64_t j) -> const float* {  // multi row at position j of batch element b
    if (j >= lo && j < hi) return buf.P + j * ld;
    if (j >= hi && j - lo < l.L) return p.pad_x;  // padded multi row: LN(0) projected
    return zero;
  };
  float* xd = scratch(1, size_t(kTile * p.XPp));  // [kTile, XPp] x_dbl
  const DenseArgs dx{p.w_xproj, nullptr, p.Dp, p.XPp};
  for (int64_t t0 = j0; t0 < j1; t0 += kTile) {
    const int64_t m = imin(kTile, j1 - t0);
    for (int64_t j = t0; j < t0 + m; ++j) {
      const float* sf = buf.SF + j * Dp;
      float* u = buf.U + j * Dp;
      const float* in[K];
      for (int k = 0; k < K; ++k) in[k] = xrow(j + k - H);
      for (int64_t c = 0; c < Dp; c += W) {
        V mc = vload(p.conv_b + c);
        for (int k = 0; k < K; ++k) mc += vload(p.conv_w + k * Dp + c) * vload(in[k] + c);
        vstore(u + c, vsilu(vsigmoid(mc) * vload(sf + c) + mc));
      }
    }
    dense_padded(buf.U + t0 * Dp, Dp, dx, xd, p.XPp, m);
    for (int64_t i = 0; i < m; ++i) {
      const float* x = xd + i * p.XPp;
      float* dt = buf.DT + (t0 + i) * buf.ld_dt;
      for (int64_t c = 0; c < Dp; c += W) {
        V v = vload(p.b_dt + c);
        for (int64_t r = 0; r < R; ++r) v += vset(x[r]) * vload(p.w_dt + r * Dp + c);
        vstore(dt + c, vsoftplus(v));
      }
      std::memcpy(buf.BC + (t0 + i) * 2 * N, x + R, size_t(2 * N) * sizeof(float));
    }
  }
}

template <int NS>
static void scan_states(const MssmParams& p, MssmBuffers& buf, int64_t lo, int64_t hi, int64_t c0,
                        int64_t N, float* ckpt, float* state) {
  constexpr int kMax = NS > 0 ? NS : 64;
  const int64_t n_states = NS > 0 ? NS : N;
  const int64_t Dp = p.Dp, ld = 3 * Dp;
  V A[kMax], h[kMax];
  for (int64_t s = 0; s < n_states; ++s) {
    A[s] = vload(p.A + s * Dp + c0);
    h[s] = state ? vload(state + s * Dp + c0) : V{};
  }
  const V Dsk = vload(p.Dskip + c0);
  for (int64_t j = lo; j < hi; ++j) {
    float* u_row = buf.U + j * Dp + c0;
    const V dt = vload(buf.DT + j * buf.ld_dt + c0), u = vload(u_row);
    const V z = vload(buf.P + j * ld + Dp + c0);
    const float* Bj = buf.BC + j * 2 * N;
    const float* Cj = Bj + N;
    const V dtu = dt * u;
    if (ckpt && (j - lo) % kScanChunk == 0)
      for (int64_t s = 0; s < n_states; ++s)
        vstore(ckpt + (((j - lo) / kScanChunk) * N + s) * Dp + c0, h[s]);
    // y = D u + sum_s C_s h_s, in 4 partial sums (state s to partial s % 4, then added in
    // order): 4 short FMA chains per step instead of one of N.
    V y[4] = {Dsk * u, V{}, V{}, V{}};
    for (int64_t s = 0; s < n_states; ++s) {
      h[s] = vexp(dt * A[s]) * h[s] + dtu * vset(Bj[s]);
      y[s & 3] += vset(Cj[s]) * h[s];
    }
    const V ys = (y[0] + y[1]) + (y[2] + y[3]);
    vstore(u_row, ys * vsilu(z) + vload(buf.LF + j * Dp + c0));
  }
  if (state)
    for (int64_t s = 0; s < n_states; ++s) vstore(state + s * Dp + c0, h[s]);
}

static void mssm_scan(const MssmParams& p, const MssmLayout& l, MssmBuffers& buf, int64_t b,
                      int64_t c0) {
  const int64_t lo = l.batch_begin[b], hi = l.batch_begin[b + 1];
  float* ckpt = buf.ckpt ? buf.ckpt + buf.ckpt_begin[b] * p.N * p.Dp : nullptr;
  if (p.N == 16)
    scan_states<16>(p, buf, lo, hi, c0, 16, ckpt, nullptr);
  else
    scan_states<0>(p, buf, lo, hi, c0, p.N, ckpt, nullptr);
}

static void mssm_scan_rows(const MssmParams& p, MssmBuffers& buf, int64_t j0, int64_t j1,
                           int64_t c0, float* state) {
  if (p.N == 16)
    scan_states<16>(p, buf, j0, j1, c0, 16, nullptr, state);
  else
    scan_states<0>(p, buf, j0, j1, c0, p.N, nullptr, state);
}

static void mssm_output(const MssmParams& p, const MssmLayout& l, const MssmBuffers& buf,
                        const float* resid, float* out, int64_t j0, int64_t j1) {
  const int64_t C = p.C, Cp = p.Cp;
  float* o = scratch(0, size_t(kTile * Cp));
  const DenseArgs d{p.w_out, nullptr, p.Dp, Cp};
  for (int64_t t0 = j0; t0 < j1; t0 += kTile) {
    const int64_t m = imin(kTile, j1 - t0);
    dense_padded(buf.U + t0 * p.Dp, p.Dp, d, o, Cp, m);
    for (int64_t i = 0; i < m; ++i) {
      const int64_t pt = l.order[t0 + i];
      float* dst = out + pt * C;
      const float* src = o + i * Cp;
      if (resid) {
        const float* r = resid + pt * C;
        for (int64_t c = 0; c < C; ++c) dst[c] = r[c] + src[c];
      } else {
        std::memcpy(dst, src, size_t(C) * sizeof(float));
      }
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Block parts

static void cpe_tail(const float* conv_out, const float* feat, int64_t C, DenseArgs lin,
                     const float* ln_w, const float* ln_b, float* x, int64_t i0, int64_t i1) {
  const int64_t Cp = lin.Np;
  float* o = scratch(0, size_t(kTile * Cp));
  float* nrm = scratch(1, size_t(C));
  for (int64_t t0 = i0; t0 < i1; t0 += kTile) {
    const int64_t m = imin(kTile, i1 - t0);
    dense_padded(conv_out + t0 * C, C, lin, o, Cp, m);
    for (int64_t i = 0; i < m; ++i) {
      layer_norm_row(o + i * Cp, C, ln_w, ln_b, nrm);
      const float* f = feat + (t0 + i) * C;
      float* dst = x + (t0 + i) * C;
      for (int64_t c = 0; c < C; ++c) dst[c] = f[c] + nrm[c];
    }
  }
}

static void mlp(const float* x, int64_t C, const float* ln_w, const float* ln_b, DenseArgs fc1,
                DenseArgs fc2, float* out, int64_t i0, int64_t i1) {
  const int64_t Hp = fc1.Np, Cp = fc2.Np;
  float* h = scratch(0, size_t(kTile * C));
  float* g = scratch(1, size_t(kTile * Hp));
  float* o = scratch(2, size_t(kTile * Cp));
  for (int64_t t0 = i0; t0 < i1; t0 += kTile) {
    const int64_t m = imin(kTile, i1 - t0);
    for (int64_t i = 0; i < m; ++i) layer_norm_row(x + (t0 + i) * C, C, ln_w, ln_b, h + i * C);
    dense_padded(h, C, fc1, g, Hp, m);
    for (int64_t i = 0; i < m * Hp; i += W) vstore(g + i, vgelu(vload(g + i)));
    dense_padded(g, Hp, fc2, o, Cp, m);
    for (int64_t i = 0; i < m; ++i) {
      const float* xi = x + (t0 + i) * C;
      float* dst = out + (t0 + i) * C;
      for (int64_t c = 0; c < C; ++c) dst[c] = xi[c] + o[i * Cp + c];
    }
  }
}

/// Rows [i0, i1), output columns [c0, c0 + NV W). P partial sums over the input channels
/// (channel c goes to partial c % P, added in order 0..P-1 at the end) keep P * NV independent
/// FMA chains in flight when NV is small (C = 16 is one vector at W = 16).
template <int NV, int P>
static void sparse_conv_cols(const float* in, int64_t cin, const int32_t* nbr, const float* w,
                             const float* bias, int64_t cout, int64_t coutp, float* out, int64_t i0,
                             int64_t i1, int64_t c0) {
  constexpr int K = 27;
  for (int64_t i = i0; i < i1; ++i) {
    V acc[P][NV];
    for (int v = 0; v < NV; ++v) {
      acc[0][v] = bias ? vload(bias + c0 + v * W) : V{};
      for (int q = 1; q < P; ++q) acc[q][v] = V{};
    }
    const int32_t* row = nbr + i * K;
    for (int r = 0; r < K; ++r) {
      const int64_t src = row[r];
      if (src < 0) continue;
      const float* x = in + src * cin;
      const float* wr = w + int64_t(r) * cin * coutp + c0;
      int64_t c = 0;
      for (; c + P <= cin; c += P)
        for (int q = 0; q < P; ++q) {
          const V xb = vset(x[c + q]);
          for (int v = 0; v < NV; ++v) acc[q][v] += xb * vload(wr + (c + q) * coutp + v * W);
        }
      for (; c < cin; ++c) {
        const V xb = vset(x[c]);
        for (int v = 0; v < NV; ++v) acc[0][v] += xb * vload(wr + c * coutp + v * W);
      }
    }
    float tmp[NV * W];
    for (int v = 0; v < NV; ++v) {
      V a = acc[0][v];
      for (int q = 1; q < P; ++q) a += acc[q][v];
      vstore(tmp + v * W, a);
    }
    const int64_t n = imin(cout - c0, NV * W);
    std::memcpy(out + i * cout + c0, tmp, size_t(n) * sizeof(float));
  }
}

static void sparse_conv(const float* in, int64_t cin, const int32_t* nbr, const float* w,
                        const float* bias, int64_t cout, int64_t coutp, float* out, int64_t i0,
                        int64_t i1) {
  for (int64_t c0 = 0; c0 < coutp; c0 += 4 * W) {
    switch (imin(4, (coutp - c0) / W)) {
      case 4: sparse_conv_cols<4, 1>(in, cin, nbr, w, bias, cout, coutp, out, i0, i1, c0); break;
      case 3: sparse_conv_cols<3, 1>(in, cin, nbr, w, bias, cout, coutp, out, i0, i1, c0); break;
      case 2: sparse_conv_cols<2, 2>(in, cin, nbr, w, bias, cout, coutp, out, i0, i1, c0); break;
      default: sparse_conv_cols<1, 4>(in, cin, nbr, w, bias, cout, coutp, out, i0, i1, c0); break;
    }
  }
}

/// STDF (stdf.cpp): per position j of the serialized sequence,
///   s = GELU(stem(xytp)), a = GELU(tn_stem1(tn + 1)), b = GELU(tn_stem2(tn + 1)),
///   c = GELU(t_stem(t)), f = s + b + s a + s c, out = GELU(BN(stem_final(f))),
/// every conv k3 with zero padding at the sequence ends; f is recomputed on the 1-row halo of
/// the tile.
static void stdf(const StdfParams& p, const int64_t* order, int64_t n, const float* feat,
                 float* out, int64_t j0, int64_t j1) {
  const int64_t Cp = p.Cp, C = p.C;
  const int64_t lo = j0 - 1 < 0 ? 0 : j0 - 1, hi = j1 + 1 > n ? n : j1 + 1;
  float* f = scratch(0, size_t((j1 - j0 + 2) * Cp));  // rows j0 - 1 .. j1, zero outside [0, n)
  for (int64_t r = j0 - 1; r <= j1; ++r) {
    float* fr = f + (r - (j0 - 1)) * Cp;
    if (r < lo || r >= hi) {
      zero_fill(fr, Cp);
      continue;
    }
    float in[3][4], tn1[3], t[3];
    for (int k = 0; k < 3; ++k) {
      const int64_t q = r + k - 1;
      const bool ok = q >= 0 && q < n;
      const float* row = ok ? feat + order[q] * 5 : nullptr;
      for (int c = 0; c < 4; ++c) in[k][c] = ok ? row[c] : 0.f;
      tn1[k] = ok ? row[4] + 1.f : 0.f;
      t[k] = ok ? row[2] : 0.f;
    }
    float a = 0.f, cs = 0.f;
    for (int k = 0; k < 3; ++k) {
      a += p.tn1_w[k] * tn1[k];
      cs += p.t_w[k] * t[k];
    }
    float sc[2 * W] = {};
    sc[0] = a;
    sc[1] = cs;
    vstore(sc, vgelu(vload(sc)));  // the two scalar GELUs, in the vector code
    const V av = vset(sc[0]), cv = vset(sc[1]);
    for (int64_t o = 0; o < Cp; o += W) {
      V sv = V{}, bv = V{};
      for (int k = 0; k < 3; ++k) {
        for (int c = 0; c < 4; ++c) sv += vset(in[k][c]) * vload(p.stem_w + (k * 4 + c) * Cp + o);
        bv += vset(tn1[k]) * vload(p.tn2_w + k * Cp + o);
      }
      sv = vgelu(sv);
      bv = vgelu(bv);
      vstore(fr + o, sv + bv + sv * av + sv * cv);
    }
  }
  float* res = scratch(1, size_t(Cp));
  for (int64_t j = j0; j < j1; ++j) {
    const float* fr = f + (j - j0) * Cp;  // row j - 1 (f starts at row j0 - 1)
    for (int64_t o = 0; o < Cp; o += W) {
      V v = V{};
      for (int k = 0; k < 3; ++k)
        for (int64_t c = 0; c < C; ++c)
          v += vset(fr[k * Cp + c]) * vload(p.final_w + (k * C + c) * Cp + o);
      vstore(res + o, vgelu(v * vload(p.bn_scale + o) + vload(p.bn_shift + o)));
    }
    std::memcpy(out + order[j] * C, res, size_t(C) * sizeof(float));
  }
}

static void dense(const float* in, int64_t ldi, DenseArgs d, float* out, int64_t ldo, int64_t N,
                  int64_t i0, int64_t i1) {
  float* o = scratch(0, size_t(kTile * d.Np));
  for (int64_t t0 = i0; t0 < i1; t0 += kTile) {
    const int64_t m = imin(kTile, i1 - t0);
    dense_padded(in + t0 * ldi, ldi, d, o, d.Np, m);
    for (int64_t i = 0; i < m; ++i)
      std::memcpy(out + (t0 + i) * ldo, o + i * d.Np, size_t(N) * sizeof(float));
  }
}

/// y[i] = f(x[i]) for i < n, W at a time, a last partial vector through a zero-filled copy (no
/// read or write past n).
template <class F>
static inline void map_rows(const float* x, float* y, int64_t n, F f) {
  int64_t i = 0;
  for (; i + W <= n; i += W) vstore(y + i, f(vload(x + i)));
  if (i < n) {
    float in[W] = {}, res[W];
    const int64_t m = n - i;
    std::memcpy(in, x + i, size_t(m) * sizeof(float));
    vstore(res, f(vload(in)));
    std::memcpy(y + i, res, size_t(m) * sizeof(float));
  }
}

static void math(int f, const float* x, float* y, int64_t n) {
  map_rows(x, y, n, [f](V v) {
    switch (f) {
      case 0: return vexp(v);
      case 1: return vsigmoid(v);
      case 2: return vsilu(v);
      case 3: return vsoftplus(v);
      default: return vgelu(v);
    }
  });
}

// ---------------------------------------------------------------------------------------------
// Training: the selective scan's backward, one channel (ScanBwdRow), the states as lanes.
// Forward: h_t = a_t h_{t-1} + dt_t B_t u_t with a_t = exp(dt_t A), y_t = C_t h_t + D u_t.
// Backward in time with the adjoint g_t = C_t dy_t + a_{t+1} g_{t+1} (selective_scan.hpp).

typedef double VD __attribute__((vector_size(W * 8)));

/// Sum of the lanes, by halves in registers (a loop through memory stalls on store forwarding).
static inline float hsum(V v) {
#if PM_W == 16
  typedef float V8 __attribute__((vector_size(32)));
  typedef float V4 __attribute__((vector_size(16)));
  const V8 a = __builtin_shufflevector(v, v, 0, 1, 2, 3, 4, 5, 6, 7) +
               __builtin_shufflevector(v, v, 8, 9, 10, 11, 12, 13, 14, 15);
  const V4 b =
      __builtin_shufflevector(a, a, 0, 1, 2, 3) + __builtin_shufflevector(a, a, 4, 5, 6, 7);
#elif PM_W == 8
  typedef float V4 __attribute__((vector_size(16)));
  const V4 b =
      __builtin_shufflevector(v, v, 0, 1, 2, 3) + __builtin_shufflevector(v, v, 4, 5, 6, 7);
#else
  const V b = v;
#endif
  return (b[0] + b[2]) + (b[1] + b[3]);
}

/// y[t] = f(x[t] + bias), t < n, f = the identity (0), softplus (1) or sigmoid (2).
static void row_map(const float* x, float bias, int f, float* y, int64_t n) {
  map_rows(x, y, n, [bias, f](V v) {
    v += vset(bias);
    return f == 0 ? v : f == 1 ? vsoftplus(v) : vsigmoid(v);
  });
}

/// One channel, Np = NV W states (NV = 0: Np / W from the row, for any N). A constant NV (1-4:
/// the 16 states on every instruction set) keeps the adjoint carry and the dA sums in
/// registers, so that the only dependent chain of a step is carry -> g -> carry (two vector
/// ops); the per-step scalar functions (dt, softplus' sigmoid, sigmoid(z)) are computed for
/// every step at once, in vectors, before the recurrences.
template <int NV>
static void scan_bwd_row_states(ScanBwdRow& s) {
  const int64_t L = s.L, Np = s.Np;
  const float* __restrict u = s.u;
  const float* __restrict z = s.z;
  const float* __restrict dout = s.dout;
  const float* __restrict Bm = s.B;
  const float* __restrict Cm = s.C;
  float* __restrict h = s.h;
  float* __restrict a = s.a;
  float* __restrict dts = s.dts;
  float* __restrict ys = s.ys;
  float* __restrict sig_delta = s.sig_delta;
  float* __restrict sig_z = s.sig_z;
  float* __restrict dB = s.dB;
  float* __restrict dC = s.dC;
  float* __restrict du = s.du;
  float* __restrict ddelta = s.ddelta;
  float* __restrict dz = s.dz;
  const float skip = s.skip, bias = s.bias;
  const bool softplus = s.softplus;
  // Per vector of states v: A, the state, the adjoint carry and the dA sums. A constant NV
  // holds them in locals; NV = 0 in the row's work buffers (carry, dA) and h itself.
  const int nv = NV > 0 ? NV : int(Np / W);
  constexpr int kLocal = NV > 0 ? NV : 1;
  V A_l[kLocal], h_l[kLocal] = {}, carry_l[kLocal] = {};
  VD dA_l[kLocal] = {};
  for (int v = 0; v < kLocal; ++v) A_l[v] = vload(s.A + v * W);
  const auto A = [&](int v) { return NV > 0 ? A_l[v] : vload(s.A + v * W); };
  const auto carry = [&](int v) { return NV > 0 ? carry_l[v] : vload(s.carry + v * W); };
  const auto set_carry = [&](int v, V x) {
    if (NV > 0)
      carry_l[v] = x;
    else
      vstore(s.carry + v * W, x);
  };
  const auto add_dA = [&](int v, VD x) {
    if (NV > 0) {
      dA_l[v] += x;
    } else {
      VD acc;
      std::memcpy(&acc, s.dA + v * W, sizeof acc);
      acc += x;
      std::memcpy(s.dA + v * W, &acc, sizeof acc);
    }
  };
  if (NV == 0) {
    zero_fill(s.carry, Np);
    for (int64_t k = 0; k < Np; ++k) s.dA[k] = 0.0;
  }
  row_map(s.delta, bias, softplus ? 1 : 0, dts, L);
  if (softplus) row_map(s.delta, bias, 2, sig_delta, L);
  if (z) row_map(z, 0.f, 2, sig_z, L);
  for (int64_t t = 0; t < L; ++t) {
    const float dt = dts[t], ut = u[t];
    const V vdt = vset(dt), dtu = vset(dt * ut);
    V y = V{};
    for (int v = 0; v < nv; ++v) {
      const int64_t o = t * Np + v * W;
      const V at = vexp(vdt * A(v));
      const V prev = NV > 0 ? h_l[v] : t > 0 ? vload(h + o - Np) : V{};
      const V ht = at * prev + dtu * vload(Bm + o);
      if (NV > 0) h_l[v] = ht;
      vstore(a + o, at);
      vstore(h + o, ht);
      y += vload(Cm + o) * ht;
    }
    ys[t] = hsum(y) + skip * ut;
  }
  double dD = 0.0, dbias = 0.0;
  for (int64_t t = L - 1; t >= 0; --t) {
    const float ut = u[t], dt = dts[t];
    float dy = dout[t];
    if (z) {
      const float zt = z[t], sg = sig_z[t];
      dz[t] = dy * ys[t] * sg * (1.f + zt * (1.f - sg));
      dy *= zt * sg;
    }
    dD += double(dy) * double(ut);
    const V vdy = vset(dy), vdt = vset(dt), vu = vset(ut), dtu = vset(dt * ut);
    V gB = V{}, gdt = V{};
    for (int v = 0; v < nv; ++v) {
      const int64_t o = t * Np + v * W;
      const V at = vload(a + o), Bt = vload(Bm + o);
      const V prev = t > 0 ? vload(h + o - Np) : V{};
      const V g = vload(Cm + o) * vdy + carry(v);  // dL/dh_t
      vstore(dC + o, vload(dC + o) + vload(h + o) * vdy);
      vstore(dB + o, vload(dB + o) + g * dtu);
      gB += g * Bt;
      const V gap = g * at * prev;
      gdt += gap * A(v) + g * Bt * vu;
      add_dA(v, __builtin_convertvector(gap * vdt, VD));
      set_carry(v, at * g);
    }
    du[t] = skip * dy + dt * hsum(gB);
    const float ddt = hsum(gdt);
    // softplus' derivative is the sigmoid; above the threshold softplus is the identity.
    const float draw = softplus && s.delta[t] + bias <= 20.f ? ddt * sig_delta[t] : ddt;
    ddelta[t] = draw;
    dbias += double(draw);
  }
  if (NV > 0)
    for (int v = 0; v < NV; ++v)
      for (int i = 0; i < W; ++i) s.dA[v * W + i] = dA_l[v][i];
  s.dD = dD;
  s.dbias = dbias;
}

static void scan_bwd_row(ScanBwdRow& s) {
  switch (s.Np / W) {
    case 1: return scan_bwd_row_states<1>(s);
    case 2: return scan_bwd_row_states<2>(s);
    case 3: return scan_bwd_row_states<3>(s);
    case 4: return scan_bwd_row_states<4>(s);
    default: return scan_bwd_row_states<0>(s);
  }
}

// ---------------------------------------------------------------------------------------------
// Training: the selective scan's backward over point-major rows (ScanBwdRows), W channels as
// the lanes and the 16 states as independent chains. A first pass keeps the states at the start
// of every chunk of kScanChunk steps; then, chunk by chunk from the last, the chunk's states and
// exp(dt A) are recomputed into a few KiB that stay in L1 / L2 and the adjoint runs back through
// them. (The per-channel kernel above keeps [L, 16] rows of both, which go through L3 at training
// lengths, and has one dependent chain per step.)

/// Lane i of bit-reversed position i (log2 W bits): the order fold_levels leaves its sums in.
static constexpr int bitrev_lane(int i) {
  int r = 0;
  for (int b = 1; b < W; b <<= 1, i >>= 1) r = (r << 1) | (i & 1);
  return r;
}
/// Lane i of the folded pair (x, y) at half-width H: blocks of H lanes alternate between x's and
/// y's blocks of 2H, each folded in two (its lower half plus its upper half).
static constexpr int fold_lane(int H, int i) {
  return 2 * H * (i / H / 2) + i % H + (i / H % 2 ? W : 0);
}
template <int H, size_t... I>
static inline V fold_pair(V x, V y, std::index_sequence<I...>) {
  return __builtin_shufflevector(x, y, fold_lane(H, int(I))...) +
         __builtin_shufflevector(x, y, (fold_lane(H, int(I)) + H)...);
}
template <int H>
static inline void fold_levels(V* p, int count) {
  for (int i = 0; i < count / 2; ++i)
    p[i] = fold_pair<H>(p[2 * i], p[2 * i + 1], std::make_index_sequence<W>{});
  if constexpr (H > 1) fold_levels<H / 2>(p, count / 2);
}
/// The lane sums of W vectors as one vector: lane i = the sum of p[bitrev_lane(i)]'s lanes
/// (so a caller that stores the vector of quantity q at p[bitrev_lane(q)] gets q's sum in lane
/// q). W - 1 folds of two shuffles and an add instead of W horizontal sums. Overwrites p.
static inline V sum_lanes(V* p) {
  fold_levels<W / 2>(p, W);
  return p[0];
}

static void scan_bwd_rows(const ScanBwdRows& s, int64_t lo, int64_t hi, int64_t c0,
                          const ScanBwdRowsTask& task) {
  constexpr int NS = int(kScanStates), K = int(kScanChunk), G = NS / W > 0 ? NS / W : 1;
  static_assert(NS % W == 0, "the states fill whole vectors");
  const int64_t len = hi - lo, chunks = (len + K - 1) / K, ld = s.ld;
  float* own = task.work;             // [chunks, NS, W] the states before each chunk
  float* hc = own + chunks * NS * W;  // [K, NS, W] the chunk's states
  float* ac = hc + K * NS * W;        // [K, NS, W] the chunk's exp(dt A)
  float* yc = ac + K * NS * W;        // [K, W] y before the gate
  float* dtc = yc + K * W;            // [K, W] dt
  V A[NS];
  for (int q = 0; q < NS; ++q) A[q] = vload(s.A + q * s.ld_A + c0);
  const V bias = vload(s.bias + c0), skip = vload(s.skip + c0);
  // The states at every chunk start: the forward's, or from one more pass of its recurrence.
  const float* ckpt = task.ckpt ? task.ckpt : own;
  const int64_t ld_ck = task.ckpt ? task.ld_ckpt : W;
  if (!task.ckpt) {
    V h[NS] = {};
    for (int64_t t = 0; t < len; ++t) {
      const int64_t j = lo + t;
      if (t % K == 0)
        for (int q = 0; q < NS; ++q) vstore(own + ((t / K) * NS + q) * W, h[q]);
      const V dt = vsoftplus(vload(s.delta + j * ld + c0) + bias);
      const V dtu = dt * vload(s.u + j * ld + c0);
      const float* Bj = s.BC + j * s.ld_bc;
      for (int q = 0; q < NS; ++q) h[q] = vexp(dt * A[q]) * h[q] + dtu * vset(Bj[q]);
    }
  }
  V carry[NS] = {};
  double dA[NS * W] = {}, dD[W] = {}, dbias[W] = {};
  for (int64_t c = chunks - 1; c >= 0; --c) {
    const int64_t t0 = c * K, steps = imin(K, len - t0);
    // The chunk's states, exp(dt A), dt and y, recomputed from its checkpoint.
    {
      V h[NS];
      for (int q = 0; q < NS; ++q) h[q] = vload(ckpt + (c * NS + q) * ld_ck);
      for (int64_t k = 0; k < steps; ++k) {
        const int64_t j = lo + t0 + k;
        const V u = vload(s.u + j * ld + c0);
        const V dt = vsoftplus(vload(s.delta + j * ld + c0) + bias);
        const V dtu = dt * u;
        const float* Bj = s.BC + j * s.ld_bc;
        const float* Cj = Bj + NS;
        V y[4] = {skip * u, V{}, V{}, V{}};
        for (int q = 0; q < NS; ++q) {
          const V a = vexp(dt * A[q]);
          h[q] = a * h[q] + dtu * vset(Bj[q]);
          vstore(ac + (k * NS + q) * W, a);
          vstore(hc + (k * NS + q) * W, h[q]);
          y[q & 3] += vset(Cj[q]) * h[q];
        }
        vstore(yc + k * W, (y[0] + y[1]) + (y[2] + y[3]));
        vstore(dtc + k * W, dt);
      }
    }
    V dA_c[NS] = {}, dD_c = V{}, dbias_c = V{};
    for (int64_t k = steps - 1; k >= 0; --k) {
      const int64_t j = lo + t0 + k;
      const V u = vload(s.u + j * ld + c0), dt = vload(dtc + k * W);
      const V z = vload(s.z + j * s.ld_z + c0), sg = vsigmoid(z), dy0 = vload(s.dout + j * ld + c0);
      vstore(s.dz + j * s.ld_z + c0,
             dy0 * vload(yc + k * W) * sg * (vset(1.f) + z * (vset(1.f) - sg)));
      const V dy = dy0 * z * sg;  // the gradient of y
      dD_c += dy * u;
      const V dtu = dt * u;
      const float* Bj = s.BC + j * s.ld_bc;
      const float* Cj = Bj + NS;
      const float* prev = k > 0 ? hc + (k - 1) * NS * W : ckpt + c * NS * ld_ck;
      const int64_t ld_prev = k > 0 ? W : ld_ck;
      V gB = V{}, gdt = V{};
      float* dBC = task.dBC + (t0 + k) * 2 * NS;
      for (int grp = 0; grp < G; ++grp) {
        V pb[W], pc[W];  // per state of the group: g dt u and h dy, summed over the lanes below
        for (int i = 0; i < W; ++i) {
          const int q = grp * W + i, slot = bitrev_lane(i);
          const V ht = vload(hc + (k * NS + q) * W), at = vload(ac + (k * NS + q) * W);
          const V g = vset(Cj[q]) * dy + carry[q];  // dL/dh_t
          pc[slot] = ht * dy;
          pb[slot] = g * dtu;
          gB += g * vset(Bj[q]);
          const V gap = g * at * vload(prev + q * ld_prev);
          gdt += gap * A[q];
          dA_c[q] += gap * dt;
          carry[q] = at * g;
        }
        vstore(dBC + grp * W, sum_lanes(pb));
        vstore(dBC + NS + grp * W, sum_lanes(pc));
      }
      vstore(s.du + j * ld + c0, skip * dy + dt * gB);
      // softplus' derivative is the sigmoid; above the threshold softplus is the identity.
      const V x = vload(s.delta + j * ld + c0) + bias, ddt = gdt + u * gB;
      const V dd = x > vset(20.f) ? ddt : ddt * vsigmoid(x);
      vstore(s.ddelta + j * ld + c0, dd);
      dbias_c += dd;
    }
    // The chunk's sums into double (each over at most K steps in float32).
    for (int i = 0; i < W; ++i) {
      for (int q = 0; q < NS; ++q) dA[q * W + i] += double(dA_c[q][i]);
      dD[i] += double(dD_c[i]);
      dbias[i] += double(dbias_c[i]);
    }
  }
  std::memcpy(task.dA, dA, sizeof dA);
  std::memcpy(task.dD, dD, sizeof dD);
  std::memcpy(task.dbias, dbias, sizeof dbias);
}

template <int NV>
static void outer_tile(const float* G, int64_t coutq, const float* X, int64_t cinp, int64_t m,
                       double* tot, int64_t o0, int64_t c0) {
  constexpr int RB = 4;
  V acc[RB][NV] = {};
  for (int64_t k = 0; k < m; ++k) {
    V x[NV];
    for (int v = 0; v < NV; ++v) x[v] = vload(X + k * cinp + c0 + v * W);
    for (int o = 0; o < RB; ++o) {
      const V gb = vset(G[k * coutq + o0 + o]);
      for (int v = 0; v < NV; ++v) acc[o][v] += gb * x[v];
    }
  }
  for (int o = 0; o < RB; ++o)
    for (int v = 0; v < NV; ++v) {
      VD t;
      double* dst = tot + (o0 + o) * cinp + c0 + v * W;
      std::memcpy(&t, dst, sizeof t);
      t += __builtin_convertvector(acc[o][v], VD);
      std::memcpy(dst, &t, sizeof t);
    }
}

static void outer_accumulate(const float* G, int64_t coutq, const float* X, int64_t cinp, int64_t m,
                             double* tot) {
  for (int64_t o0 = 0; o0 < coutq; o0 += 4)
    for (int64_t c0 = 0; c0 < cinp; c0 += 4 * W) {
      switch (imin(4, (cinp - c0) / W)) {
        case 4: outer_tile<4>(G, coutq, X, cinp, m, tot, o0, c0); break;
        case 3: outer_tile<3>(G, coutq, X, cinp, m, tot, o0, c0); break;
        case 2: outer_tile<2>(G, coutq, X, cinp, m, tot, o0, c0); break;
        default: outer_tile<1>(G, coutq, X, cinp, m, tot, o0, c0); break;
      }
    }
}

// The single-window phase in training (SinglePhase; the definition is ops/mssm_single_ref.cpp,
// the same sums in the same order). The sums stay in registers per channel vector, over the taps
// in the forward and over a task's ranks for the weight gradients (the definition's loops load
// and store them once per rank and tap).
static inline const float* single_rank_row(const SinglePhase& a, int64_t q, int64_t col) {
  if (q < 0 || q >= a.BT_L) return nullptr;
  if (q < a.cnt) return a.P + a.pos[q] * 3 * a.Di + col * a.Di;
  return col == 0 ? a.pad_x : a.pad_lx;
}

static void single_fwd_up(const SinglePhase& a, int64_t r0, int64_t r1) {
  constexpr int K = MssmParams::K, H = K / 2;
  const int64_t Di = a.Di;
  for (int64_t r = r0; r < r1; ++r) {
    const float* in[K];
    for (int k = 0; k < K; ++k) in[k] = single_rank_row(a, r + k - H, 2);
    for (int64_t c = 0; c < Di; c += W) {
      V e = vload(a.up_b + c), o = vload(a.up_b + Di + c);
      for (int k = 0; k < K; ++k)
        if (in[k]) {
          const V x = vload(in[k] + c);
          e += vload(a.up_t + k * Di + c) * x;
          o += vload(a.up_t + (K + k) * Di + c) * x;
        }
      vstore(a.uppre + r * 2 * Di + c, e);
      vstore(a.uppre + r * 2 * Di + Di + c, o);
      vstore(a.upa + r * 2 * Di + c, vsilu(e));
      vstore(a.upa + r * 2 * Di + Di + c, vsilu(o));
    }
  }
}

static void single_fwd_out(const SinglePhase& a, int64_t r0, int64_t r1) {
  constexpr int K = MssmParams::K, H = K / 2;
  const int64_t Di = a.Di;
  for (int64_t r = r0; r < r1; ++r) {
    const int64_t j = a.pos[r];
    const float* in[K];
    const float* u[K];
    for (int k = 0; k < K; ++k) {
      in[k] = single_rank_row(a, r + k - H, 0);
      const int64_t q = r + k - H;
      u[k] = q >= 0 && q < a.rows ? a.upa + q * 2 * Di : nullptr;
    }
    for (int64_t c = 0; c < Di; c += W) {
      V s = vload(a.single_b + c), l = vload(a.down_b + c);
      for (int k = 0; k < K; ++k) {
        if (in[k]) s += vload(a.single_t + k * Di + c) * vload(in[k] + c);
        if (u[k]) {
          l += vload(a.down_t + k * Di + c) * vload(u[k] + c);
          l += vload(a.down_t + (K + k) * Di + c) * vload(u[k] + Di + c);
        }
      }
      vstore(a.sfpre + j * Di + c, s);
      vstore(a.lf + j * Di + c, l);
    }
  }
}

static void single_bwd_up(const SinglePhase& a, int64_t r0, int64_t r1, float* d_up_t,
                          float* d_up_b) {
  constexpr int K = MssmParams::K, H = K / 2;
  const int64_t Di = a.Di;
  for (int64_t c = 0; c < Di; c += W) {
    V wd[2][K], gt[2][K], gb[2];
    for (int e = 0; e < 2; ++e) {
      gb[e] = V{};
      for (int k = 0; k < K; ++k) {
        wd[e][k] = vload(a.down_t + (e * K + k) * Di + c);
        gt[e][k] = V{};
      }
    }
    for (int64_t r = r0; r < r1; ++r) {
      V o[2] = {V{}, V{}};
      for (int k = 0; k < K; ++k) {
        const int64_t ro = r - k + H;
        if (ro < 0 || ro >= a.cnt) continue;
        const V gl = vload(a.dyl + a.pos[ro] * Di + c);
        o[0] += wd[0][k] * gl;
        o[1] += wd[1][k] * gl;
      }
      for (int e = 0; e < 2; ++e) {
        const V pre = vload(a.uppre + (r * 2 + e) * Di + c);
        const V sg = vsigmoid(pre);
        o[e] *= sg * (vset(1.f) + pre * (vset(1.f) - sg));
        vstore(a.dup + (r * 2 + e) * Di + c, o[e]);
        gb[e] += o[e];
      }
      for (int k = 0; k < K; ++k)
        if (const float* lx = single_rank_row(a, r + k - H, 2)) {
          const V x = vload(lx + c);
          gt[0][k] += o[0] * x;
          gt[1][k] += o[1] * x;
        }
    }
    for (int e = 0; e < 2; ++e) {
      vstore(d_up_b + e * Di + c, vload(d_up_b + e * Di + c) + gb[e]);
      for (int k = 0; k < K; ++k) {
        float* t = d_up_t + (e * K + k) * Di + c;
        vstore(t, vload(t) + gt[e][k]);
      }
    }
  }
}

static void single_bwd_input(const SinglePhase& a, int64_t q0, int64_t q1, float* d_pad_x,
                             float* d_pad_lx) {
  constexpr int K = MssmParams::K, H = K / 2;
  const int64_t Di = a.Di;
  for (int64_t q = q0; q < q1; ++q) {
    const bool real = q < a.cnt;
    float* dx = real ? a.dP + a.pos[q] * 3 * Di : d_pad_x;
    float* dlx = real ? a.dP + a.pos[q] * 3 * Di + 2 * Di : d_pad_lx;
    const float* gs[K];
    const float* gu[K];
    for (int k = 0; k < K; ++k) {
      const int64_t ro = q - k + H;
      gs[k] = ro >= 0 && ro < a.cnt ? a.dsf + a.pos[ro] * Di : nullptr;
      gu[k] = ro >= 0 && ro < a.rows ? a.dup + ro * 2 * Di : nullptr;
    }
    for (int64_t c = 0; c < Di; c += W) {
      V x = vload(dx + c), l = real ? V{} : vload(dlx + c);
      for (int k = 0; k < K; ++k) {
        if (gs[k]) x += vload(a.single_t + k * Di + c) * vload(gs[k] + c);
        if (gu[k]) {
          l += vload(a.up_t + k * Di + c) * vload(gu[k] + c);
          l += vload(a.up_t + (K + k) * Di + c) * vload(gu[k] + Di + c);
        }
      }
      vstore(dx + c, x);
      vstore(dlx + c, l);
    }
  }
}

static void single_bwd_weights(const SinglePhase& a, int64_t r0, int64_t r1, float* d_single_t,
                               float* d_single_b, float* d_down_t, float* d_down_b) {
  constexpr int K = MssmParams::K, H = K / 2;
  const int64_t Di = a.Di;
  for (int64_t c = 0; c < Di; c += W) {
    V st[K], dt[2][K], sb = V{}, db = V{};
    for (int k = 0; k < K; ++k) st[k] = dt[0][k] = dt[1][k] = V{};
    for (int64_t r = r0; r < r1; ++r) {
      const int64_t j = a.pos[r];
      const V gs = vload(a.dsf + j * Di + c), gl = vload(a.dyl + j * Di + c);
      for (int k = 0; k < K; ++k) {
        if (const float* x = single_rank_row(a, r + k - H, 0)) st[k] += gs * vload(x + c);
        const int64_t q = r + k - H;
        if (q < 0 || q >= a.rows) continue;
        const float* u = a.upa + q * 2 * Di + c;
        dt[0][k] += gl * vload(u);
        dt[1][k] += gl * vload(u + Di);
      }
      sb += gs;
      db += gl;
    }
    for (int k = 0; k < K; ++k) {
      float* t = d_single_t + k * Di + c;
      vstore(t, vload(t) + st[k]);
      for (int e = 0; e < 2; ++e) {
        float* u = d_down_t + (e * K + k) * Di + c;
        vstore(u, vload(u) + dt[e][k]);
      }
    }
    vstore(d_single_b + c, vload(d_single_b + c) + sb);
    vstore(d_down_b + c, vload(d_down_b + c) + db);
  }
}

static constexpr KernelTable table = {PM_NAME,
                                      W,
                                      mssm_project,
                                      mssm_single,
                                      mssm_gate,
                                      mssm_scan,
                                      mssm_scan_rows,
                                      mssm_output,
                                      cpe_tail,
                                      mlp,
                                      sparse_conv,
                                      stdf,
                                      dense,
                                      math,
                                      scan_bwd_row,
                                      scan_bwd_rows,
                                      outer_accumulate,
                                      single_fwd_up,
                                      single_fwd_out,
                                      single_bwd_up,
                                      single_bwd_input,
                                      single_bwd_weights};
