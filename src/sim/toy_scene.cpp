#include "premamba/toy_scene.hpp"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <random>

namespace premamba {

EventBuffer toy_rain_scene(const ToySceneOptions& o) {
  std::mt19937_64 rng(o.seed);
  std::uniform_real_distribution<double> U(0.0, 1.0);
  const int W = o.geometry.width, H = o.geometry.height;
  const double T = double(o.duration_us);
  EventBuffer ev;
  ev.geometry = o.geometry;
  auto emit = [&](double x, double y, double t, int p, int8_t label) {
    const int xi = int(std::floor(x)), yi = int(std::floor(y));
    if (xi < 0 || yi < 0 || xi >= W || yi >= H || t < 0 || t >= T) return;
    ev.push_back(uint16_t(xi), uint16_t(yi), int64_t(t), uint8_t(p));
    ev.label.push_back(label);
  };
  // Blocks sliding horizontally: each column crossing of a vertical edge fires along the edge.
  for (int b = 0; b < o.blocks; ++b) {
    const double bh = H * (0.15 + 0.25 * U(rng)), bw = W * (0.1 + 0.15 * U(rng));
    const double y0 = (H - bh) * U(rng), x0 = -bw + (W + bw) * U(rng) * 0.5;
    const double v = (40 + 120 * U(rng)) * (U(rng) < 0.5 ? 1 : -1) * 1e-6;  // px/us
    const int bright = U(rng) < 0.5 ? 1 : 0;
    for (int edge = 0; edge < 2; ++edge) {
      // Leading edge of a bright block moving right turns pixels brighter (ON).
      const int pol = ((edge == 1) == (v > 0)) ? bright : 1 - bright;
      const double xe = x0 + edge * bw;
      for (double t = 0; t < T;) {
        const double x = xe + v * t;
        for (double y = y0; y < y0 + bh; y += 1)
          if (U(rng) < 0.7) emit(x, y, t + 200 * U(rng), pol, kLabelBackground);
        t += 1.0 / std::fabs(v);  // one pixel of motion
      }
      // Horizontal edges fire only where texture moves along them: sparse.
      for (double t = 0; t < T; t += 500)
        for (int side = 0; side < 2; ++side)
          if (U(rng) < 0.5)
            emit(x0 + bw * U(rng) + v * t, y0 + side * bh, t, U(rng) < 0.5, kLabelBackground);
    }
  }
  // Rain streaks: fast, slightly slanted, length 6-20 px.
  const int drops = int(o.rain_drops_per_s * T * 1e-6);
  for (int d = 0; d < drops; ++d) {
    const double t0 = T * U(rng), x0 = W * U(rng), y0 = -20 + H * 0.5 * U(rng);
    const double vy = (1.5 + 2.5 * U(rng)) * 1e-3;  // px/us
    const double vx = vy * (0.05 + 0.15 * U(rng));
    const double len = 6 + 14 * U(rng);
    for (double k = 0; y0 + k < H + len; k += 1) {
      const double t = t0 + k / vy;
      const double hx = x0 + k * vx / vy, hy = y0 + k;
      if (U(rng) < 0.8) emit(hx, hy, t, 1, kLabelRain);
      if (U(rng) < 0.7) emit(hx - len * vx / vy, hy - len, t + 30 * U(rng), 0, kLabelRain);
    }
  }
  // Background activity noise.
  const double noise = o.noise_hz_per_pixel * W * H * T * 1e-6;
  for (int k = 0; k < int(noise); ++k)
    emit(W * U(rng), H * U(rng), T * U(rng), U(rng) < 0.5, kLabelBackground);
  // Time order (stable for equal timestamps).
  std::vector<size_t> idx(ev.size());
  std::iota(idx.begin(), idx.end(), 0);
  std::stable_sort(idx.begin(), idx.end(), [&](size_t a, size_t b) { return ev.t[a] < ev.t[b]; });
  EventBuffer out;
  out.geometry = ev.geometry;
  out.reserve(idx.size());
  for (size_t i : idx) {
    out.push_back(ev.x[i], ev.y[i], ev.t[i], ev.p[i]);
    out.label.push_back(ev.label[i]);
  }
  return out;
}

}  // namespace premamba
