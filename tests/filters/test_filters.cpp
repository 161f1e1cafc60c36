// The classic denoisers (filters.hpp): decisions on constructed patterns, the dt boundary,
// borders, polarity, self-support, determinism under re-chunking, quality on a generated
// labelled stream, and the `premamba filter` command.
#include <sys/wait.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <random>

#include "premamba/filters.hpp"
#include "premamba/io.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::filters;
using namespace premamba::testing;

namespace {

const Geometry kG{64, 48};

struct Ev {
  int x, y;
  int64_t t;
  int p = 1;
};

EventBuffer make(const std::vector<Ev>& v, Geometry g = kG) {
  EventBuffer b;
  b.geometry = g;
  for (const Ev& e : v) b.push_back(uint16_t(e.x), uint16_t(e.y), e.t, uint8_t(e.p));
  return b;
}

std::vector<uint8_t> decide(const std::string& m, const EventBuffer& ev, FilterOptions o = {},
                            Geometry g = kG) {
  auto f = make_filter(m, g, o);
  std::vector<uint8_t> keep;
  f->classify(ev, keep);
  return keep;
}
bool last_kept(const std::string& m, const std::vector<Ev>& v, FilterOptions o = {},
               Geometry g = kG) {
  return decide(m, make(v, g), o, g).back() != 0;
}
float last_score(const std::string& m, const std::vector<Ev>& v, FilterOptions o = {}) {
  auto f = make_filter(m, kG, o);
  std::vector<uint8_t> keep;
  std::vector<float> score;
  f->classify(make(v), keep, &score);
  return score.back();
}

const std::vector<std::string> kAll = {"baf", "stcf", "knoise", "ynoise", "ts", "dwf", "fwf"};
const std::vector<std::string> kDtMethods = {"baf", "stcf", "knoise", "ynoise"};

/// The 8 neighbours of (x, y) at t0, t0 + 1, ... (polarity p), inside the sensor.
std::vector<Ev> ring(int x, int y, int64_t t0, int p = 1, Geometry g = kG) {
  std::vector<Ev> v;
  for (int dy = -1; dy <= 1; ++dy)
    for (int dx = -1; dx <= 1; ++dx) {
      if ((dx == 0 && dy == 0) || x + dx < 0 || y + dy < 0 || x + dx >= g.width ||
          y + dy >= g.height)
        continue;
      v.push_back({x + dx, y + dy, t0 + int64_t(v.size()), p});
    }
  return v;
}
std::vector<Ev> cat(std::vector<Ev> a, const std::vector<Ev>& b) {
  a.insert(a.end(), b.begin(), b.end());
  return a;
}

/// Labelled stream: a 12 px wide bar over the middle half of the rows sweeping right at `speed`
/// px/ms (ON leading edge, OFF trailing edge, 300 us jitter per pixel; wrapping around) and
/// uniform noise at noise_hz per pixel.
/// label 0 = signal (edge), 1 = noise.
EventBuffer edge_and_noise(int w, int h, int64_t duration_us, double speed, double noise_hz,
                           uint64_t seed) {
  std::mt19937_64 rng(seed);
  struct E {
    int64_t t;
    uint16_t x, y;
    uint8_t p;
    int8_t label;
  };
  std::vector<E> ev;
  for (int edge = 0; edge < 2; ++edge) {
    const double lag = edge == 0 ? 0 : 12;
    for (int64_t u = 0;; ++u) {
      const double t_ms = (double(u) + lag) / speed;
      if (t_ms * 1000 >= double(duration_us)) break;
      const int x = int(u % w);
      for (int y = h / 4; y < h - h / 4; ++y) {
        const int64_t t = int64_t(t_ms * 1000) + int64_t(rng() % 300);
        if (t < duration_us) ev.push_back({t, uint16_t(x), uint16_t(y), uint8_t(edge == 0), 0});
      }
    }
  }
  std::exponential_distribution<double> gap(noise_hz * w * h / 1e6);
  for (double t = gap(rng); t < double(duration_us); t += gap(rng))
    ev.push_back({int64_t(t), uint16_t(rng() % uint64_t(w)), uint16_t(rng() % uint64_t(h)),
                  uint8_t(rng() & 1), 1});
  std::stable_sort(ev.begin(), ev.end(), [](const E& a, const E& b) { return a.t < b.t; });
  EventBuffer out;
  out.geometry = {w, h};
  for (const E& e : ev) {
    out.push_back(e.x, e.y, e.t, e.p);
    out.label.push_back(e.label);
  }
  return out;
}

struct Decisions {
  std::vector<uint8_t> keep;
  std::vector<float> score;
};
Decisions run_chunked(EventFilter& f, const EventBuffer& ev, size_t chunk) {
  Decisions r;
  std::vector<uint8_t> k;
  std::vector<float> s;
  for (size_t i = 0; i < ev.size(); i += chunk) {
    f.classify(ev.slice(i, std::min(ev.size(), i + chunk)), k, &s);
    r.keep.insert(r.keep.end(), k.begin(), k.end());
    r.score.insert(r.score.end(), s.begin(), s.end());
  }
  return r;
}

FilterOptions pol(bool match) {
  FilterOptions o;
  o.match_polarity = match;
  return o;
}

}  // namespace

