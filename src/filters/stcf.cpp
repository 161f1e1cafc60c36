// STCF: keep an event when at least k neighbours (not itself) had an event within dt.
// See filters.hpp.
#include "filters/filter_common.hpp"

namespace premamba::filters::detail {

namespace {

struct StcfRule {
  static constexpr const char* kName = "stcf";
  static constexpr bool kExcludesSelf = true;
  static constexpr float kOffSensorScore = kNoSupport;
  int64_t dt;
  int k;
  std::vector<int64_t> top;  // score: the k newest neighbour times, newest first
  double score_cut() const { return -double(dt); }
  size_t plane(uint32_t) const { return 0; }
  template <bool kScore, bool kMatch>
  bool judge(const int32_t* cells, int w, const Box& b, int32_t now, uint32_t p, float& s) {
    const int64_t never = cell_time(kNever);
    // A cell supports when now - time <= dt, i.e. time >= now - dt.
    const int64_t oldest = int64_t(now) - dt;
    const size_t last = size_t(k - 1);
    int count = 0;
    if (kScore) std::fill(top.begin(), top.end(), never);
    for_each_time<kMatch>(cells, w, b, p, [&](int64_t tv) {
      count += tv >= oldest;
      if (kScore && tv > top[last]) {  // insert, keeping the k newest
        size_t j = last;
        for (; j > 0 && top[j - 1] < tv; --j) top[j] = top[j - 1];
        top[j] = tv;
      }
    });
    if (kScore) s = top[last] == never ? kNoSupport : -float(int64_t(now) - top[last]);
    return count >= k;
  }
};

}  // namespace

std::unique_ptr<EventFilter> make_stcf(const Geometry& g, const FilterOptions& o) {
  const int k = *o.k;
  return std::make_unique<NeighbourhoodFilter<StcfRule>>(
      g, o, StcfRule{*o.dt_us, k, std::vector<int64_t>(size_t(k))});
}

}  // namespace premamba::filters::detail
