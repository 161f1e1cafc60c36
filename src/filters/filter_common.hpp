// Pieces the filter implementations share: the relative int32 clock of the timestamp maps,
// neighbourhood clipping, the per-event loop of the neighbourhood filters, and the factories the
// registry calls.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>
#include <string>
#include <utility>
#include <vector>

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

/// Calls visit(time) for every cell of the box, in row-major order: the cell's relative time, or
/// cell_time(kNever) when it never fired or (kMatch) its polarity differs from p.
template <bool kMatch, class Visit>
inline void for_each_time(const int32_t* cells, int w, const Box& b, uint32_t p, Visit&& visit) {
  const int64_t never = cell_time(kNever);
  for (int yy = b.y0; yy <= b.y1; ++yy) {
    const int32_t* row = cells + size_t(yy) * size_t(w);
    for (int xx = b.x0; xx <= b.x1; ++xx) {
      const int32_t v = row[xx];
      visit((!kMatch || cell_pol(v) == p) ? cell_time(v) : never);
    }
  }
}

/// The filters that judge an event by the timestamp map of its neighbourhood (BAF, STCF, Ynoise,
/// TS): this owns the per-event loop (events off the sensor dropped, the map's clock, the
/// event's own cell, the neighbourhood box) and the compile-time dispatch on score / polarity
/// matching; the Rule supplies the judgement:
///   const char* kName;                the registry name
///   bool kExcludesSelf;               the pixel's own previous event is no support (its cell is
///                                     cleared before the read)
///   float kOffSensorScore;            the score of an event off the sensor (never kept)
///   double score_cut() const;         see EventFilter::score_cut
///   size_t plane(uint32_t p) const;   the map plane (offset in cells) that polarity p reads and
///                                     writes (0 but for TS's per-polarity surfaces)
///   template <bool kScore, bool kMatch>
///   bool judge(const int32_t* plane, int w, const Box& box, int32_t now, uint32_t p, float& s);
///                                     keep or not; with kScore also the score s
template <class Rule>
class NeighbourhoodFilter final : public EventFilter {
 public:
  NeighbourhoodFilter(const Geometry& g, const FilterOptions& o, Rule rule, int planes = 1,
                      size_t pad = 0)
      : EventFilter(g, o),
        rule_(std::move(rule)),
        r_(*o.radius),
        match_(*o.match_polarity),
        map_(g.width, g.height, planes, pad) {}
  std::string name() const override { return Rule::kName; }
  double score_cut() const override { return rule_.score_cut(); }
  void reset() override { map_.reset(); }

 protected:
  void run(const EventBuffer& ev, uint8_t* keep, float* score) override {
    if (score)
      match_ ? loop<true, true>(ev, keep, score) : loop<true, false>(ev, keep, score);
    else
      match_ ? loop<false, true>(ev, keep, score) : loop<false, false>(ev, keep, score);
  }

 private:
  template <bool kScore, bool kMatch>
  void loop(const EventBuffer& ev, uint8_t* keep, float* score) {
    const Columns c(ev);
    const int w = map_.w, h = map_.h;
    for (size_t i = 0, n = ev.size(); i < n; ++i) {
      const int x = c.x[i], y = c.y[i];
      if (x >= w || y >= h) {
        keep[i] = 0;
        if (kScore) score[i] = Rule::kOffSensorScore;
        continue;
      }
      const int32_t now = map_.now(c.t[i]);
      const uint32_t p = c.p[i] & 1u;
      int32_t* plane = map_.cells.data() + rule_.plane(p);
      int32_t& self = plane[size_t(y) * size_t(w) + size_t(x)];
      if (Rule::kExcludesSelf) self = kNever;
      float s = 0;
      keep[i] = rule_.template judge<kScore, kMatch>(plane, w, Box(x, y, r_, w, h), now, p, s);
      if (kScore) score[i] = s;
      self = cell(now, p);
    }
  }

  Rule rule_;
  int r_;
  bool match_;
  TimeMap map_;
};

std::unique_ptr<EventFilter> make_baf(const Geometry& g, const FilterOptions& o);
std::unique_ptr<EventFilter> make_stcf(const Geometry& g, const FilterOptions& o);
std::unique_ptr<EventFilter> make_knoise(const Geometry& g, const FilterOptions& o);
std::unique_ptr<EventFilter> make_ynoise(const Geometry& g, const FilterOptions& o);
std::unique_ptr<EventFilter> make_ts(const Geometry& g, const FilterOptions& o);
std::unique_ptr<EventFilter> make_dwf(const Geometry& g, const FilterOptions& o, bool doubled);

}  // namespace premamba::filters::detail