// ---------------------------------------------------------------------------------------------

TEST(FilterRegistry, MethodsInfosAndDefaults) {
  EXPECT_EQ(filter_methods(), kAll);
  for (const MethodInfo& m : filter_method_infos()) {
    SCOPED_TRACE(m.name);
    auto f = make_filter(m.name, kG);
    EXPECT_EQ(f->name(), m.name);
    EXPECT_EQ(f->options().to_string(), m.defaults.to_string());
    EXPECT_EQ(f->describe(), m.name + " " + m.defaults.to_string());
    EXPECT_FALSE(m.title.empty());
    EXPECT_FALSE(m.source.empty());
    EXPECT_FALSE(m.score.empty());
    ASSERT_FALSE(m.sweep.values.empty());
    EXPECT_TRUE(std::is_sorted(m.sweep.values.begin(), m.sweep.values.end()));
    EXPECT_NE(std::find(m.params.begin(), m.params.end(), m.sweep.param), m.params.end());
    // Every sweep value makes a valid filter.
    for (double v : m.sweep.values)
      EXPECT_NO_THROW(make_filter(m.name, kG, with_param({}, m.sweep.param, v)));
  }
  EXPECT_EQ(filter_method_info("stcf").defaults.k, 2);
  EXPECT_EQ(filter_method_info("baf").defaults.dt_us, 2000);
  EXPECT_EQ(filter_method_info("dwf").defaults.window, 36);
  EXPECT_EQ(filter_method_info("dwf").defaults.radius, 9);
  EXPECT_EQ(filter_method_info("ts").defaults.threshold, 0.2);
  EXPECT_FALSE(*filter_method_info("baf").defaults.match_polarity);
  EXPECT_TRUE(*filter_method_info("stcf").defaults.match_polarity);
}

TEST(FilterRegistry, ErrorsNameTheProblem) {
  try {
    make_filter("red", kG);
    FAIL() << "no error for an unknown method";
  } catch (const std::invalid_argument& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find("'red'"), std::string::npos) << msg;
    for (const auto& m : kAll) EXPECT_NE(msg.find(m), std::string::npos) << msg;
  }
  FilterOptions k3;
  k3.k = 3;
  EXPECT_THROW(make_filter("ts", kG, k3), std::invalid_argument);
  EXPECT_THROW(make_filter("dwf", kG, pol(true)), std::invalid_argument);
  EXPECT_THROW(make_filter("baf", Geometry{}), std::invalid_argument);
  FilterOptions bad;
  bad.k = 9;  // 8 neighbours at radius 1
  EXPECT_THROW(make_filter("stcf", kG, bad), std::invalid_argument);
  bad.k = 8;
  EXPECT_NO_THROW(make_filter("stcf", kG, bad));
  FilterOptions neg;
  neg.dt_us = -1;
  EXPECT_THROW(make_filter("baf", kG, neg), std::invalid_argument);
  neg.dt_us = int64_t(1) << 40;
  EXPECT_THROW(make_filter("knoise", kG, neg), std::invalid_argument);
  FilterOptions r0;
  r0.radius = 0;
  EXPECT_THROW(make_filter("ynoise", kG, r0), std::invalid_argument);
  EXPECT_NO_THROW(make_filter("dwf", kG, r0));
  EXPECT_THROW(with_param({}, "sigma", 1), std::invalid_argument);
  EXPECT_EQ(*with_param({}, "dt_us", 1500).dt_us, 1500);
  EXPECT_EQ(*with_param({}, "threshold", 0.25).threshold, 0.25);
  EXPECT_EQ(*with_param({}, "radius", 4).radius, 4);
}

