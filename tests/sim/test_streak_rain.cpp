// The event-space rain generator (streak_rain.hpp): each effect it models, checked on its own,
// and the labels of a simulation that uses it, checked against an independent reproduction.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <tuple>

#include "premamba/sim.hpp"
#include "premamba/streak_rain.hpp"
#include "sim/simulate_internal.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::sim;

namespace {

/// A draw with every random effect off: no mismatch, refractory, jitter or noise, a fast pixel.
StreakDraw plain_draw() {
  StreakDraw d;
  d.threshold_on = d.threshold_off = 0.2;
  d.mismatch = 0;
  d.refractory_us = 0;
  d.jitter_us = 0;
  d.cutoff_hz = 1e6;
  d.shot_noise_hz = d.leak_hz = d.hot_pixel_share = 0;
  d.splash_share = d.lens_drops_per_s = 0;
  return d;
}

using Key = std::tuple<int, int, int64_t, int>;
std::multiset<Key> keys(const EventBuffer& ev) {
  std::multiset<Key> k;
  for (size_t i = 0; i < ev.size(); ++i) k.insert({ev.x[i], ev.y[i], ev.t[i], ev.p[i]});
  return k;
}

bool sorted_by_time(const EventBuffer& ev) {
  for (size_t i = 1; i < ev.size(); ++i)
    if (ev.t[i] < ev.t[i - 1]) return false;
  return true;
}

}  // namespace

TEST(StreakRain, StaticBlobFiresItsThresholdCrossingsInOrder) {
  // A bright blob of amplitude 0.9 at one place: its centre pixel rises through 0.9 / 0.2,
  // four or five levels (the initial reference is in (-0.2, 0]), with ON events before the
  // peak time and as many OFF events as levels it falls back through after it.
  const StreakDraw d = plain_draw();
  StreakRain rain(40, 30, 50, d, 1);
  StreakRain::Blob b;
  b.x0 = 20.5;
  b.y0 = 15.5;
  b.t0_us = 50000;
  b.sigma_px = 2;
  b.amplitude = 0.9;
  b.life_s = 5e-3;
  b.key = 3;
  EventBuffer ev;
  rain.blob_events(b, ev);
  std::vector<std::pair<int64_t, int>> centre;
  double reach = 0;
  for (size_t i = 0; i < ev.size(); ++i) {
    reach = std::max(reach, std::hypot(ev.x[i] + 0.5 - b.x0, ev.y[i] + 0.5 - b.y0));
    if (ev.x[i] == 20 && ev.y[i] == 15) centre.push_back({ev.t[i], ev.p[i]});
  }
  std::sort(centre.begin(), centre.end());
  const size_t n_on = size_t(
      std::count_if(centre.begin(), centre.end(), [](const auto& e) { return e.second == 1; }));
  EXPECT_TRUE(n_on == 4 || n_on == 5) << n_on;
  // On the way down it passes every level but the last: the reference ends in (0, theta].
  EXPECT_EQ(centre.size() - n_on, n_on - 1);
  for (size_t i = 0; i < centre.size(); ++i) {
    EXPECT_EQ(centre[i].second, i < n_on ? 1 : 0) << "ON before the peak, OFF after";
    EXPECT_EQ(centre[i].first < 50000, i < n_on);
  }
  // Bumps under a tenth of the threshold are left out: nothing beyond sigma sqrt(2 ln(A / 0.02)).
  EXPECT_LE(reach, 2 * std::sqrt(2 * std::log(0.9 / 0.02)) + 0.75);
  EXPECT_GT(reach, 2 * std::sqrt(2 * std::log(0.9 / 0.2)));
  // A dark blob: OFF first.
  b.amplitude = -0.9;
  EventBuffer dark;
  rain.blob_events(b, dark);
  int64_t first_t = INT64_MAX;
  int first_p = -1;
  for (size_t i = 0; i < dark.size(); ++i)
    if (dark.x[i] == 20 && dark.y[i] == 15 && dark.t[i] < first_t)
      first_t = dark.t[i], first_p = dark.p[i];
  EXPECT_EQ(first_p, 0);
}

