// TS: mean exponentially decayed time surface over the neighbourhood. See filters.hpp.
#include "common/fast_math.hpp"
#include "filters/filter_common.hpp"

namespace premamba::filters::detail {

namespace {

// Polarity matching reads a surface per polarity (two map planes) instead of skipping cells.
struct TimeSurfaceRule {
  static constexpr const char* kName = "ts";
  static constexpr bool kExcludesSelf = false;
  static constexpr float kOffSensorScore = 0;
  float inv_tau;
  double threshold;
  size_t plane_cells;  // W * H when matching polarity, else 0
  double score_cut() const { return threshold; }
  size_t plane(uint32_t p) const { return plane_cells * p; }
  template <bool kScore, bool kMatch>
  bool judge(const int32_t* cells, int w, const Box& b, int32_t now, uint32_t, float& s) const {
    // Columns in groups of 4 lanes (the map has 4 cells of padding after its end); cells that
    // never fired, or lie past the box, count for nothing.
    typedef float F4 __attribute__((vector_size(16)));
    typedef int32_t I4 __attribute__((vector_size(16)));
    const I4 lane = {0, 1, 2, 3};
    F4 acc = {};
    I4 fired = {};
    for (int yy = b.y0; yy <= b.y1; ++yy) {
      const int32_t* row = cells + size_t(yy) * size_t(w);
      for (int x0 = b.x0; x0 <= b.x1; x0 += 4) {
        I4 v;
        std::memcpy(&v, row + x0, sizeof v);
        const I4 f = (lane + x0 <= b.x1) & (v != kNever);  // -1 where the cell counts
        I4 age = now - (v >> 1);                           // < 2^31: see kSpan
        age = age > 0 ? age : I4{};
        const F4 e = fastmath::exp_approx<F4, I4>(__builtin_convertvector(age, F4) * -inv_tau);
        acc += (F4)((I4)e & f);
        fired -= f;
      }
    }
    const float sum = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    const int n = (fired[0] + fired[1]) + (fired[2] + fired[3]);
    s = n ? sum / float(n) : 0.0f;
    return double(s) >= threshold;
  }
};

}  // namespace

std::unique_ptr<EventFilter> make_ts(const Geometry& g, const FilterOptions& o) {
  const bool match = *o.match_polarity;
  const size_t plane = size_t(g.width) * size_t(g.height);
  const TimeSurfaceRule rule{1.0f / float(*o.dt_us), *o.threshold, match ? plane : 0};
  return std::make_unique<NeighbourhoodFilter<TimeSurfaceRule>>(g, o, rule, match ? 2 : 1, 4);
}

}  // namespace premamba::filters::detail