TEST(FilterBasics, EmptyChunk) {
  for (const auto& m : kAll) {
    auto f = make_filter(m, kG);
    std::vector<uint8_t> keep(5, 7);
    std::vector<float> score(3, 1);
    EventBuffer empty;
    f->classify(empty, keep, &score);
    EXPECT_TRUE(keep.empty()) << m;
    EXPECT_TRUE(score.empty()) << m;
    // ...and the state is untouched: a supported event after it is still judged the same.
    const std::vector<Ev> v = cat(ring(20, 20, 1000), {{20, 20, 1100}});
    f->classify(make(v), keep);
    f->classify(empty, keep);
    EXPECT_TRUE(keep.empty());
    EXPECT_EQ(decide(m, make(v)).back(), 1) << m;
  }
}

TEST(FilterBasics, IsolatedEventRemoved) {
  for (const auto& m : kAll) {
    EXPECT_FALSE(last_kept(m, {{32, 24, 1000}})) << m;
    // Far from an earlier cluster, and long after it near it.
    EXPECT_FALSE(last_kept(m, cat(ring(5, 5, 1000), {{40, 40, 1100}}))) << m;
  }
  for (const auto& m : kDtMethods)
    EXPECT_FALSE(last_kept(m, cat(ring(20, 20, 1000), {{20, 20, 1000 + 10 * 2000}}))) << m;
  // TS: a long-stale neighbourhood has a surface near 0.
  EXPECT_FALSE(last_kept("ts", cat(ring(20, 20, 1000), {{20, 20, 1000 + 10 * 2000}})));
}

TEST(FilterBasics, SupportedEventKept) {
  for (const auto& m : kAll) {
    EXPECT_TRUE(last_kept(m, cat(ring(32, 24, 1000), {{32, 24, 1100}}))) << m;
    EXPECT_TRUE(last_kept(m, cat(ring(32, 24, 1000, 0), {{32, 24, 1100, 0}}))) << m;
  }
  // Minimal support per method.
  EXPECT_TRUE(last_kept("baf", {{31, 23, 1000}, {32, 24, 1500}}));
  EXPECT_FALSE(last_kept("stcf", {{31, 23, 1000}, {32, 24, 1500}}));  // k = 2
  EXPECT_TRUE(last_kept("stcf", {{31, 23, 1000}, {33, 25, 1001}, {32, 24, 1500}}));
  EXPECT_TRUE(last_kept("knoise", {{31, 23, 1000}, {32, 24, 1500}}));
  EXPECT_TRUE(last_kept("knoise", {{32, 25, 1000}, {32, 24, 1500}}));   // same column, next row
  EXPECT_FALSE(last_kept("knoise", {{30, 24, 1000}, {32, 24, 1500}}));  // 2 px away
  EXPECT_TRUE(last_kept("ynoise", {{31, 23, 1000}, {32, 24, 1500}}));
  EXPECT_TRUE(last_kept("ts", {{31, 23, 1000}, {32, 24, 1500}}));
  EXPECT_TRUE(last_kept("dwf", {{25, 24, 1000}, {32, 24, 1500}}));   // L1 distance 7 <= 9
  EXPECT_FALSE(last_kept("dwf", {{22, 24, 1000}, {32, 24, 1500}}));  // 10
  EXPECT_TRUE(last_kept("fwf", {{28, 19, 1000}, {32, 24, 1500}}));   // 4 + 5
  // Radius 2: a neighbour 2 px away supports.
  FilterOptions r2;
  r2.radius = 2;
  for (const char* m : {"baf", "ynoise", "ts"}) {
    EXPECT_TRUE(last_kept(m, {{30, 22, 1000}, {32, 24, 1500}}, r2)) << m;
    EXPECT_FALSE(last_kept(m, {{30, 22, 1000}, {32, 24, 1500}})) << m;
  }
  EXPECT_TRUE(last_kept("stcf", {{30, 22, 1000}, {34, 26, 1001}, {32, 24, 1500}}, r2));
}