TEST(StreakRain, MovingBlobFiresAlongItsPathInTime) {
  const StreakDraw d = plain_draw();
  StreakRain rain(200, 150, 50, d, 1);
  StreakRain::Blob b;
  b.x0 = 100;
  b.y0 = 75;
  b.t0_us = 100000;
  b.vx = 1000;  // 30 degrees from vertical, 2000 px/s
  b.vy = 1732;
  b.sigma_px = 1;
  b.amplitude = 0.8;
  b.key = 9;
  EventBuffer ev;
  rain.blob_events(b, ev);
  ASSERT_GT(ev.size(), 300u);  // the whole path across the sensor
  const double v = std::hypot(b.vx, b.vy), ux = b.vx / v, uy = b.vy / v;
  for (size_t i = 0; i < ev.size(); ++i) {
    const double px = ev.x[i] + 0.5 - b.x0, py = ev.y[i] + 0.5 - b.y0;
    const double along = px * ux + py * uy, lateral = px * uy - py * ux;
    EXPECT_LE(std::fabs(lateral), std::sqrt(2 * std::log(0.8 / 0.02)) + 1e-9);
    // Each pixel fires within sqrt(2 ln(A / level)) temporal sigmas (sigma / v = 0.5 ms) of the
    // blob's pass, under 6 unless the first level lies within e^-18 A of the reference.
    const double t_pass = b.t0_us + along / v * 1e6;
    EXPECT_LE(std::fabs(double(ev.t[i]) - t_pass), 6 * 1e6 / v + 1) << i;
  }
}

TEST(StreakRain, ALowerBandwidthLowersAndWidensAFastBump) {
  // The pixel's low-pass: fewer events for the same fast drop at a lower cutoff, and none once
  // the bump's peak falls under the threshold.
  StreakRain::Blob b;
  b.x0 = 50;
  b.y0 = 40;
  b.vy = 4000;
  b.sigma_px = 0.8;
  b.amplitude = 1.0;
  b.t0_us = 20000;
  b.key = 4;
  size_t previous = SIZE_MAX, full = 0;
  for (double cutoff : {1e6, 3000.0, 1000.0, 300.0, 30.0}) {
    StreakDraw d = plain_draw();
    d.cutoff_hz = cutoff;
    StreakRain rain(100, 80, 50, d, 1);
    EventBuffer ev;
    rain.blob_events(b, ev);
    EXPECT_LT(ev.size(), previous) << cutoff << " Hz";
    previous = ev.size();
    if (cutoff == 1e6) full = ev.size();
    if (cutoff == 30.0) {
      // The peak (about 0.09) is under the threshold (0.2): a pixel fires at most once, when
      // its reference lay within the peak of its next level, and never comes back down.
      EXPECT_LT(ev.size() * 10, full);
      std::set<int> seen;
      for (size_t i = 0; i < ev.size(); ++i) {
        EXPECT_TRUE(seen.insert(ev.y[i] * 100 + ev.x[i]).second);
        EXPECT_EQ(ev.p[i], 1);
      }
    }
  }
}

TEST(StreakRain, ThresholdMismatchIsPerPixelWithTheDrawnSpread) {
  StreakDraw d = plain_draw();
  StreakRain flat(64, 64, 50, d, 1);
  for (int y = 0; y < 64; y += 7)
    for (int x = 0; x < 64; x += 5) {
      EXPECT_DOUBLE_EQ(flat.threshold(x, y, true), 0.2);
      EXPECT_DOUBLE_EQ(flat.threshold(x, y, false), 0.2);
    }
  d.mismatch = 0.05;
  StreakRain spread(64, 64, 50, d, 1);
  double s = 0, s2 = 0;
  int n = 0, differ = 0;
  for (int y = 0; y < 64; ++y)
    for (int x = 0; x < 64; ++x) {
      const double l = std::log(spread.threshold(x, y, true) / 0.2);
      s += l, s2 += l * l, ++n;
      differ += spread.threshold(x, y, true) != spread.threshold(x, y, false);
    }
  const double mean = s / n, sd = std::sqrt(s2 / n - mean * mean);
  EXPECT_NEAR(sd, 0.05, 0.005);
  EXPECT_NEAR(mean, 0, 0.005);
  EXPECT_GT(differ, n * 9 / 10) << "ON and OFF thresholds mismatch independently";
}

