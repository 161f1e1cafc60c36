// Rain over real recordings (simulate --background): the recording's events are exactly the
// background, the rain is rendered for its sensor, windows run on across files, time ranges and
// bad backgrounds are handled, and the layout written by the CLI reads back with the same labels.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <map>
#include <set>
#include <tuple>

#include "premamba/eventrain.hpp"
#include "premamba/io.hpp"
#include "premamba/sim.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::sim;
using namespace premamba::testing;

namespace {

struct Windows {
  std::map<int64_t, EventBuffer> clean;                  // index -> raw_data window
  std::map<double, std::map<int64_t, EventBuffer>> run;  // rate -> index -> merge_data window
  std::vector<SimulatedRun> figures;
};

Windows run_sim(const SimulateOptions& o) {
  Windows w;
  SimulationSink sink;
  sink.clean_window = [&](int64_t i, const EventBuffer& e) {
    EXPECT_FALSE(w.clean.count(i)) << "window " << i << " written twice";
    w.clean[i] = e;
  };
  sink.window = [&](double r, int64_t i, const EventBuffer& e) { w.run[r][i] = e; };
  w.figures = simulate(o, sink);
  return w;
}

/// A "recording" of `seconds` on a width x height sensor whose clock starts at `t0` (cameras'
/// clocks rarely start at 0: DVXplorer files hold times near 1.6e15 us).
EventBuffer recording(double seconds, int width, int height, int64_t t0, uint64_t seed,
                      double events_per_s = 60000) {
  EventBuffer ev = random_events(size_t(seconds * events_per_s), width, height, seed);
  const int64_t first = ev.t.front(), span = ev.t.back() - first + 1;
  for (auto& t : ev.t) t = t0 + (t - first) * int64_t(seconds * 1e6) / span;
  return ev;
}

SimulateOptions over(std::vector<std::string> files, std::vector<double> rates) {
  SimulateOptions o;
  o.backgrounds = std::move(files);
  o.rates_mm_h = std::move(rates);
  o.seed = 5;
  return o;
}

/// The background-labelled events of a run's windows, in order, with the segment's shift undone.
EventBuffer background_of(const std::map<int64_t, EventBuffer>& windows, int64_t first,
                          int64_t last, int64_t shift) {
  EventBuffer bg;
  for (int64_t i = first; i <= last; ++i) {
    const EventBuffer& w = windows.at(i);
    std::vector<uint8_t> keep(w.size());
    for (size_t k = 0; k < w.size(); ++k) keep[k] = w.label[k] == kLabelBackground;
    bg.append(w.select(keep));
  }
  for (auto& t : bg.t) t += shift;
  return bg;
}

}  // namespace

TEST(SimulateBackground, RecordingEventsAreTheBackgroundAndRainGrowsWithTheRate) {
  TempDir dir;
  const std::string a = dir.file("a.aedat4"), b = dir.file("b.npz");
  const EventBuffer ev_a = recording(0.25, 200, 150, 1605537493718345, 1);  // 3 windows
  const EventBuffer ev_b = recording(0.15, 96, 64, 0, 2);                   // 2 windows
  write_events(a, ev_a);
  write_events(b, ev_b);
  const Windows w = run_sim(over({a, b}, {10, 120}));
  ASSERT_EQ(w.clean.size(), 5u);  // window indices run on across the files
  EXPECT_EQ(w.clean.rbegin()->first, 4);
  // raw_data is each recording, shifted to start at its segment's first window.
  EventBuffer clean_a, clean_b;
  for (int64_t i = 0; i < 3; ++i) clean_a.append(w.clean.at(i));
  for (int64_t i = 3; i < 5; ++i) clean_b.append(w.clean.at(i));
  for (auto& t : clean_a.t) t += ev_a.t.front();
  for (auto& t : clean_b.t) t += ev_b.t.front() - 3 * 100000;
  expect_same_events(clean_a, ev_a);
  expect_same_events(clean_b, ev_b);
  uint64_t prev_rain = 0;
  for (const auto& fig : w.figures) {
    SCOPED_TRACE(fig.rate_mm_h);
    const auto& windows = w.run.at(fig.rate_mm_h);
    ASSERT_EQ(windows.size(), 5u);
    // Background = the recording's events exactly, plus coincidences of rain with them.
    uint64_t rain = 0, events = 0;
    for (const auto& [i, e] : windows) {
      ASSERT_EQ(e.label.size(), e.size());
      EXPECT_TRUE(e.is_time_sorted());
      const Geometry g = i < 3 ? Geometry{200, 150} : Geometry{96, 64};
      EXPECT_EQ(e.geometry, g) << "window " << i;
      e.validate();  // every event on its own sensor
      for (size_t k = 0; k < e.size(); ++k) {
        EXPECT_GE(e.t[k], i * 100000);
        EXPECT_LT(e.t[k], (i + 1) * 100000);
        rain += e.label[k] == kLabelRain;
      }
      events += e.size();
    }
    EXPECT_EQ(events, fig.events);
    EXPECT_EQ(rain, fig.rain);
    EXPECT_EQ(fig.background, ev_a.size() + ev_b.size() + fig.collisions);
    EXPECT_LE(fig.collisions, rain / 50 + 1);
    if (fig.collisions == 0) {
      expect_same_events(background_of(windows, 0, 2, ev_a.t.front()), ev_a);
      expect_same_events(background_of(windows, 3, 4, ev_b.t.front() - 300000), ev_b);
    }
    EXPECT_GT(rain, prev_rain) << "rain events must grow with the rate";
    prev_rain = rain;
    EXPECT_NEAR(fig.simulated_s, 0.4, 0.01);
    EXPECT_EQ(fig.late, 0u);
  }
}