// Support exactly dt old counts, dt + 1 us old does not (every dt method, default and other dt).
TEST(FilterBasics, DtBoundaryIsInclusive) {
  for (int64_t dt : {int64_t(2000), int64_t(0), int64_t(12345)}) {
    FilterOptions o;
    o.dt_us = dt;
    for (const auto& m : kDtMethods) {
      SCOPED_TRACE(m + " dt " + std::to_string(dt));
      std::vector<Ev> support = {{31, 24, 1000}};
      if (m == "stcf") support.push_back({33, 24, 1000});
      EXPECT_TRUE(last_kept(m, cat(support, {{32, 24, 1000 + dt}}), o));
      EXPECT_FALSE(last_kept(m, cat(support, {{32, 24, 1000 + dt + 1}}), o));
    }
    // STCF: the second support one microsecond too old.
    EXPECT_FALSE(last_kept("stcf", {{31, 24, 999}, {33, 24, 1000}, {32, 24, 1000 + dt}}, o));
  }
  // TS: one fired neighbour tau old gives exp(-1); the threshold is inclusive.
  const std::vector<Ev> v = {{31, 24, 1000}, {32, 24, 3000}};
  EXPECT_NEAR(last_score("ts", v), std::exp(-1.0), 1e-6);
  FilterOptions lo, hi;
  lo.threshold = std::exp(-1.0) - 1e-5;
  hi.threshold = std::exp(-1.0) + 1e-5;
  EXPECT_TRUE(last_kept("ts", v, lo));
  EXPECT_FALSE(last_kept("ts", v, hi));
  // Mean over fired pixels: one fresh (age 0) and one tau old neighbour.
  EXPECT_NEAR(last_score("ts", {{31, 24, 1000}, {33, 24, 3000}, {32, 24, 3000}}),
              0.5 * (1 + std::exp(-1.0)), 1e-6);
  // DWF / FWF: the distance bound is inclusive.
  for (const char* m : {"dwf", "fwf"}) {
    FilterOptions r3;
    r3.radius = 3;
    EXPECT_TRUE(last_kept(m, {{29, 24, 1000}, {32, 24, 1001}}, r3)) << m;
    EXPECT_TRUE(last_kept(m, {{31, 22, 1000}, {32, 24, 1001}}, r3)) << m;
    EXPECT_FALSE(last_kept(m, {{28, 24, 1000}, {32, 24, 1001}}, r3)) << m;
    EXPECT_FALSE(last_kept(m, {{30, 23, 1000}, {36, 27, 1001}, {32, 28, 1002}}, r3)) << m;
  }
}

TEST(FilterBasics, WindowFiltersForgetByCount) {
  // FWF: the supporting event falls out of a window of L = 4 after 4 more (far) events.
  FilterOptions o;
  o.window = 4;
  const std::vector<Ev> far = {{0, 0, 1001}, {63, 0, 1002}, {0, 47, 1003}, {63, 47, 1004}};
  EXPECT_TRUE(last_kept(
      "fwf", cat(cat({{31, 24, 1000}}, {far.begin(), far.end() - 1}), {{32, 24, 1005}}), o));
  EXPECT_FALSE(last_kept("fwf", cat(cat({{31, 24, 1000}}, far), {{32, 24, 1005}}), o));
  // DWF: noise events go to the noise window; a signal event stays in the signal window while
  // noise flows through the other one.
  std::vector<Ev> v = {{31, 24, 1000}, {32, 24, 1001}};  // noise, then signal (supported)
  for (int i = 0; i < 8; ++i) v.push_back({20 * (i % 4), i < 4 ? 0 : 47, 1002 + i});  // noise
  v.push_back({33, 24, 2000});
  const auto keep = decide("dwf", make(v), o);
  EXPECT_EQ(keep, (std::vector<uint8_t>{0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 1}));
  EXPECT_FALSE(last_kept("fwf", v, o));  // one window: the noise pushed (32, 24) out
}

