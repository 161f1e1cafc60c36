// Row-wise pieces the fused training ops share (mssm_train_cpu.cpp, mlp_train_cpu.cpp): the
// deterministic reduction over tasks, the LayerNorm forward and backward over point-major rows,
// and element-wise math (the engine's vector kernels for float32, libm for float64). Internal.
#pragma once

#include <ATen/Parallel.h>

#include <cmath>
#include <cstdint>
#include <vector>

#include "engine/kernels.hpp"

namespace premamba::ops::train_rows {

constexpr int64_t kRowTile = 256;  // rows per task: bounds independent of the thread count

template <class T>
inline T sigmoid(T x) {
  return T(1) / (T(1) + std::exp(-x));
}

/// y[i] = f(x[i]) for f 0: exp, 1: sigmoid, 2: SiLU, 3: softplus (threshold 20), 4: GELU (erf
/// form): the engine's vector math for float32 (engine/kernels.hpp, about 1 ulp, tested
/// against libm), libm for float64. x may be y.
inline void vmath(int f, const float* x, float* y, int64_t n) {
  engine::kernels().math(f, x, y, n);
}
inline void vmath(int f, const double* x, double* y, int64_t n) {
  for (int64_t i = 0; i < n; ++i) {
    const double v = x[i];
    switch (f) {
      case 0: y[i] = std::exp(v); break;
      case 1: y[i] = sigmoid(v); break;
      case 2: y[i] = v * sigmoid(v); break;
      case 3: y[i] = v > 20 ? v : std::log1p(std::exp(v)); break;
      default: y[i] = 0.5 * v * std::erfc(-v * M_SQRT1_2); break;
    }
  }
}

/// Runs body(task, partial) for every task in parallel, each partial a zeroed row of `width`,
/// then adds the rows in task order into `out` [width]: reductions independent of the thread
/// count.
template <class T, class Body>
void reduce_tasks(int64_t tasks, int64_t width, T* out, Body body) {
  std::vector<T> part(static_cast<size_t>(tasks * width), T(0));
  at::parallel_for(0, tasks, 1, [&](int64_t b, int64_t e) {
    for (int64_t i = b; i < e; ++i) body(i, part.data() + i * width);
  });
  for (int64_t i = 0; i < tasks; ++i)
    for (int64_t c = 0; c < width; ++c) out[c] += part[size_t(i * width + c)];
}

/// LayerNorm (biased variance, eps 1e-5, as torch) of rows x[rows[j]] (rows null: x[j]) for
/// j < n, C channels: xhat [n, C] normalised, rstd [n] 1 / sigma, h [n, C] = xhat gamma + beta.
template <class T>
void layer_norm_forward(const T* x, const int64_t* rows, int64_t n, int64_t C, const T* gamma,
                        const T* beta, T* xhat, T* rstd, T* h) {
  at::parallel_for(0, n, kRowTile, [&](int64_t j0, int64_t j1) {
    for (int64_t j = j0; j < j1; ++j) {
      const T* r = x + (rows ? rows[j] : j) * C;
      T mean = 0, var = 0;
      for (int64_t c = 0; c < C; ++c) mean += r[c];
      mean /= T(C);
      for (int64_t c = 0; c < C; ++c) var += (r[c] - mean) * (r[c] - mean);
      var /= T(C);
      const T rs = T(1) / std::sqrt(var + T(1e-5));
      rstd[j] = rs;
      for (int64_t c = 0; c < C; ++c) {
        const T xh = (r[c] - mean) * rs;
        xhat[j * C + c] = xh;
        h[j * C + c] = xh * gamma[c] + beta[c];
      }
    }
  });
}

/// The LayerNorm's backward for dh [n, C]: dx [n, C] (=), and dgamma_beta [2C] (+=: dgamma,
/// then dbeta), summed over fixed tiles in order.
template <class T>
void layer_norm_backward(const T* dh, const T* xhat, const T* rstd, int64_t n, int64_t C,
                         const T* gamma, T* dx, T* dgamma_beta) {
  const int64_t tiles = (n + kRowTile - 1) / kRowTile;
  reduce_tasks<T>(tiles, 2 * C, dgamma_beta, [&](int64_t t, T* part) {
    for (int64_t j = t * kRowTile; j < std::min(n, (t + 1) * kRowTile); ++j) {
      const T* dr = dh + j * C;
      const T* x = xhat + j * C;
      T m1 = 0, m2 = 0;
      for (int64_t c = 0; c < C; ++c) {
        const T gg = dr[c] * gamma[c];
        m1 += gg;
        m2 += gg * x[c];
        part[c] += dr[c] * x[c];
        part[C + c] += dr[c];
      }
      m1 /= T(C);
      m2 /= T(C);
      for (int64_t c = 0; c < C; ++c) dx[j * C + c] = rstd[j] * (dr[c] * gamma[c] - m1 - x[c] * m2);
    }
  });
}

}  // namespace premamba::ops::train_rows
