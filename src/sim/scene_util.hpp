// Building blocks of the procedural scenes: hashing, value noise with level of detail, box-filtered
// periodic pulses and a painter of anti-aliased rectangles and discs. Internal to src/sim/.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

namespace premamba::sim::detail {

inline uint64_t splitmix64(uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

inline uint64_t hash3(uint64_t a, uint64_t b, uint64_t c) {
  return splitmix64(a ^ splitmix64(b ^ splitmix64(c)));
}

/// A tiny deterministic generator (splitmix64 stream) for per-cell scene layout.
struct CellRng {
  uint64_t s;
  explicit CellRng(uint64_t seed) : s(seed) {}
  uint64_t next() { return splitmix64(s += 0x9e3779b97f4a7c15ULL); }
  double uniform() { return double(next() >> 11) * 0x1.0p-53; }
  double uniform(double a, double b) { return a + (b - a) * uniform(); }
  int below(int n) { return int(next() % uint64_t(n)); }
};

/// floor() without the libm call (the default x86-64 target has no SSE4.1 rounding instruction).
inline double ffloor(double x) {
  const double t = double(int64_t(x));
  return t > x ? t - 1 : t;
}

inline double clamp01(double v) {
  return v < 0 ? 0 : (v > 1 ? 1 : v);
}
/// Length of the overlap of [a0, a1] and [b0, b1] (0 when disjoint).
inline double overlap(double a0, double a1, double b0, double b1) {
  return std::max(0.0, std::min(a1, b1) - std::max(a0, b0));
}

/// The share of [x0, x1] covered by the pulses [o + k p, o + k p + d) (k integer): the exact box
/// filter of a periodic stripe pattern (window rows, lane dashes, tile joints).
inline double pulse_cum(double x, double p, double o, double d) {
  const double u = (x - o) / p;
  const double fl = ffloor(u);
  return fl * d + std::min(d, (u - fl) * p);
}
inline double pulse_cover(double x0, double x1, double p, double o, double d) {
  if (!(x1 - x0 > 1e-9 * p)) {
    const double u = (x0 - o) / p;
    return (u - ffloor(u)) * p < d ? 1.0 : 0.0;
  }
  return (pulse_cum(x1, p, o, d) - pulse_cum(x0, p, o, d)) / (x1 - x0);
}

/// The same for a fixed pattern and interval length, without divisions in the pixel loop.
struct Pulse {
  double p, inv_p, o, d;
  Pulse(double period, double offset, double duty)
      : p(period), inv_p(1 / period), o(offset), d(duty) {}
  double cum(double x) const {
    const double u = (x - o) * inv_p;
    const double fl = ffloor(u);
    return fl * d + std::min(d, (u - fl) * p);
  }
  /// Share of [x - len / 2, x + len / 2] covered; inv_len = 1 / len > 0.
  double cover(double x, double len, double inv_len) const {
    return (cum(x + 0.5 * len) - cum(x - 0.5 * len)) * inv_len;
  }
};

/// 2D value noise on a 256 x 256 periodic lattice of values in [-1, 1], smoothstep interpolated.
class ValueNoise {
 public:
  static constexpr int kN = 256;
  explicit ValueNoise(uint64_t seed) : tab_(size_t(kN) * kN) {
    CellRng r(seed);
    for (float& v : tab_) v = float(2 * r.uniform() - 1);
  }
  float at(double u, double v) const {
    const double fu = ffloor(u), fv = ffloor(v);
    const int64_t iu = int64_t(fu), iv = int64_t(fv);
    float a = float(u - fu), b = float(v - fv);
    a = a * a * (3 - 2 * a);
    b = b * b * (3 - 2 * b);
    const float* r0 = &tab_[size_t(iv & (kN - 1)) * kN];
    const float* r1 = &tab_[size_t((iv + 1) & (kN - 1)) * kN];
    const size_t i0 = size_t(iu & (kN - 1)), i1 = size_t((iu + 1) & (kN - 1));
    const float top = r0[i0] + a * (r0[i1] - r0[i0]);
    const float bot = r1[i0] + a * (r1[i1] - r1[i0]);
    return top + b * (bot - top);
  }
  /// Octaves of cell size `cell`, cell/2, ... (amplitude times `gain` each), each faded out as
  /// the footprint (the pixel's size in the same units) approaches its cell size: no aliasing,
  /// and the texture goes smoothly to its mean (0) far away.
  float fbm(double u, double v, double cell, double footprint, int octaves,
            float gain = 0.5f) const {
    float sum = 0, amp = 1;
    double inv = 1 / cell;
    for (int o = 0; o < octaves; ++o) {
      const double w = clamp01(2 - 2 * footprint * inv);
      if (w <= 0) break;
      sum += amp * float(w) * at(u * inv + 31.7 * o, v * inv + 17.3 * o);
      amp *= gain;
      inv *= 2;
    }
    return sum;
  }
  const float* table() const { return tab_.data(); }

 private:
  std::vector<float> tab_;
};

/// fbm() along a line of constant v (a row of the texture): the lattice rows are blended once per
/// line, so each sample costs one 1D interpolation per octave. Same value as fbm(u, v, ...) up
/// to rounding.
class FbmRow {
 public:
  static constexpr int kMaxOctaves = 4;
  FbmRow(const ValueNoise& noise, double v, double cell, double footprint, int octaves,
         float gain = 0.5f) {
    constexpr int n = ValueNoise::kN;
    float amp = 1;
    double inv = 1 / cell;
    for (int o = 0; o < std::min(octaves, kMaxOctaves); ++o) {
      const double w = clamp01(2 - 2 * footprint * inv);
      if (w <= 0) break;
      const double vv = v * inv + 17.3 * o;
      const double fv = ffloor(vv);
      float b = float(vv - fv);
      b = b * b * (3 - 2 * b);
      const int64_t iv = int64_t(fv);
      const float* r0 = noise.table() + size_t(iv & (n - 1)) * n;
      const float* r1 = noise.table() + size_t((iv + 1) & (n - 1)) * n;
      float* line = lines_[o];
      for (int i = 0; i < n; ++i) line[i] = r0[i] + b * (r1[i] - r0[i]);
      line[n] = line[0];  // wrap
      weight_[o] = amp * float(w);
      inv_[o] = inv;
      octaves_ = o + 1;
      amp *= gain;
      inv *= 2;
    }
  }
  float at(double u) const {
    float sum = 0;
    for (int o = 0; o < octaves_; ++o) {
      const double uu = u * inv_[o] + 31.7 * o;
      const double fu = ffloor(uu);
      float a = float(uu - fu);
      a = a * a * (3 - 2 * a);
      const float* line = lines_[o] + (int64_t(fu) & (ValueNoise::kN - 1));
      sum += weight_[o] * (line[0] + a * (line[1] - line[0]));
    }
    return sum;
  }

 private:
  float lines_[kMaxOctaves][ValueNoise::kN + 1];
  float weight_[kMaxOctaves] = {};
  double inv_[kMaxOctaves] = {};
  int octaves_ = 0;
};

/// An anti-aliased flat or textured shape in image pixels (pixel x covers [x, x + 1]).
struct Prim {
  enum Shape : uint8_t { Rect, Disc };
  Shape shape = Rect;
  double x0 = 0, y0 = 0, x1 = 0, y1 = 0;  // rectangle (discs: filled from centre and radius)
  double cx = 0, cy = 0, r = 0;           // disc
  float tone = 0.5f;                      // value
  float tex = 0;                          // relative texture amplitude (0: flat)
  double tex_inv = 0.1;                   // 1 / texture cell size, px
  double tu = 0, tv = 0;                  // texture coordinates = (x + tu, y + tv) * tex_inv
  float alpha = 1;                        // opacity
  float shade = 0;                        // rect: cylinder shading across x; disc: radial

  static Prim rect(double x0, double y0, double x1, double y1, float tone) {
    Prim p;
    p.x0 = std::min(x0, x1);
    p.x1 = std::max(x0, x1);
    p.y0 = std::min(y0, y1);
    p.y1 = std::max(y0, y1);
    p.tone = tone;
    return p;
  }
  static Prim disc(double cx, double cy, double r, float tone) {
    Prim p;
    p.shape = Disc;
    p.cx = cx;
    p.cy = cy;
    p.r = r;
    p.x0 = cx - r - 1;
    p.x1 = cx + r + 1;
    p.y0 = cy - r - 1;
    p.y1 = cy + r + 1;
    p.tone = tone;
    return p;
  }
};

/// Paints the prims (in order, each over the previous) into row y of width w.
inline void paint_row(const std::vector<Prim>& prims, const ValueNoise& noise, int y, int w,
                      float* row) {
  const double yc = y + 0.5;
  for (const Prim& p : prims) {
    if (p.y1 <= y || p.y0 >= y + 1 || p.x1 <= 0 || p.x0 >= w || p.alpha <= 0) continue;
    if (p.shape == Prim::Rect) {
      const double cov_y = overlap(y, y + 1, p.y0, p.y1) * p.alpha;
      const int xa = std::max(0, int(ffloor(p.x0))), xb = std::min(w - 1, int(ffloor(p.x1)));
      const double inv_w = 1 / std::max(1e-9, p.x1 - p.x0);
      for (int x = xa; x <= xb; ++x) {
        const double c = cov_y * overlap(x, x + 1, p.x0, p.x1);
        if (c <= 0) continue;
        float v = p.tone;
        if (p.tex != 0)
          v *= 1 + p.tex * noise.at((x + 0.5 + p.tu) * p.tex_inv, (yc + p.tv) * p.tex_inv);
        if (p.shade != 0) {
          const double s = clamp01((x + 0.5 - p.x0) * inv_w);
          v *= float(1 - p.shade + p.shade * std::sin(M_PI * s));
        }
        row[x] += float(c) * (v - row[x]);
      }
    } else {
      const double dy = yc - p.cy;
      const double reach = p.r + 1;
      if (std::fabs(dy) >= reach) continue;
      const double half = std::sqrt(reach * reach - dy * dy);
      const int xa = std::max(0, int(ffloor(p.cx - half))),
                xb = std::min(w - 1, int(ffloor(p.cx + half)));
      for (int x = xa; x <= xb; ++x) {
        const double dx = x + 0.5 - p.cx;
        const double d = std::sqrt(dx * dx + dy * dy);
        const double c = clamp01(p.r + 0.5 - d) * p.alpha;
        if (c <= 0) continue;
        float v = p.tone;
        if (p.tex != 0)
          v *= 1 + p.tex * noise.at((x + 0.5 + p.tu) * p.tex_inv, (yc + p.tv) * p.tex_inv);
        if (p.shade != 0) {
          const double q = std::min(1.0, d / p.r);
          v *= float(1 - p.shade * q * q);
        }
        row[x] += float(c) * (v - row[x]);
      }
    }
  }
}

}  // namespace premamba::sim::detail