TEST(FilterBorders, CornersEdgesAndOutside) {
  const int W = kG.width, H = kG.height;
  const std::vector<std::array<int, 2>> corners = {{0, 0}, {W - 1, 0}, {0, H - 1}, {W - 1, H - 1}};
  for (const auto& m : kAll) {
    SCOPED_TRACE(m);
    for (const auto& c : corners) {
      EXPECT_FALSE(last_kept(m, {{c[0], c[1], 1000}}));
      EXPECT_TRUE(last_kept(m, cat(ring(c[0], c[1], 1000), {{c[0], c[1], 1100}})));
    }
    for (int x : {0, W / 2, W - 1}) {  // top and bottom edges
      EXPECT_TRUE(last_kept(m, cat(ring(x, 0, 1000), {{x, 0, 1100}})));
      EXPECT_TRUE(last_kept(m, cat(ring(x, H - 1, 1000), {{x, H - 1, 1100}})));
    }
    // No wrap: the pixel across the sensor is no neighbour.
    if (m != "dwf" && m != "fwf") {
      EXPECT_FALSE(last_kept(m, {{W - 1, 10, 1000}, {W - 1, 11, 1001}, {0, 10, 1100}}));
      EXPECT_FALSE(last_kept(m, {{10, H - 1, 1000}, {11, H - 1, 1001}, {10, 0, 1100}}));
    }
    // Events outside the geometry are removed and leave no trace.
    const auto keep = decide(m, make({{W, 10, 1000}, {W + 5, H + 5, 1001}, {W - 1, 10, 1100}}));
    EXPECT_EQ(keep, (std::vector<uint8_t>{0, 0, 0}));
  }
  // A 1x1 sensor: nothing to support anything (except self-support methods).
  for (const auto& m : {"baf", "stcf", "knoise"})
    EXPECT_FALSE(last_kept(m, {{0, 0, 1000}, {0, 0, 1001}}, {}, Geometry{1, 1})) << m;
  for (const auto& m : {"ynoise", "ts", "dwf", "fwf"})
    EXPECT_TRUE(last_kept(m, {{0, 0, 1000}, {0, 0, 1001}}, {}, Geometry{1, 1})) << m;
}

TEST(FilterPolarity, AsDocumented) {
  const std::vector<Ev> opposite = cat(ring(32, 24, 1000, 0), {{32, 24, 1100, 1}});
  // BAF, DWF, FWF ignore polarity; the others require a match.
  for (const auto& m : {"baf", "dwf", "fwf"}) EXPECT_TRUE(last_kept(m, opposite)) << m;
  for (const auto& m : {"stcf", "knoise", "ynoise", "ts"}) {
    EXPECT_FALSE(last_kept(m, opposite)) << m;
    EXPECT_TRUE(last_kept(m, opposite, pol(false))) << m;
    EXPECT_TRUE(last_kept(m, cat(ring(32, 24, 1000, 1), {{32, 24, 1100, 1}}), pol(true))) << m;
  }
  EXPECT_FALSE(last_kept("baf", opposite, pol(true)));
  // The map keeps the last event's polarity: a same-polarity event overwritten by an opposite
  // one no longer supports.
  const std::vector<Ev> overwritten = {{31, 24, 1000, 1},
                                       {33, 24, 1001, 1},
                                       {31, 24, 1002, 0},
                                       {33, 24, 1003, 0},
                                       {32, 24, 1100, 1}};
  EXPECT_FALSE(last_kept("stcf", overwritten));
  EXPECT_FALSE(last_kept("ynoise", overwritten));
  EXPECT_TRUE(last_kept("stcf", overwritten, pol(false)));
  // TS keeps one surface per polarity: the ON surface still has the ON events.
  EXPECT_TRUE(last_kept("ts", overwritten));
}