TEST(SimulateBackground, StartAndDurationPickTheTimeRangeAndLateEventsAreCounted) {
  TempDir dir;
  const std::string path = dir.file("rec.npz");
  // More events than the simulation reads at once, so that the glitch below comes in a later
  // read than its window (within one read, events are simply put in time order).
  EventBuffer ev = recording(0.5, 120, 90, 7000000, 3, 1.2e6);
  // One event that goes back across a window boundary (a camera's clock glitch).
  const size_t glitch = ev.size() * 3 / 4;  // read while the segment's second window is built
  ev.t[glitch] = 7000000 + 150000;
  write_events(path, ev);
  SimulateOptions o = over({path}, {50});
  o.background_start_s = 0.1;
  o.duration_s = 0.3;
  const Windows w = run_sim(o);
  ASSERT_EQ(w.clean.size(), 3u);
  EventBuffer expected;
  for (size_t i = 0; i < ev.size(); ++i)
    if (i != glitch && ev.t[i] >= 7100000 && ev.t[i] < 7400000)
      expected.push_back(ev.x[i], ev.y[i], ev.t[i] - 7100000, ev.p[i]);
  EventBuffer got;
  for (const auto& [i, e] : w.clean) got.append(e);
  expect_same_events(got, expected);
  EXPECT_EQ(w.figures.at(0).late, 1u);
}