TEST(StreakRain, EmissionDoesNotDependOnHowTimeIsCut) {
  StreakDraw d = StreakDraw::draw(StreakRanges{}, 11);
  d.jitter_us = 80;  // events move across the cuts
  d.refractory_us = 300;
  d.lens_drops_per_s = 5;
  d.splash_share = 0.5;
  StreakRain whole(120, 90, 100, d, 7), pieces(120, 90, 100, d, 7);
  EventBuffer a, b;
  whole.emit(0, 300000, a);
  int64_t t = 0;
  for (int64_t step : {1, 999, 33000, 7, 50000, 16000, 199993}) {
    pieces.emit(t, t + step, b);
    t += step;
  }
  ASSERT_EQ(t, 300000);
  ASSERT_GT(a.size(), 1000u);
  EXPECT_EQ(a.t, b.t);
  EXPECT_EQ(a.x, b.x);
  EXPECT_EQ(a.y, b.y);
  EXPECT_EQ(a.p, b.p);
  EXPECT_TRUE(sorted_by_time(a));
  EXPECT_GE(a.t.front(), 0);
  EXPECT_LT(a.t.back(), 300000);
  EXPECT_THROW(pieces.emit(0, 10, b), std::invalid_argument);  // not where the last one ended
  // Events at the same microsecond (dense rain and lens drops on a small sensor, no jitter),
  // cut every millisecond as the simulator's frames once did against one window: the same
  // events in the same order, also where the refractory period keeps one of two.
  d.jitter_us = 0;
  d.density_scale = 3;
  d.lens_drops_per_s = 20;
  StreakRain one(40, 30, 200, d, 5), ms(40, 30, 200, d, 5);
  EventBuffer c, e;
  one.emit_until(100000, c);
  for (int64_t t1 = 1000; t1 <= 100000; t1 += 1000) ms.emit_until(t1, e);
  size_t ties = 0;
  for (size_t i = 1; i < c.size(); ++i) ties += c.t[i] == c.t[i - 1];
  ASSERT_GT(ties, 100u);
  EXPECT_EQ(c.t, e.t);
  EXPECT_EQ(c.x, e.x);
  EXPECT_EQ(c.y, e.y);
  EXPECT_EQ(c.p, e.p);
}

TEST(StreakRain, RefractoryPeriodHoldsPerPixel) {
  StreakDraw d = StreakDraw::draw(StreakRanges{}, 3);
  d.threshold_on = d.threshold_off = 0.1;  // many events per pixel
  d.contrast = 1.5;
  d.density_scale = 3;
  for (double refractory : {0.0, 800.0}) {
    d.refractory_us = refractory;
    StreakRain rain(80, 60, 150, d, 2);
    EventBuffer ev;
    rain.emit(0, 200000, ev);
    ASSERT_GT(ev.size(), 500u);
    std::map<int, int64_t> last;
    int64_t closest = INT64_MAX;
    for (size_t i = 0; i < ev.size(); ++i) {
      const int px = ev.y[i] * 80 + ev.x[i];
      auto it = last.find(px);
      if (it != last.end()) closest = std::min(closest, ev.t[i] - it->second);
      last[px] = ev.t[i];
    }
    if (refractory > 0) {
      EXPECT_GE(closest, 800);
      EXPECT_GT(rain.refractory_dropped(), 0u);
    } else {
      EXPECT_LT(closest, 800) << "without a refractory period pixels fire faster";
      EXPECT_EQ(rain.refractory_dropped(), 0u);
    }
  }
}