TEST(FilterSelfSupport, OwnPreviousEvent) {
  const std::vector<Ev> twice = {{32, 24, 1000}, {32, 24, 1100}};
  for (const auto& m : {"baf", "stcf", "knoise"}) EXPECT_FALSE(last_kept(m, twice)) << m;
  for (const auto& m : {"ynoise", "ts", "dwf", "fwf"}) EXPECT_TRUE(last_kept(m, twice)) << m;
}

TEST(FilterClock, OutOfOrderAndLongStreams) {
  // A neighbour event slightly in the future counts as recent.
  for (const auto& m : {"baf", "knoise", "ynoise", "ts"})
    EXPECT_TRUE(last_kept(m, {{31, 24, 1010}, {32, 24, 1000}})) << m;
  // Offsetting every timestamp by hours changes nothing.
  const EventBuffer s = edge_and_noise(64, 48, 200000, 1.0, 20, 3);
  EventBuffer late = s;
  for (auto& t : late.t) t += int64_t(3) * 3600 * 1000000;
  for (const auto& m : kAll) {
    auto a = make_filter(m, kG), b = make_filter(m, kG);
    EXPECT_EQ(run_chunked(*a, s, 4096).keep, run_chunked(*b, late, 4096).keep) << m;
  }
  // A stream of 40 minutes (several re-basings of the int32 maps): pairs one second apart.
  for (const auto& m : {"baf", "knoise", "ynoise"}) {
    std::vector<Ev> v;
    for (int j = 0; j < 2400; ++j) {
      const int64_t T = int64_t(j) * 1000000 + 5;
      v.push_back({10 + j % 40, 20, T});
      v.push_back({11 + j % 40, 20, T + (j % 2 ? 2000 : 2001)});
    }
    const auto keep = decide(m, make(v));
    for (int j = 0; j < 2400; ++j) {
      ASSERT_EQ(keep[size_t(2 * j)], 0) << m << " pair " << j;
      ASSERT_EQ(keep[size_t(2 * j + 1)], j % 2) << m << " pair " << j;
    }
  }
  // After a 30 minute gap, a pixel that fired before it still counts as fired (value ~0) in
  // the TS mean.
  const int64_t gap = int64_t(30) * 60 * 1000000;
  EXPECT_NEAR(last_score("ts", {{31, 24, 0}, {33, 24, gap}, {32, 24, gap + 100}}),
              0.5 * std::exp(-100.0 / 2000), 1e-6);
  // A backwards jump of more than ~9 minutes resets the state.
  EXPECT_FALSE(last_kept("baf", {{31, 24, gap}, {32, 24, 1000}}));
  EXPECT_TRUE(
      last_kept("baf", {{31, 24, 1000}, {33, 24, gap}, {31, 25, gap + 10}, {32, 24, gap + 20}}));
}

TEST(FilterDeterminism, SameInputSameDecisionsWhateverTheChunking) {
  EventBuffer s = edge_and_noise(64, 48, 300000, 2.0, 30, 11);
  const EventBuffer r = random_events(20000, 64, 48, 5);
  EventBuffer both = s;
  for (size_t i = 0; i < r.size(); ++i)  // after s, in time order
    both.push_back(r.x[i], r.y[i], r.t[i] + s.t.back(), r.p[i]);
  for (const auto& m : kAll) {
    SCOPED_TRACE(m);
    auto f = make_filter(m, kG);
    const Decisions whole = run_chunked(*f, both, both.size());
    ASSERT_EQ(whole.keep.size(), both.size());
    for (size_t chunk : {size_t(1), size_t(7), size_t(1000), size_t(65536)}) {
      auto g = make_filter(m, kG);
      const Decisions c = run_chunked(*g, both, chunk);
      EXPECT_EQ(c.keep, whole.keep) << "chunk " << chunk;
      EXPECT_EQ(c.score, whole.score) << "chunk " << chunk;
    }
    f->reset();
    const Decisions again = run_chunked(*f, both, 333);
    EXPECT_EQ(again.keep, whole.keep) << "after reset";
    EXPECT_EQ(again.score, whole.score) << "after reset";
    // Decisions are not trivial.
    const size_t kept = size_t(std::count(whole.keep.begin(), whole.keep.end(), 1));
    EXPECT_GT(kept, 100u);
    EXPECT_GT(both.size() - kept, 100u);
    // keep == (score >= cut)
    for (size_t i = 0; i < both.size(); ++i)
      ASSERT_EQ(whole.keep[i], double(whole.score[i]) >= f->score_cut() ? 1 : 0) << i;
  }
}

