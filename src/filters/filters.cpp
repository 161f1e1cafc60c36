// The filter registry: method descriptions, option checking, the factory, and the chunk entry
// point every filter shares.
#include <fmt/format.h>

#include <cmath>
#include <stdexcept>

#include "filters/filter_common.hpp"

namespace premamba::filters {

namespace {

std::vector<double> dt_sweep() {
  return {100, 250, 500, 1000, 2000, 5000, 10000, 20000, 50000, 100000};
}

FilterOptions opts(std::optional<int64_t> dt, std::optional<int> k, std::optional<double> thr,
                   std::optional<int> r, std::optional<int> w, std::optional<bool> pol) {
  FilterOptions o;
  o.dt_us = dt;
  o.k = k;
  o.threshold = thr;
  o.radius = r;
  o.window = w;
  o.match_polarity = pol;
  return o;
}

std::vector<MethodInfo> build_infos() {
  std::vector<MethodInfo> v;
  v.push_back({"baf",
               "Background Activity Filter",
               "Delbruck 2008; jAER BackgroundActivityFilter",
               {"dt_us", "radius", "match_polarity"},
               opts(2000, {}, {}, 1, {}, false),
               {"dt_us", dt_sweep(), true},
               "-(age in us of the newest neighbour event), -inf if none ever",
               true});
  v.push_back({"stcf",
               "Spatio-Temporal Correlation Filter",
               "jAER SpatioTemporalCorrelationFilter; Guo & Delbruck, T-PAMI 2022",
               {"dt_us", "k", "radius", "match_polarity"},
               opts(2000, 2, {}, 1, {}, true),
               {"dt_us", dt_sweep(), true},
               "-(age in us of the k-th newest neighbour event), -inf with fewer than k ever",
               true});
  v.push_back({"knoise",
               "Khodamoradi O(N)-space filter",
               "Khodamoradi & Kastner, IEEE TETC 2018; jAER OrderNBackgroundActivityFilter; "
               "E-MLB KhodamoradiNoise",
               {"dt_us", "k", "match_polarity"},
               opts(2000, 1, {}, {}, {}, true),
               {"dt_us", dt_sweep(), true},
               "support count from the row/column memories (0..6)"});
  v.push_back({"ynoise",
               "Event density filter",
               "Feng et al., Applied Sciences 2020; E-MLB YangNoise",
               {"dt_us", "threshold", "radius", "match_polarity"},
               opts(2000, {}, 1.0, 1, {}, true),
               {"dt_us", dt_sweep(), true},
               "density: neighbourhood pixels (itself included) with an event within dt"});
  v.push_back(
      {"ts",
       "Time-surface filter",
       "E-MLB TimeSurface (Ding et al. 2023)",
       {"dt_us", "threshold", "radius", "match_polarity"},
       opts(2000, {}, 0.2, 1, {}, true),
       {"threshold", {0.01, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9}, false},
       "mean exp(-age / tau) over the neighbourhood pixels that ever fired",
       true});
  v.push_back({"dwf",
               "Double Window Filter",
               "Guo & Delbruck, T-PAMI 2022; jAER DoubleWindowFilter; E-MLB DoubleWindowFilter",
               {"window", "radius", "k"},
               opts({}, 1, {}, 9, 36, {}),
               {"radius", {0, 1, 2, 3, 4, 5, 7, 9, 12, 16, 24}, true},
               "stored events within L1 distance radius (both windows)"});
  v.push_back({"fwf",
               "Fixed Window Filter",
               "Guo & Delbruck, T-PAMI 2022; jAER DoubleWindowFilter (useDoubleMode off)",
               {"window", "radius", "k"},
               opts({}, 1, {}, 9, 36, {}),
               {"radius", {0, 1, 2, 3, 4, 5, 7, 9, 12, 16, 24}, true},
               "stored events within L1 distance radius"});
  return v;
}

bool takes(const MethodInfo& m, const char* param) {
  for (const auto& p : m.params)
    if (p == param) return true;
  return false;
}

std::string join(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& x : v) s += (s.empty() ? "" : ", ") + x;
  return s;
}

template <class T>
void merge(const MethodInfo& m, const char* name, const std::optional<T>& given,
           std::optional<T>& out) {
  if (given && !takes(m, name))
    throw std::invalid_argument(
        fmt::format("filter {} does not take {} (it takes {})", m.name, name, join(m.params)));
  if (given) out = given;
}

void check_range(const std::string& method, const char* name, double v, double lo, double hi) {
  if (!(v >= lo && v <= hi))
    throw std::invalid_argument(
        fmt::format("filter {}: {} = {} out of range [{}, {}]", method, name, v, lo, hi));
}

}  // namespace

