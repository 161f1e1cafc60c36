// Windows and 4D multi-window samples: boundaries, clamping at the stream start as the official
// loader does, z normalisation, and the defined behaviour for empty / single-timestamp windows.
#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <limits>

#include "premamba/tensors.hpp"
#include "premamba/windows.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::testing;

namespace {
EventBuffer events_at(std::initializer_list<int64_t> ts) {
  EventBuffer e;
  e.geometry = {10, 10};
  uint16_t i = 0;
  for (int64_t t : ts) e.push_back(i % 10, (i / 10) % 10, t, i & 1), ++i;
  return e;
}
}  // namespace

TEST(Windows, BoundariesAreHalfOpenAndGapsGiveEmptyWindows) {
  const auto ws = split_windows(events_at({1000, 1099, 1100, 1350, 1399}), 100);
  ASSERT_EQ(ws.size(), 4u);  // [1000,1100) [1100,1200) [1200,1300) empty, [1300,1400)
  EXPECT_EQ(ws[0].events.size(), 2u);
  EXPECT_EQ(ws[1].events.size(), 1u);
  EXPECT_EQ(ws[2].events.size(), 0u);
  EXPECT_EQ(ws[3].events.size(), 2u);
  for (size_t k = 0; k < ws.size(); ++k) {
    EXPECT_EQ(ws[k].index, int64_t(k));
    EXPECT_EQ(ws[k].t_begin, 1000 + 100 * int64_t(k));
    EXPECT_EQ(ws[k].t_end, ws[k].t_begin + 100);
  }
}

TEST(Windows, StreamingInChunksEqualsWhole) {
  const EventBuffer ev = random_events(20000, 64, 48, 11);
  const auto whole = split_windows(ev, 5000);
  Windower w(5000);
  for (size_t i = 0; i < ev.size(); i += 333) w.push(ev.slice(i, std::min(ev.size(), i + 333)));
  w.finish();
  Window win;
  size_t k = 0;
  while (w.pop(win)) {
    ASSERT_LT(k, whole.size());
    EXPECT_EQ(win.index, whole[k].index);
    expect_same_events(win.events, whole[k].events);
    ++k;
  }
  EXPECT_EQ(k, whole.size());
}

TEST(Windows, LongGapsAreSkippedInWholePeriodsKeepingTheLastContextWindows) {
  // One day of silence between two events: 864,000 windows of 100 ms.
  const int64_t day = 86400LL * 1000000;
  for (const int64_t period : {1, 5, 12}) {
    Windower w(100000, std::nullopt, period);
    w.push(events_at({0, day}));
    w.finish();
    std::vector<Window> ws;
    Window win;
    while (w.pop(win)) ws.push_back(std::move(win));
    ASSERT_GE(ws.size(), size_t(2 + 2 * Windower::kGapContext));
    ASSERT_LE(ws.size(), size_t(2 + 2 * Windower::kGapContext + period));
    EXPECT_EQ(ws.front().index, 0);
    EXPECT_EQ(ws.back().index, day / 100000);
    EXPECT_EQ(ws.back().events.size(), 1u);
    // The first kGapContext windows after the event, then a jump over a whole number of
    // periods, then contiguous windows to the next event.
    const size_t jump = 1 + size_t(Windower::kGapContext);
    for (size_t k = 1; k < ws.size(); ++k) {
      if (k != jump) {
        EXPECT_EQ(ws[k].index, ws[k - 1].index + 1) << k;
      }
    }
    EXPECT_EQ((ws[jump].index - ws[jump - 1].index - 1) % period, 0) << period;
    EXPECT_GT(ws[jump].index - ws[jump - 1].index, 1000);
    for (size_t k = 1; k + 1 < ws.size(); ++k) EXPECT_TRUE(ws[k].events.empty());
  }
  // A short gap is not skipped.
  const auto ws = split_windows(events_at({0, 100 * (2 * Windower::kGapContext + 2)}), 100);
  EXPECT_EQ(ws.size(), size_t(2 * Windower::kGapContext + 3));
}