// baf, stcf, ts: one run's scores give every sweep value's decisions.
TEST(FilterScore, ScoreSpansTheSweep) {
  const EventBuffer s = edge_and_noise(64, 48, 300000, 2.0, 30, 13);
  for (const MethodInfo& m : filter_method_infos()) {
    if (!m.score_spans_sweep) continue;
    SCOPED_TRACE(m.name);
    auto f = make_filter(m.name, kG);
    const Decisions base = run_chunked(*f, s, 5000);
    for (double v : m.sweep.values) {
      auto g = make_filter(m.name, kG, with_param({}, m.sweep.param, v));
      const Decisions at = run_chunked(*g, s, 5000);
      const double cut = m.sweep_cut(v);
      EXPECT_EQ(g->score_cut(), cut);
      size_t diff = 0;
      for (size_t i = 0; i < s.size(); ++i) diff += at.keep[i] != (double(base.score[i]) >= cut);
      EXPECT_EQ(diff, 0u) << m.sweep.param << " = " << v;
    }
  }
}

TEST(FilterQuality, MovingEdgeAndUniformNoise) {
  // 346x260 (the DAVIS346 of the EventRain recordings), an edge at 2 px/ms, 1 Hz/pixel noise.
  const Geometry g{346, 260};
  const EventBuffer s = edge_and_noise(g.width, g.height, 400000, 2.0, 1.0, 17);
  size_t signal = 0, noise = 0;
  for (int8_t l : s.label) (l == 0 ? signal : noise)++;
  ASSERT_GT(noise, 20000u);
  ASSERT_GT(signal, 80000u);
  for (const auto& m : kAll) {
    auto f = make_filter(m, g);
    const Decisions r = run_chunked(*f, s, size_t(1) << 16);
    size_t sk = 0, nr = 0;
    for (size_t i = 0; i < s.size(); ++i) {
      if (s.label[i] == 0)
        sk += r.keep[i];
      else
        nr += !r.keep[i];
    }
    const double sr = double(sk) / double(signal), rr = double(nr) / double(noise);
    std::printf("  %-7s signal kept %.3f  noise removed %.3f\n", m.c_str(), sr, rr);
    EXPECT_GT(sr, 0.7) << m;
    EXPECT_GT(rr, 0.7) << m;
  }
}

// ---------------------------------------------------------------------------------------------
// premamba filter

namespace {
CmdResult cli(const std::string& args) {
  return run_cli(args);
}
const std::string kSample = source_dir() + "/samples/rainy_street.raw";
}  // namespace