TEST(StreakRain, NoiseHasItsRatesLeakIsOnAndHotPixelsFireAlone) {
  StreakDraw d = plain_draw();
  d.shot_noise_hz = 0.5;
  StreakRain shot(100, 100, 50, d, 1);
  EventBuffer ev;
  shot.emit_noise(0, 400000, ev);
  shot.emit_noise(400000, 1000000, ev);
  // 0.5 Hz x 10,000 pixels x 1 s = 5,000, Poisson: within 5 sigma.
  EXPECT_NEAR(double(ev.size()), 5000, 5 * std::sqrt(5000.0));
  EXPECT_TRUE(sorted_by_time(ev));
  const size_t on = size_t(std::count(ev.p.begin(), ev.p.end(), 1));
  EXPECT_NEAR(double(on) / double(ev.size()), 0.5, 0.05);

  d.shot_noise_hz = 0;
  d.leak_hz = 0.2;
  StreakRain leak(100, 100, 50, d, 1);
  EventBuffer lk;
  leak.emit_noise(0, 1000000, lk);
  EXPECT_NEAR(double(lk.size()), 2000, 5 * std::sqrt(2000.0));
  EXPECT_EQ(size_t(std::count(lk.p.begin(), lk.p.end(), 1)), lk.size());

  d.leak_hz = 0;
  d.hot_pixel_share = 0.001;  // 10 pixels
  d.hot_rate_hz = 200;
  StreakRain hot(100, 100, 50, d, 1);
  ASSERT_EQ(hot.hot_pixels().size(), 10u);
  EventBuffer h;
  hot.emit_noise(0, 1000000, h);
  const std::set<uint32_t> hot_set(hot.hot_pixels().begin(), hot.hot_pixels().end());
  for (size_t i = 0; i < h.size(); ++i)
    EXPECT_TRUE(hot_set.count(uint32_t(h.y[i]) * 100 + h.x[i])) << "only hot pixels fire";
  EXPECT_NEAR(double(h.size()), 2000, 5 * std::sqrt(2000.0));
}

TEST(StreakRain, DrawsCoverTheirRangesAndBadRangesNameTheField) {
  StreakRanges r;
  double lo = 1e9, hi = -1e9;
  std::set<bool> brighter;
  for (uint64_t seed = 0; seed < 200; ++seed) {
    const StreakDraw d = StreakDraw::draw(r, seed);
    lo = std::min(lo, d.cutoff_hz);
    hi = std::max(hi, d.cutoff_hz);
    EXPECT_GE(d.threshold_on, r.threshold_on.lo);
    EXPECT_LE(d.threshold_on, r.threshold_on.hi);
    EXPECT_GT(d.far_m, d.near_m);
    brighter.insert(d.bright_share > 0.5);
  }
  EXPECT_LT(lo, 400);  // log-uniform over [300, 5000]: both ends are reached
  EXPECT_GT(hi, 3500);
  EXPECT_EQ(brighter.size(), 2u);
  EXPECT_NE(StreakDraw::draw(r, 1).json(), StreakDraw::draw(r, 2).json());
  EXPECT_EQ(StreakDraw::draw(r, 1).json(), StreakDraw::draw(r, 1).json());
  r.threshold_on = {0.5, 0.1};
  try {
    (void)StreakDraw::draw(r, 1);
    FAIL() << "an empty range was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("threshold_on"), std::string::npos) << e.what();
  }
  StreakDraw d = plain_draw();
  d.far_m = 0.1;
  EXPECT_THROW(d.validate(), std::invalid_argument);
}

