// Ynoise: keep an event when enough pixels of its neighbourhood (itself included) had an event
// within dt. See filters.hpp.
#include "filters/filter_common.hpp"

namespace premamba::filters::detail {

namespace {

class Ynoise final : public EventFilter {
 public:
  Ynoise(const Geometry& g, const FilterOptions& o)
      : EventFilter(g, o),
        dt_(*o.dt_us),
        thr_(*o.threshold),
        r_(*o.radius),
        match_(*o.match_polarity),
        map_(g.width, g.height) {}
  std::string name() const override { return "ynoise"; }
  double score_cut() const override { return thr_; }
  void reset() override { map_.reset(); }

 protected:
  void run(const EventBuffer& ev, uint8_t* keep, float* score) override {
    match_ ? loop<true>(ev, keep, score) : loop<false>(ev, keep, score);
  }

 private:
  template <bool kMatch>
  void loop(const EventBuffer& ev, uint8_t* keep, float* score) {
    const Columns c(ev);
    const int w = map_.w, h = map_.h;
    const int64_t never = cell_time(kNever);
    for (size_t i = 0, n = ev.size(); i < n; ++i) {
      const int x = c.x[i], y = c.y[i];
      if (x >= w || y >= h) {
        keep[i] = 0;
        if (score) score[i] = 0;
        continue;
      }
      const int32_t now = map_.now(c.t[i]);
      const uint32_t p = c.p[i] & 1u;
      int32_t* cells = map_.cells.data();
      const Box b(x, y, r_, w, h);
      const int64_t oldest = int64_t(now) - dt_;
      int density = 0;
      for (int yy = b.y0; yy <= b.y1; ++yy) {
        const int32_t* row = cells + size_t(yy) * size_t(w);
        for (int xx = b.x0; xx <= b.x1; ++xx) {
          const int32_t v = row[xx];
          const int64_t tv = (!kMatch || cell_pol(v) == p) ? cell_time(v) : never;
          density += tv >= oldest;
        }
      }
      keep[i] = double(density) >= thr_;
      if (score) score[i] = float(density);
      cells[size_t(y) * size_t(w) + size_t(x)] = cell(now, p);
    }
  }

  int64_t dt_;
  double thr_;
  int r_;
  bool match_;
  TimeMap map_;
};

}  // namespace

std::unique_ptr<EventFilter> make_ynoise(const Geometry& g, const FilterOptions& o) {
  return std::make_unique<Ynoise>(g, o);
}

}  // namespace premamba::filters::detail
