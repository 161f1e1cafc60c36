// Ynoise: keep an event when enough pixels of its neighbourhood (itself included) had an event
// within dt. See filters.hpp.
#include "filters/filter_common.hpp"

namespace premamba::filters::detail {

namespace {

struct YnoiseRule {
  static constexpr const char* kName = "ynoise";
  static constexpr bool kExcludesSelf = false;
  static constexpr float kOffSensorScore = 0;
  int64_t dt;
  double threshold;
  double score_cut() const { return threshold; }
  size_t plane(uint32_t) const { return 0; }
  template <bool kScore, bool kMatch>
  bool judge(const int32_t* cells, int w, const Box& b, int32_t now, uint32_t p, float& s) const {
    const int64_t oldest = int64_t(now) - dt;
    int density = 0;
    for_each_time<kMatch>(cells, w, b, p, [&](int64_t tv) { density += tv >= oldest; });
    if (kScore) s = float(density);
    return double(density) >= threshold;
  }
};

}  // namespace

std::unique_ptr<EventFilter> make_ynoise(const Geometry& g, const FilterOptions& o) {
  return std::make_unique<NeighbourhoodFilter<YnoiseRule>>(g, o,
                                                           YnoiseRule{*o.dt_us, *o.threshold});
}

}  // namespace premamba::filters::detail
