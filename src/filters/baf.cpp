// BAF: keep an event when a neighbour (not itself) had an event within dt. See filters.hpp.
#include "filters/filter_common.hpp"

namespace premamba::filters::detail {

namespace {

struct BafRule {
  static constexpr const char* kName = "baf";
  static constexpr bool kExcludesSelf = true;
  static constexpr float kOffSensorScore = kNoSupport;
  int64_t dt;
  double score_cut() const { return -double(dt); }
  size_t plane(uint32_t) const { return 0; }
  template <bool kScore, bool kMatch>
  bool judge(const int32_t* cells, int w, const Box& b, int32_t now, uint32_t p, float& s) const {
    const int64_t never = cell_time(kNever);
    int64_t newest = never;
    for_each_time<kMatch>(cells, w, b, p, [&](int64_t tv) { newest = std::max(newest, tv); });
    const int64_t age = int64_t(now) - newest;
    if (kScore) s = newest == never ? kNoSupport : -float(age);
    return age <= dt;
  }
};

}  // namespace

std::unique_ptr<EventFilter> make_baf(const Geometry& g, const FilterOptions& o) {
  return std::make_unique<NeighbourhoodFilter<BafRule>>(g, o, BafRule{*o.dt_us});
}

}  // namespace premamba::filters::detail