std::string FilterOptions::to_string() const {
  std::string s;
  auto add = [&](const std::string& x) { s += (s.empty() ? "" : " ") + x; };
  if (dt_us) add(fmt::format("dt_us={}", *dt_us));
  if (k) add(fmt::format("k={}", *k));
  if (threshold) add(fmt::format("threshold={}", *threshold));
  if (radius) add(fmt::format("radius={}", *radius));
  if (window) add(fmt::format("window={}", *window));
  if (match_polarity) add(fmt::format("match_polarity={}", int(*match_polarity)));
  return s;
}

FilterOptions with_param(FilterOptions o, const std::string& name, double value) {
  if (name == "dt_us") {
    o.dt_us = int64_t(std::llround(value));
  } else if (name == "k") {
    o.k = int(std::lround(value));
  } else if (name == "threshold") {
    o.threshold = value;
  } else if (name == "radius") {
    o.radius = int(std::lround(value));
  } else if (name == "window") {
    o.window = int(std::lround(value));
  } else {
    throw std::invalid_argument("filter parameter '" + name +
                                "' (expected dt_us, k, threshold, radius or window)");
  }
  return o;
}

const std::vector<MethodInfo>& filter_method_infos() {
  static const std::vector<MethodInfo> infos = build_infos();
  return infos;
}

std::vector<std::string> filter_methods() {
  std::vector<std::string> v;
  for (const auto& m : filter_method_infos()) v.push_back(m.name);
  return v;
}

const MethodInfo& filter_method_info(const std::string& method) {
  for (const auto& m : filter_method_infos())
    if (m.name == method) return m;
  throw std::invalid_argument("unknown filter method '" + method + "' (expected one of " +
                              join(filter_methods()) + ")");
}

std::unique_ptr<EventFilter> make_filter(const std::string& method, const Geometry& g,
                                         const FilterOptions& given) {
  const MethodInfo& m = filter_method_info(method);
  if (!g.known() || g.width > 65536 || g.height > 65536)
    throw std::invalid_argument(fmt::format(
        "filter {}: the sensor geometry must be known (got {}x{})", method, g.width, g.height));
  FilterOptions o = m.defaults;
  merge(m, "dt_us", given.dt_us, o.dt_us);
  merge(m, "k", given.k, o.k);
  merge(m, "threshold", given.threshold, o.threshold);
  merge(m, "radius", given.radius, o.radius);
  merge(m, "window", given.window, o.window);
  merge(m, "match_polarity", given.match_polarity, o.match_polarity);

  const bool window_filter = method == "dwf" || method == "fwf";
  if (o.dt_us)
    check_range(method, "dt_us", double(*o.dt_us), method == "ts" ? 1 : 0,
                double(detail::kMaxDtUs));
  if (o.threshold) check_range(method, "threshold", *o.threshold, 0, 1e9);
  if (o.window) check_range(method, "window", *o.window, 1, 4096);
  if (o.radius) {
    if (window_filter)
      check_range(method, "radius", *o.radius, 0, 65534);
    else
      check_range(method, "radius", *o.radius, 1, 15);
  }
  if (o.k) {
    double kmax = 1;
    if (method == "stcf") kmax = (2 * *o.radius + 1) * (2 * *o.radius + 1) - 1;
    if (method == "knoise") kmax = 6;
    if (method == "dwf") kmax = 2 * *o.window;
    if (method == "fwf") kmax = *o.window;
    check_range(method, "k", *o.k, 1, kmax);
  }

  if (method == "baf") return detail::make_baf(g, o);
  if (method == "stcf") return detail::make_stcf(g, o);
  if (method == "knoise") return detail::make_knoise(g, o);
  if (method == "ynoise") return detail::make_ynoise(g, o);
  if (method == "ts") return detail::make_ts(g, o);
  if (method == "dwf") return detail::make_dwf(g, o, true);
  return detail::make_dwf(g, o, false);  // fwf
}

void EventFilter::classify(const EventBuffer& chunk, std::vector<uint8_t>& keep,
                           std::vector<float>* score) {
  const size_t n = chunk.size();
  if (chunk.x.size() != n || chunk.y.size() != n || chunk.p.size() != n)
    throw std::invalid_argument("filter " + name() + ": event columns of different sizes");
  keep.resize(n);
  if (score) score->resize(n);
  if (n == 0) return;
  run(chunk, keep.data(), score ? score->data() : nullptr);
}

}  // namespace premamba::filters