TEST(FilterCli, EmitsWhatTheLibraryDecides) {
  TempDir dir;
  const EventBuffer ev = read_events(kSample);
  ASSERT_TRUE(ev.geometry.known());
  for (const std::string m : {"knoise", "stcf", "dwf"}) {
    SCOPED_TRACE(m);
    auto f = make_filter(m, ev.geometry);
    std::vector<uint8_t> keep;
    f->classify(ev, keep);
    std::vector<uint8_t> removed(keep.size());
    for (size_t i = 0; i < keep.size(); ++i) removed[i] = !keep[i];

    const CmdResult r = cli("filter -q " + kSample + " " + dir.file(m + ".npz") + " --method " + m);
    ASSERT_EQ(r.code, 0) << r.out;
    expect_same_events(read_events(dir.file(m + ".npz")), ev.select(keep));

    const CmdResult n = cli("filter " + kSample + " " + dir.file(m + "_noise.h5") + " --method " +
                            m + " --emit noise");
    ASSERT_EQ(n.code, 0) << n.out;
    expect_same_events(read_events(dir.file(m + "_noise.h5")), ev.select(removed));
    EXPECT_NE(n.out.find(std::to_string(ev.size()) + " events in"), std::string::npos) << n.out;

    const CmdResult a = cli("filter -q " + kSample + " " + dir.file(m + "_all.npz") + " --method " +
                            m + " --emit all");
    ASSERT_EQ(a.code, 0) << a.out;
    const EventBuffer all = read_events(dir.file(m + "_all.npz"));
    expect_same_events(all, ev);
    ASSERT_TRUE(all.has_labels());
    for (size_t i = 0; i < all.size(); ++i)
      ASSERT_EQ(all.label[i], keep[i] ? kLabelBackground : kLabelRain) << i;
  }
}

TEST(FilterCli, OptionsFormatsAndLabelledInput) {
  TempDir dir;
  const EventBuffer ev = read_events(kSample);
  FilterOptions o;
  o.dt_us = 5000;
  o.match_polarity = true;
  auto f = make_filter("baf", ev.geometry, o);
  std::vector<uint8_t> keep;
  f->classify(ev, keep);
  const CmdResult r = cli("filter -q " + kSample + " " + dir.file("b.raw") +
                          " --method baf --dt-us 5000 --polarity match --to evt2");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_EQ(detect_format(dir.file("b.raw")), Format::Evt2);
  expect_same_events(read_events(dir.file("b.raw")), ev.select(keep));

  FilterOptions t;
  t.threshold = 0.5;
  t.radius = 2;
  auto ts = make_filter("ts", ev.geometry, t);
  ts->classify(ev, keep);
  ASSERT_EQ(cli("filter -q " + kSample + " " + dir.file("t.txt") +
                " --method ts --threshold 0.5 --radius 2")
                .code,
            0);
  expect_same_events(read_events(dir.file("t.txt"), {Format::Auto, ev.geometry}), ev.select(keep));

  // A labelled input: the summary scores the decisions against the labels.
  const CmdResult l = cli("filter " + source_dir() + "/samples/rainy_street_labelled.npz " +
                          dir.file("l.npz") + " --method ynoise");
  ASSERT_EQ(l.code, 0) << l.out;
  EXPECT_NE(l.out.find("SR "), std::string::npos) << l.out;
  EXPECT_NE(l.out.find("ynoise dt_us=2000"), std::string::npos) << l.out;
  EXPECT_FALSE(read_events(dir.file("l.npz")).has_labels());  // input labels stay out
}

TEST(FilterCli, BadMethodOrOptionFailsCleanly) {
  TempDir dir;
  const CmdResult r = cli("filter " + kSample + " " + dir.file("out.npz") + " --method red");
  EXPECT_NE(r.code, 0);
  for (const auto& m : kAll) EXPECT_NE(r.out.find(m), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("unknown filter method 'red'"), std::string::npos) << r.out;
  const CmdResult k = cli("filter " + kSample + " " + dir.file("out.npz") + " --method ts --k 3");
  EXPECT_NE(k.code, 0);
  EXPECT_NE(k.out.find("does not take k"), std::string::npos) << k.out;
  EXPECT_NE(cli("filter " + kSample + " " + dir.file("out.npz") + " --method baf --emit rain").code,
            0);
  EXPECT_NE(cli("filter " + kSample + " " + dir.file("out.npz") + " --method stcf --k 0").code, 0);
  EXPECT_NE(cli("filter " + kSample + " " + dir.file("out.npz")).code, 0);  // --method required
  size_t files = 0;
  for (auto& e : std::filesystem::directory_iterator(dir.path())) files += e.is_regular_file();
  EXPECT_EQ(files, 0u) << "an output was left behind";
}