TEST(Windows, TimesNearTheEndOfInt64DoNotOverflow) {
  const int64_t top = std::numeric_limits<int64_t>::max();
  const auto ws = split_windows(events_at({top - 250, top - 1, top}), 100);
  ASSERT_EQ(ws.size(), 3u);  // [top-250, top-150) empty [top-50, top] (saturated end)
  EXPECT_EQ(ws[0].events.size(), 1u);
  EXPECT_EQ(ws[2].events.size(), 2u);
  EXPECT_EQ(ws[2].t_end, top);
  // From time 0 to the end of int64 in 1 ms windows: only the context windows are made.
  const auto far = split_windows(events_at({0, top}), 1000);
  EXPECT_EQ(far.size(), size_t(2 * Windower::kGapContext + 2));
  EXPECT_EQ(far.back().index, top / 1000);
  // An origin far before the events: the index would not fit.
  EXPECT_THROW(split_windows(events_at({top}), 1, std::numeric_limits<int64_t>::min()),
               std::invalid_argument);
}

TEST(Windows, OutOfOrderEventsAreRejected) {
  Windower w(100);
  EXPECT_THROW(w.push(events_at({10, 50, 20})), std::invalid_argument);
}

TEST(Samples, ClampAtFirstWindowAndTnOrder) {
  // 3 windows of 100 us; sample of window 1 with n = 5 gathers windows 1, 0, 0, 0, 0.
  const auto ws = split_windows(events_at({0, 50, 99, 100, 150, 200}), 100);
  ASSERT_EQ(ws.size(), 3u);
  SampleBuilder b(5);
  const Sample s0 = b.push(ws[0]);
  const Sample s1 = b.push(ws[1]);
  const Sample s2 = b.push(ws[2]);
  EXPECT_EQ(s1.source_window, (std::vector<int64_t>{1, 0, 0, 0, 0}));
  EXPECT_EQ(s2.source_window, (std::vector<int64_t>{2, 1, 0, 0, 0}));
  EXPECT_EQ(s0.source_window, (std::vector<int64_t>{0, 0, 0, 0, 0}));
  ASSERT_EQ(s1.size(), 2u + 4 * 3u);
  EXPECT_EQ(s1.current_size(), 2u);
  EXPECT_EQ(s1.offsets, (std::vector<int64_t>{0, 2, 5, 8, 11, 14}));
  for (size_t i = 0; i < s1.size(); ++i) {
    const int32_t want = i < 2 ? 0 : int32_t(1 + (i - 2) / 3);
    EXPECT_EQ(s1.tn[i], want) << i;
  }
  // z per window: window 0 has t = 0, 50, 99 -> 0, 50/99, 1; window 1 has 100, 150 -> 0, 1.
  EXPECT_FLOAT_EQ(s1.z[0], 0.0f);
  EXPECT_FLOAT_EQ(s1.z[1], 1.0f);
  EXPECT_FLOAT_EQ(s1.z[2], 0.0f);
  EXPECT_FLOAT_EQ(s1.z[3], float(50.0 / 99.0));
  EXPECT_FLOAT_EQ(s1.z[4], 1.0f);
}

TEST(Samples, SingleTimestampAndEmptyWindowsGiveNoNaN) {
  // window 0: one timestamp twice; window 1: empty; window 2: normal.
  const auto ws = split_windows(events_at({5, 5, 250, 260}), 100);
  ASSERT_EQ(ws.size(), 3u);
  ASSERT_TRUE(ws[1].events.empty());
  SampleBuilder b(3);
  b.push(ws[0]);
  b.push(ws[1]);
  const Sample s = b.push(ws[2]);
  EXPECT_EQ(s.offsets, (std::vector<int64_t>{0, 2, 2, 4}));  // tn = 1 is empty
  for (float z : s.z) EXPECT_FALSE(std::isnan(z));
  EXPECT_EQ(s.z[2], 0.0f);  // single timestamp -> z = 0
  EXPECT_EQ(s.z[3], 0.0f);
  EXPECT_EQ(s.tn[2], 2);  // the window after the empty one keeps tn = i
  const Sample empty = SampleBuilder(2).push(ws[1]);
  EXPECT_EQ(empty.size(), 0u);
}