TEST(StreakRain, SimulationLabelsEveryStreakEventRainAndEveryRecordedEventBackground) {
  // The labels checked against an independent reproduction: the recording's events must come
  // back labelled background and exactly the events of the generator run on its own (same draw
  // and seed) labelled rain; the draw's noise (on here) is background too.
  premamba::testing::TempDir dir;
  const std::string path = dir.file("bg.npz");
  EventBuffer rec = premamba::testing::random_events(20000, 160, 120, 4);
  rec.geometry = {160, 120};
  write_events(path, rec);
  SimulateOptions o;
  o.backgrounds = {path};
  o.rates_mm_h = {60};
  o.seed = 21;
  o.generator = RainGenerator::Streak;
  o.streak.contrast = {1.0, 1.0};  // visible rain, whatever the draw
  o.streak.threshold_on = o.streak.threshold_off = {0.15, 0.15};
  std::map<int64_t, EventBuffer> windows;
  SimulationSink sink;
  sink.window = [&](double, int64_t i, const EventBuffer& e) { windows[i] = e; };
  const std::vector<SimulatedRun> runs = simulate(o, sink);
  ASSERT_EQ(runs.size(), 1u);
  // The reproduction.
  const StreakDraw draw = detail::streak_draw(o, 0);
  const int64_t t_first = *std::min_element(rec.t.begin(), rec.t.end());
  const int64_t end = int64_t(windows.size()) * o.window_us;
  StreakRain rain(160, 120, 60, draw, detail::streak_seed(o.seed, 0, 0));
  StreakRain noise(160, 120, 1, draw, detail::streak_noise_seed(o.seed, 0));
  EventBuffer want_rain, want_noise;
  rain.emit(0, end, want_rain);
  for (int64_t w = 0; w < int64_t(windows.size()); ++w)
    noise.emit_noise(w * o.window_us, (w + 1) * o.window_us, want_noise);
  EventBuffer got_rain, got_bg;
  for (const auto& [i, w] : windows) {
    ASSERT_TRUE(w.has_labels());
    for (size_t k = 0; k < w.size(); ++k)
      (w.label[k] == kLabelRain ? got_rain : got_bg).push_back(w.x[k], w.y[k], w.t[k], w.p[k]);
  }
  EventBuffer want_bg = want_noise;
  for (size_t k = 0; k < rec.size(); ++k)
    want_bg.push_back(rec.x[k], rec.y[k], rec.t[k] - t_first, rec.p[k]);
  ASSERT_GT(want_rain.size(), 1000u);
  ASSERT_GT(want_noise.size(), 0u);
  // Rain events that coincide with a background event at the same pixel and microsecond are
  // background by the membership rule (the summary's collisions).
  EXPECT_EQ(got_rain.size() + runs[0].collisions, want_rain.size());
  EXPECT_LE(runs[0].collisions, want_rain.size() / 1000);
  const auto rain_keys = keys(want_rain), bg_keys = keys(want_bg);
  for (const Key& k : keys(got_rain)) ASSERT_TRUE(rain_keys.count(k)) << "not a streak event";
  std::multiset<Key> bg_left = keys(got_bg);
  for (const Key& k : bg_keys) {
    auto it = bg_left.find(k);
    ASSERT_NE(it, bg_left.end()) << "a recorded or noise event is missing or labelled rain";
    bg_left.erase(it);
  }
  for (const Key& k : bg_left) EXPECT_TRUE(rain_keys.count(k)) << "only collisions remain";
  EXPECT_EQ(bg_left.size(), runs[0].collisions);
}

TEST(StreakRain, LayoutRecordsTheGeneratorAndEachSequencesDraw) {
  premamba::testing::TempDir dir;
  const std::string a = dir.file("a.npz"), b = dir.file("b.npz");
  EventBuffer ea = premamba::testing::random_events(3000, 64, 48, 1),
              eb = premamba::testing::random_events(3000, 96, 64, 2);
  ea.geometry = {64, 48};
  eb.geometry = {96, 64};
  write_events(a, ea);
  write_events(b, eb);
  SimulateOptions o;
  o.backgrounds = {a, b};
  o.rates_mm_h = {20, 80};
  o.generator = parse_rain_generator("streak");
  o.duration_s = 0.2;
  simulate_layout(o, dir.file("out"));
  std::ifstream f(dir.file("out/summary.json"));
  const nlohmann::json j = nlohmann::json::parse(f);
  EXPECT_EQ(j.at("generator"), "streak");
  ASSERT_EQ(j.at("runs").size(), 2u);
  for (const auto& run : j.at("runs")) {
    ASSERT_EQ(run.at("draws").size(), 2u);  // one per recording
    EXPECT_NE(run.at("draws")[0], run.at("draws")[1]);
    EXPECT_TRUE(run.contains("noise_events"));
  }
  // One camera per recording for every intensity.
  EXPECT_EQ(j.at("runs")[0].at("draws"), j.at("runs")[1].at("draws"));
  EXPECT_THROW(parse_rain_generator("esim"), std::invalid_argument);
  o.labels = LabelRule::Composite;
  o.backgrounds.clear();
  EXPECT_THROW(simulate_layout(o, dir.file("out2")), std::invalid_argument);
}
