// BAF: keep an event when a neighbour (not itself) had an event within dt. See filters.hpp.
#include "filters/filter_common.hpp"

namespace premamba::filters::detail {

namespace {

class Baf final : public EventFilter {
 public:
  Baf(const Geometry& g, const FilterOptions& o)
      : EventFilter(g, o),
        dt_(*o.dt_us),
        r_(*o.radius),
        match_(*o.match_polarity),
        map_(g.width, g.height) {}
  std::string name() const override { return "baf"; }
  double score_cut() const override { return -double(dt_); }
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
    const int64_t never = cell_time(kNever);
    for (size_t i = 0, n = ev.size(); i < n; ++i) {
      const int x = c.x[i], y = c.y[i];
      if (x >= w || y >= h) {
        keep[i] = 0;
        if (kScore) score[i] = kNoSupport;
        continue;
      }
      const int32_t now = map_.now(c.t[i]);
      const uint32_t p = c.p[i] & 1u;
      int32_t* cells = map_.cells.data();
      int32_t& self = cells[size_t(y) * size_t(w) + size_t(x)];
      self = kNever;  // the pixel's own previous event is no support
      const Box b(x, y, r_, w, h);
      int64_t newest = never;
      for (int yy = b.y0; yy <= b.y1; ++yy) {
        const int32_t* row = cells + size_t(yy) * size_t(w);
        for (int xx = b.x0; xx <= b.x1; ++xx) {
          const int32_t v = row[xx];
          const int64_t tv = (!kMatch || cell_pol(v) == p) ? cell_time(v) : never;
          newest = std::max(newest, tv);
        }
      }
      const int64_t age = int64_t(now) - newest;
      keep[i] = age <= dt_;
      if (kScore) score[i] = newest == never ? kNoSupport : -float(age);
      self = cell(now, p);
    }
  }

  int64_t dt_;
  int r_;
  bool match_;
  TimeMap map_;
};

}  // namespace

std::unique_ptr<EventFilter> make_baf(const Geometry& g, const FilterOptions& o) {
  return std::make_unique<Baf>(g, o);
}

}  // namespace premamba::filters::detail
