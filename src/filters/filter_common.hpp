// Pieces the filter implementations share: the relative int32 clock of the timestamp maps,
// neighbourhood clipping, a fast exp, and the factories the registry calls.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>
#include <vector>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "premamba/filters.hpp"

namespace premamba::filters::detail {

/// A map cell: (relative time << 1) | polarity, or kNever. Relative times stay within
/// [-kSpan, kSpan] of the clock's base, so cell >> 1 never overflows and the age of kNever
/// (or kLongAgo) is at least 2^30 - kSpan > kMaxDtUs: such cells fail every "within dt" test
/// without a separate check.
constexpr int32_t kNever = std::numeric_limits<int32_t>::min();
constexpr int32_t kLongAgo = kNever + 2;  // fired, but before the oldest representable time
constexpr int64_t kSpan = int64_t(1) << 29;
constexpr int64_t kMaxDtUs = int64_t(1) << 28;

inline int32_t cell(int32_t rel, uint32_t p) {
  return int32_t(uint32_t(rel) << 1 | (p & 1u));
}
inline int64_t cell_time(int32_t c) {
  return int64_t(c >> 1);
}
inline uint32_t cell_pol(int32_t c) {
  return uint32_t(c) & 1u;
}

/// Moves every fired cell `delta` us into the past (the clock's base moved forward by delta);
/// cells that fall off the representable range become kLongAgo (keeping their polarity).
inline void shift_cells(int32_t* c, size_t n, int64_t delta) {
  const int64_t lo = cell_time(kLongAgo);
  for (size_t i = 0; i < n; ++i) {
    if (c[i] == kNever) continue;
    const int64_t t = std::max(cell_time(c[i]) - delta, lo);
    c[i] = cell(int32_t(t), cell_pol(c[i]));
  }
}

/// Stream time -> int32 time relative to a base. When t leaves [base - kSpan, base + kSpan)
/// the base moves to t and `on_shift(delta)` must shift the maps (delta > 0) or, for a
/// backwards jump (delta < 0), clear them.
class RelativeClock {
 public:
  void reset() { started_ = false; }
  template <class OnShift>
  int32_t rel(int64_t t, OnShift&& on_shift) {
    const int64_t r = t - base_;
    if (uint64_t(r + kSpan) < uint64_t(2 * kSpan) && started_) return int32_t(r);
    return rebase(t, on_shift);
  }

 private:
  template <class OnShift>
  int32_t rebase(int64_t t, OnShift&& on_shift) {
    if (started_) on_shift(t - base_);
    started_ = true;
    base_ = t;
    return 0;
  }
  int64_t base_ = 0;
  bool started_ = false;
};

/// A W x H (x planes) map of cells with its clock: the state of BAF, STCF, Ynoise and TS.
struct TimeMap {
  int w = 0, h = 0;
  std::vector<int32_t> cells;
  RelativeClock clock;
  /// `pad` extra kNever cells after the last plane (for reads of whole lane groups).
  TimeMap(int width, int height, int planes = 1, size_t pad = 0)
      : w(width), h(height), cells(size_t(width) * size_t(height) * size_t(planes) + pad, kNever) {}
  void reset() {
    std::fill(cells.begin(), cells.end(), kNever);
    clock.reset();
  }
  /// The relative time of stream time t (shifting or clearing the cells when the base moves).
  int32_t now(int64_t t) {
    return clock.rel(t, [this](int64_t delta) {
      if (delta > 0)
        shift_cells(cells.data(), cells.size(), delta);
      else
        std::fill(cells.begin(), cells.end(), kNever);
    });
  }
};

/// Clipped neighbourhood [x0, x1] x [y0, y1] of radius r around (x, y).
struct Box {
  int x0, x1, y0, y1;
  Box(int x, int y, int r, int w, int h)
      : x0(std::max(x - r, 0)),
        x1(std::min(x + r, w - 1)),
        y0(std::max(y - r, 0)),
        y1(std::min(y + r, h - 1)) {}
};

/// exp(x) for x <= 0 (relative error < 3e-7; x below -87 is taken as -87, exp = 1.6e-38).
/// Branch-free float arithmetic (vectorises; the same binary gives the same bits everywhere).
inline float exp_nonpositive(float x) {
  constexpr float kRound = 12582912.0f;  // 1.5 * 2^23: adding it rounds to an integer
  constexpr int32_t kRoundBits = 0x4B400000;
  x = std::max(x, -87.0f);
  const float k = x * 1.44269504f + kRound;
  int32_t kb;
  std::memcpy(&kb, &k, sizeof kb);
  const float n = k - kRound;  // round(x / ln 2), in [-126, 0]
  const float r = (x - n * 0.693145751953125f) - n * 1.428606765330187e-06f;  // |r| <= ln2 / 2
  const float p =
      1.0f +
      r * (1.0f + r * (0.5f + r * (0.166666672f + r * (0.0416666716f + r * (0.00833333377f +
                                                                            r * 0.00138888892f)))));
  const int32_t e = (kb - kRoundBits + 127) << 23;
  float scale;
  std::memcpy(&scale, &e, sizeof scale);
  return p * scale;
}

#if defined(__SSE2__)
/// exp_nonpositive on 4 lanes: the same operations in the same order, so the same bits.
inline __m128 exp_nonpositive4(__m128 x) {
  const __m128 round = _mm_set1_ps(12582912.0f);
  x = _mm_max_ps(x, _mm_set1_ps(-87.0f));
  const __m128 k = _mm_add_ps(_mm_mul_ps(x, _mm_set1_ps(1.44269504f)), round);
  const __m128 n = _mm_sub_ps(k, round);
  const __m128 r = _mm_sub_ps(_mm_sub_ps(x, _mm_mul_ps(n, _mm_set1_ps(0.693145751953125f))),
                              _mm_mul_ps(n, _mm_set1_ps(1.428606765330187e-06f)));
  __m128 p = _mm_set1_ps(0.00138888892f);
  for (const float c : {0.00833333377f, 0.0416666716f, 0.166666672f, 0.5f, 1.0f, 1.0f})
    p = _mm_add_ps(_mm_set1_ps(c), _mm_mul_ps(r, p));
  const __m128i e =
      _mm_slli_epi32(_mm_add_epi32(_mm_sub_epi32(_mm_castps_si128(k), _mm_set1_epi32(0x4B400000)),
                                   _mm_set1_epi32(127)),
                     23);
  return _mm_mul_ps(p, _mm_castsi128_ps(e));
}
#endif

constexpr float kNoSupport = -std::numeric_limits<float>::infinity();

/// x, y, t, p of the chunk and whether (x, y) is on the sensor.
struct Columns {
  const uint16_t* x;
  const uint16_t* y;
  const int64_t* t;
  const uint8_t* p;
  explicit Columns(const EventBuffer& ev)
      : x(ev.x.data()), y(ev.y.data()), t(ev.t.data()), p(ev.p.data()) {}
};

std::unique_ptr<EventFilter> make_baf(const Geometry& g, const FilterOptions& o);
std::unique_ptr<EventFilter> make_stcf(const Geometry& g, const FilterOptions& o);
std::unique_ptr<EventFilter> make_knoise(const Geometry& g, const FilterOptions& o);
std::unique_ptr<EventFilter> make_ynoise(const Geometry& g, const FilterOptions& o);
std::unique_ptr<EventFilter> make_ts(const Geometry& g, const FilterOptions& o);
std::unique_ptr<EventFilter> make_dwf(const Geometry& g, const FilterOptions& o, bool doubled);

}  // namespace premamba::filters::detail
