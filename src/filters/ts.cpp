// TS: mean exponentially decayed time surface over the neighbourhood. See filters.hpp.
#include "filters/filter_common.hpp"

namespace premamba::filters::detail {

namespace {

class TimeSurface final : public EventFilter {
 public:
  TimeSurface(const Geometry& g, const FilterOptions& o)
      : EventFilter(g, o),
        inv_tau_(1.0f / float(*o.dt_us)),
        thr_(*o.threshold),
        r_(*o.radius),
        match_(*o.match_polarity),
        map_(g.width, g.height, match_ ? 2 : 1, 4) {}
  std::string name() const override { return "ts"; }
  double score_cut() const override { return thr_; }
  void reset() override { map_.reset(); }

 protected:
  void run(const EventBuffer& ev, uint8_t* keep, float* score) override {
    const Columns c(ev);
    const int w = map_.w, h = map_.h;
    const size_t plane = size_t(w) * size_t(h);
    for (size_t i = 0, n = ev.size(); i < n; ++i) {
      const int x = c.x[i], y = c.y[i];
      if (x >= w || y >= h) {
        keep[i] = 0;
        if (score) score[i] = 0;
        continue;
      }
      const int32_t now = map_.now(c.t[i]);
      const uint32_t p = c.p[i] & 1u;
      int32_t* cells = map_.cells.data() + (match_ ? plane * p : 0);
      const Box b(x, y, r_, w, h);
      // Columns in groups of 4 lanes (the map has 4 cells of padding after its end).
      float sum = 0;
      int fired = 0;
#if defined(__SSE2__)
      const __m128i never = _mm_set1_epi32(kNever), vnow = _mm_set1_epi32(now);
      const __m128i lane = _mm_setr_epi32(0, 1, 2, 3), end = _mm_set1_epi32(b.x1 + 1);
      const __m128 neg_inv_tau = _mm_set1_ps(-inv_tau_);
      __m128 acc = _mm_setzero_ps();
      __m128i nfired = _mm_setzero_si128();
      for (int yy = b.y0; yy <= b.y1; ++yy) {
        const int32_t* row = cells + size_t(yy) * size_t(w);
        for (int x0 = b.x0; x0 <= b.x1; x0 += 4) {
          const __m128i in = _mm_cmplt_epi32(_mm_add_epi32(lane, _mm_set1_epi32(x0)), end);
          __m128i v = _mm_loadu_si128(reinterpret_cast<const __m128i*>(row + x0));
          v = _mm_or_si128(_mm_and_si128(in, v), _mm_andnot_si128(in, never));
          const __m128i f = _mm_andnot_si128(_mm_cmpeq_epi32(v, never), _mm_set1_epi32(-1));
          __m128i age = _mm_sub_epi32(vnow, _mm_srai_epi32(v, 1));  // < 2^31: see kSpan
          age = _mm_andnot_si128(_mm_srai_epi32(age, 31), age);     // max(age, 0)
          const __m128 e = exp_nonpositive4(_mm_mul_ps(_mm_cvtepi32_ps(age), neg_inv_tau));
          acc = _mm_add_ps(acc, _mm_and_ps(e, _mm_castsi128_ps(f)));
          nfired = _mm_sub_epi32(nfired, f);
        }
      }
      alignas(16) float es[4];
      alignas(16) int32_t fs[4];
      _mm_store_ps(es, acc);
      _mm_store_si128(reinterpret_cast<__m128i*>(fs), nfired);
      sum = (es[0] + es[1]) + (es[2] + es[3]);
      fired = (fs[0] + fs[1]) + (fs[2] + fs[3]);
#else
      for (int yy = b.y0; yy <= b.y1; ++yy) {
        const int32_t* row = cells + size_t(yy) * size_t(w);
        for (int xx = b.x0; xx <= b.x1; ++xx) {
          const int32_t v = row[xx];
          if (v == kNever) continue;
          const int32_t age = std::max(now - (v >> 1), 0);  // < 2^31: see kSpan
          sum += exp_nonpositive(float(age) * -inv_tau_);
          ++fired;
        }
      }
#endif
      const float surface = fired ? sum / float(fired) : 0.0f;
      keep[i] = double(surface) >= thr_;
      if (score) score[i] = surface;
      cells[size_t(y) * size_t(w) + size_t(x)] = cell(now, p);
    }
  }

 private:
  float inv_tau_;
  double thr_;
  int r_;
  bool match_;
  TimeMap map_;
};

}  // namespace

std::unique_ptr<EventFilter> make_ts(const Geometry& g, const FilterOptions& o) {
  return std::make_unique<TimeSurface>(g, o);
}

}  // namespace premamba::filters::detail