TEST(Samples, WithoutRainEqualsTheSampleOfTheDryWindows) {
  // Three windows of 100 us; the rain events sit at the window edges, so dropping them changes
  // each window's time range and the z of every background event.
  EventBuffer dry = events_at({20, 30, 60, 120, 150, 170, 230, 260});
  dry.label.assign(dry.size(), kLabelBackground);
  EventBuffer rain;
  rain.geometry = dry.geometry;
  for (int64_t t : {0, 99, 100, 199, 200, 201, 299}) rain.push_back(9, 9, t, 1);
  rain.label.assign(rain.size(), kLabelRain);
  EventBuffer rainy = dry;
  rainy.append(rain);
  rainy.sort_by_time();
  const auto wet_windows = split_windows(rainy, 100);
  const auto dry_windows = split_windows(dry, 100);
  ASSERT_EQ(wet_windows.size(), 3u);
  ASSERT_EQ(dry_windows.size(), 3u);
  SampleBuilder wet_b(4), dry_b(4);
  for (size_t w = 0; w < 3; ++w) {
    const Sample wet = wet_b.push(wet_windows[w]);
    const Sample want = dry_b.push(dry_windows[w]);
    ASSERT_GT(wet.size(), want.size());
    const Sample got = without_rain(wet);
    EXPECT_EQ(got.window_index, want.window_index);
    EXPECT_EQ(got.source_window, want.source_window);
    EXPECT_EQ(got.offsets, want.offsets);
    EXPECT_EQ(got.x, want.x);
    EXPECT_EQ(got.y, want.y);
    EXPECT_EQ(got.z, want.z);
    EXPECT_EQ(got.p, want.p);
    EXPECT_EQ(got.tn, want.tn);
    EXPECT_EQ(got.label, want.label);
    EXPECT_EQ(got.t, want.t);
    EXPECT_EQ(got.geometry.width, want.geometry.width);
    EXPECT_NE(got.z, std::vector<double>(wet.z.begin(), wet.z.begin() + long(got.size())));
  }
  // Unknown labels are not rain: a sample without labels stays whole.
  const Sample unlabelled = SampleBuilder(2).push(split_windows(events_at({1, 2, 3}), 100)[0]);
  EXPECT_EQ(without_rain(unlabelled).x, unlabelled.x);
}

TEST(Samples, TensorsFollowTheOfficialCollectLayout) {
  EventBuffer e = events_at({0, 10, 20, 30});
  e.label = {0, 1, -1, 1};
  const auto ws = split_windows(e, 100);
  const Sample s = SampleBuilder(2).push(ws[0]);
  const SampleTensors t = to_tensors(s);
  ASSERT_EQ(t.feat.sizes(), (std::vector<int64_t>{8, 5}));
  ASSERT_EQ(t.coord.sizes(), (std::vector<int64_t>{8, 3}));
  EXPECT_EQ(t.feat[1][3].item<float>(), 1.0f);        // strength of an ON event
  EXPECT_EQ(t.feat[0][3].item<float>(), -1.0f);       // and of an OFF event
  EXPECT_EQ(t.feat[5][4].item<float>(), 1.0f);        // tn of the repeated window
  EXPECT_FLOAT_EQ(t.feat[3][2].item<float>(), 1.0f);  // z
  EXPECT_EQ(t.segment[1].item<int64_t>(), 1);
  EXPECT_EQ(t.segment[2].item<int64_t>(), -1);
  EXPECT_EQ(t.offset[0].item<int64_t>(), 8);
}

TEST(Threads, ConfigureSetsTheRequestedCountUpToTheCores) {
  const int cores = available_cores();
  ASSERT_GE(cores, 1);
  EXPECT_EQ(configure_threads(1), 1);
  EXPECT_EQ(at::get_num_threads(), 1);
  EXPECT_EQ(configure_threads(2), std::min(2, cores));
  const char* env = std::getenv("PREMAMBA_THREADS");
  const int from_env = env && std::atoi(env) > 0 ? std::min(std::atoi(env), cores) : cores;
  EXPECT_EQ(configure_threads(0), from_env);
  // Issue 14: --threads 1000 started about 2000 threads and ran 20x slower.
  EXPECT_EQ(configure_threads(1000), cores);
  EXPECT_EQ(at::get_num_threads(), cores);
}

// configure_allocator caps oneDNN's primitive cache (it grew by one primitive per new input shape,
// about 280 MiB over a long derain) unless the user chose a capacity.
TEST(Allocator, CapsTheOneDnnPrimitiveCacheUnlessSet) {
  unsetenv("ONEDNN_PRIMITIVE_CACHE_CAPACITY");
  setenv("DNNL_PRIMITIVE_CACHE_CAPACITY", "5", 1);
  premamba::configure_allocator();
  ASSERT_NE(std::getenv("ONEDNN_PRIMITIVE_CACHE_CAPACITY"), nullptr);
  EXPECT_STREQ(std::getenv("ONEDNN_PRIMITIVE_CACHE_CAPACITY"), "16");
  EXPECT_STREQ(std::getenv("DNNL_PRIMITIVE_CACHE_CAPACITY"), "5");  // the user's choice kept
}