TEST(SimulateBackground, BadBackgroundsAreClearErrors) {
  TempDir dir;
  const std::string rec = dir.file("rec.npz"), wet = dir.file("wet.npz"), empty = dir.file("e.npz");
  write_events(rec, recording(0.2, 64, 48, 0, 4));
  EventBuffer rainy = recording(0.2, 64, 48, 0, 5);
  rainy.label.assign(rainy.size(), kLabelBackground);
  rainy.label[7] = kLabelRain;
  write_events(wet, rainy);
  EventBuffer none;
  none.geometry = {64, 48};
  write_events(empty, none);
  auto message = [](const SimulateOptions& o) {
    try {
      run_sim(o);
    } catch (const std::exception& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_NE(message(over({wet}, {10})).find("labelled rain"), std::string::npos);
  EXPECT_NE(message(over({empty}, {10})).find("no events"), std::string::npos);
  SimulateOptions late = over({rec}, {10});
  late.background_start_s = 5;
  EXPECT_NE(message(late).find("beyond the recording's end"), std::string::npos);
  SimulateOptions composite = over({rec}, {10});
  composite.labels = LabelRule::Composite;
  EXPECT_NE(message(composite).find("membership"), std::string::npos);
  SimulateOptions level = over({rec}, {10});
  level.background_level = 0;
  EXPECT_NE(message(level).find("level"), std::string::npos);
  EXPECT_NE(message(over({dir.file("missing.raw")}, {10})).find("missing.raw"), std::string::npos);
}

// The CLI on a real DVXplorer recording: the layout reads back through the dataset loader with
// the simulator's labels, and its background is the recording.
TEST(SimulateBackground, CommandOverARealRecordingWritesTheLayout) {
  const std::string real = real_data("dvxplorer_320x240.aedat4");
  ASSERT_TRUE(std::filesystem::exists(real)) << real;
  TempDir dir;
  const std::string out = dir.file("sim");
  const CmdResult r = run_cli("--threads 2 simulate -q --out " + out + " --background " + real +
                              " --duration 0.25 --rain 40 --recordings npz");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_TRUE(std::filesystem::exists(out + "/preview.png"));
  const EventRainDataset ds(out, "all");
  ASSERT_EQ(ds.size(), 3u);
  EventBuffer layout;
  for (size_t i = 0; i < ds.size(); ++i) layout.append(ds.load_window(i));
  const EventBuffer rec = read_events(out + "/recordings/40mm.npz");
  expect_same_events(layout, rec);
  EXPECT_EQ(layout.label, rec.label);
  EventBuffer source = read_events(real);
  const int64_t t0 = source.t.front();
  std::vector<uint8_t> used(source.size());
  for (size_t i = 0; i < used.size(); ++i) used[i] = source.t[i] < t0 + 250000;
  source = source.select(used);
  for (auto& t : source.t) t -= t0;
  uint64_t bg = 0, rain = 0;
  for (int8_t l : rec.label) (l == kLabelRain ? rain : bg)++;
  EXPECT_GE(bg, source.size());  // + rare coincidences
  EXPECT_LE(bg, source.size() + rain / 50 + 1);
  EXPECT_GT(rain, 1000u);
  EXPECT_EQ(rec.geometry, (Geometry{320, 240}));
  // Sizes that differ cannot share one recording per intensity; the error says so.
  const CmdResult mixed =
      run_cli("simulate -q --out " + dir.file("mixed") + " --background " + real + " " +
              real_data("evt3_pedestrians.raw") + " --duration 0.1 --rain 10 --recordings npz");
  EXPECT_NE(mixed.code, 0);
  EXPECT_NE(mixed.out.find("different sensor sizes"), std::string::npos) << mixed.out;
}

TEST(SimulateBackground, SpeedAndThinningAugmentTheRecordingTheSameWayInEveryPass) {
  TempDir dir;
  const std::string a = dir.file("a.npz");
  const EventBuffer ev = recording(0.4, 120, 90, 5000, 3);  // 4 windows as recorded
  write_events(a, ev);
  SimulateOptions o = over({a}, {30, 90});
  o.background_keep = 0.5;
  o.background_speed = 2;  // 0.4 s played in 0.2 s: 2 windows
  const Windows w = run_sim(o);
  ASSERT_EQ(w.clean.size(), 2u);
  EventBuffer clean;
  for (const auto& [i, e] : w.clean) clean.append(e);
  // About half of the events, each at half its time since the first.
  const double n = double(ev.size());
  EXPECT_NEAR(double(clean.size()), n / 2, 5 * std::sqrt(n / 4));
  std::multiset<std::tuple<int, int, int64_t, int>> want, got;
  for (size_t i = 0; i < ev.size(); ++i)
    want.insert({ev.x[i], ev.y[i], (ev.t[i] - 5000) / 2, ev.p[i]});
  for (size_t i = 0; i < clean.size(); ++i) {
    const auto k = std::make_tuple(int(clean.x[i]), int(clean.y[i]), clean.t[i], int(clean.p[i]));
    ASSERT_TRUE(want.count(k)) << "not a recorded event at half its time";
    got.insert(k);
  }
  // Every intensity run has exactly the raw_data events as its background (the same thinning).
  for (const auto& [rate, windows] : w.run) {
    const EventBuffer bg = background_of(windows, 0, 1, 0);
    std::multiset<std::tuple<int, int, int64_t, int>> run_bg;
    for (size_t i = 0; i < bg.size(); ++i) run_bg.insert({bg.x[i], bg.y[i], bg.t[i], bg.p[i]});
    EXPECT_EQ(run_bg, got) << rate << " mm/h";
  }
  o.background_keep = 0;
  EXPECT_THROW(run_sim(o), std::invalid_argument);
  o.background_keep = 1;
  o.background_speed = 0;
  EXPECT_THROW(run_sim(o), std::invalid_argument);
}
