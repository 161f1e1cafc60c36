// EventRain-27K layouts (synthetic and EVK4) built in a temporary folder by our writers.
#include <algorithm>
#include <filesystem>
#include <random>

#include "io/npy.hpp"
#include "premamba/eventrain.hpp"
#include "premamba/io.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::testing;
namespace fs = std::filesystem;

namespace {
std::string idx(int i) {
  char b[16];
  std::snprintf(b, sizeof b, "%010d", i);
  return b;
}
// Window i: clean events (background) plus a few rain events at other timestamps.
void make_window(int i, EventBuffer& clean, EventBuffer& merged) {
  clean = random_events(200, 460, 352, 100 + uint64_t(i));
  for (auto& t : clean.t) t += int64_t(i) * 100000;
  merged = clean;
  merged.label.clear();
  for (int k = 0; k < 50; ++k)
    merged.push_back(uint16_t(k), uint16_t(2 * k), clean.t[0] + 7 + k, 1);
}
// The synthetic layout: `windows` windows in raw_data and the same merged windows in each group.
void write_synthetic_root(const fs::path& root, const std::vector<std::string>& groups,
                          int windows) {
  const fs::path syn = root / "sythetic";
  fs::create_directories(syn / "raw_data");
  for (const std::string& g : groups) fs::create_directories(syn / "merge_data" / g);
  for (int i = 0; i < windows; ++i) {
    EventBuffer clean, merged;
    make_window(i, clean, merged);
    write_events((syn / "raw_data" / (idx(i) + ".npz")).string(), clean);
    for (const std::string& g : groups)
      write_events((syn / "merge_data" / g / (idx(i) + ".npz")).string(), merged);
  }
}
}  // namespace

TEST(EventRain, SyntheticLayoutLabelsByMembership) {
  TempDir dir;
  write_synthetic_root(dir.path(), {"5mm", "50mm"}, 3);
  EventRainDataset test(dir.path().string(), "test");  // official test split = 5 mm
  EXPECT_EQ(test.layout(), EventRainLayout::Synthetic);
  ASSERT_EQ(test.size(), 3u);
  EXPECT_EQ(test.ref(0).group, "5mm");
  EXPECT_EQ(EventRainDataset(dir.path().string(), "all").size(), 6u);
  EXPECT_EQ(EventRainDataset(dir.path().string(), "50mm").size(), 3u);

  const EventBuffer w = test.load_window(1);
  ASSERT_EQ(w.size(), 250u);
  size_t rain = 0;
  for (size_t i = 0; i < w.size(); ++i) {
    EXPECT_EQ(w.label[i], i < 200 ? kLabelBackground : kLabelRain) << i;
    rain += w.label[i] == kLabelRain;
  }
  EXPECT_EQ(rain, 50u);

  // Sample of window 1 with 5 windows: files 1, 0, 0, 0, 0 (clamped), tn 0..4.
  const Sample s = test.load_sample(1, 5);
  EXPECT_EQ(s.size(), 5u * 250u);
  EXPECT_EQ(s.current_size(), 250u);
  EXPECT_EQ(s.tn.front(), 0);
  EXPECT_EQ(s.tn.back(), 4);
}

TEST(EventRain, MembershipIsExactOnXyt) {
  EventBuffer clean, merged;
  clean.push_back(1, 2, 100, 1);
  merged.push_back(1, 2, 100, 0);  // same x, y, t: background whatever the polarity
  merged.push_back(1, 2, 101, 1);  // t differs
  merged.push_back(2, 2, 100, 1);  // x differs
  merged.push_back(1, 3, 100, 1);  // y differs
  EXPECT_EQ(label_by_membership(merged, clean), (std::vector<int8_t>{0, 1, 1, 1}));
}

// Time-ordered streams take the merge by t; it must label as the set does (the reversed, so
// unsorted, copy takes the set). Break it catches: a merge that stops at the first clean event
// of a timestamp, or that never steps back to it for the next merged event of the same t.
TEST(EventRain, MembershipMergeOfSortedStreamsEqualsTheSet) {
  std::mt19937_64 rng(3);
  EventBuffer merged, clean, merged_rev;
  int64_t t = 0;
  for (int i = 0; i < 5000; ++i) {
    t += int64_t(rng() % 3);  // many events share a timestamp
    const uint16_t x = uint16_t(rng() % 4), y = uint16_t(rng() % 4);
    merged.push_back(x, y, t, 1);
    if (rng() % 3 == 0) clean.push_back(x, y, t, 0);
    if (rng() % 7 == 0) clean.push_back(uint16_t(x + 1), y, t, 0);  // not in merged
  }
  for (size_t i = merged.size(); i-- > 0;)
    merged_rev.push_back(merged.x[i], merged.y[i], merged.t[i], merged.p[i]);
  const std::vector<int8_t> a = label_by_membership(merged, clean);
  std::vector<int8_t> b = label_by_membership(merged_rev, clean);
  std::reverse(b.begin(), b.end());
  EXPECT_EQ(a, b);
  EXPECT_GT(std::count(a.begin(), a.end(), 0), 1000);
  EXPECT_GT(std::count(a.begin(), a.end(), 1), 1000);
}

TEST(EventRain, Evk4LayoutReadsLabelFilesAndSkipsMissingWindows) {
  TempDir dir;
  const fs::path scene = dir.path() / "scene2";
  fs::create_directories(scene / "merge_data" / "rain_4");
  fs::create_directories(scene / "labels" / "labels_4");
  for (int i : {0, 1, 3}) {  // window 2 missing
    EventBuffer clean, merged;
    make_window(i, clean, merged);
    write_events((scene / "merge_data" / "rain_4" / (idx(i) + ".npz")).string(), merged);
    std::vector<int8_t> l(merged.size(), 0);
    for (size_t k = 200; k < l.size(); ++k) l[k] = 1;
    const auto bytes = io::make_npy_column(l);
    std::FILE* f =
        std::fopen((scene / "labels" / "labels_4" / ("labels_" + idx(i) + ".npy")).c_str(), "wb");
    std::fwrite(bytes.data(), 1, bytes.size(), f);
    std::fclose(f);
  }
  EventRainDataset val(dir.path().string(), "val");  // scene2 val = rain_4, rain_6
  EXPECT_EQ(val.layout(), EventRainLayout::Evk4);
  ASSERT_EQ(val.size(), 3u);
  EXPECT_EQ(val.ref(0).group, "scene2/rain_4");
  const EventBuffer w = val.load_window(0);
  EXPECT_EQ(w.label[0], 0);
  EXPECT_EQ(w.label[249], 1);
  // Sample of window 3: indices 3, 2 (missing: skipped), 1, 0, 0 -> tn 0, 2, 3, 4.
  const Sample s = val.load_sample(2, 5);
  ASSERT_EQ(s.source_window, (std::vector<int64_t>{3, 1, 0, 0}));
  EXPECT_EQ(s.tn[0], 0);
  EXPECT_EQ(s.tn[size_t(s.offsets[1])], 2);
  EXPECT_EQ(s.tn.back(), 4);
  EXPECT_THROW(EventRainDataset(dir.path().string() + "/nowhere"), std::invalid_argument);
}

// WindowCache: a dataset read through it gives the samples it gives without it, decodes each
// window once while the cache holds them, and keeps no more than its capacity.
// Breaks it catches: an eviction that never runs or miscounts bytes (the capacity check), a hit
// that does not refresh its entry (the LRU order check), a miss that is not kept (the counts).
TEST(EventRain, WindowCacheGivesTheSamplesOfTheFilesAndStaysInItsBudget) {
  TempDir dir;
  write_synthetic_root(dir.path(), {"5mm"}, 6);
  const EventRainDataset plain(dir.path().string(), "5mm");
  EventRainDataset cached(dir.path().string(), "5mm");
  auto cache = std::make_shared<WindowCache>(size_t(64) << 20);
  cached.set_cache(cache);
  for (int pass = 0; pass < 2; ++pass)
    for (size_t i = 0; i < plain.size(); ++i) {
      const Sample a = plain.load_sample(i, 5), b = cached.load_sample(i, 5);
      ASSERT_EQ(a.t, b.t) << i;
      ASSERT_EQ(a.x, b.x) << i;
      ASSERT_EQ(a.z, b.z) << i;
      ASSERT_EQ(a.p, b.p) << i;
      ASSERT_EQ(a.tn, b.tn) << i;
      ASSERT_EQ(a.label, b.label) << i;
      ASSERT_EQ(a.source_window, b.source_window) << i;
    }
  EXPECT_EQ(cache->misses(), 6u);  // each window decoded once
  EXPECT_EQ(cache->hits(), 2u * 6 * 5 - 6);

  // A budget of two windows: never more bytes than that, and least recently used out first.
  const size_t one = cache->bytes() / 6;
  auto small = std::make_shared<WindowCache>(2 * one + one / 2);
  cached.set_cache(small);
  const EventBuffer w0 = cached.load_window(0);
  cached.load_window(1);
  cached.load_window(0);  // refreshes 0: 1 is now the oldest
  cached.load_window(2);  // evicts 1
  EXPECT_LE(small->bytes(), small->capacity_bytes());
  EXPECT_EQ(small->misses(), 3u);
  cached.load_window(0);
  EXPECT_EQ(small->misses(), 3u);  // 0 was kept
  cached.load_window(1);
  EXPECT_EQ(small->misses(), 4u);  // 1 was not
  EXPECT_EQ(w0.label, plain.load_window(0).label);

  // A window larger than the budget is returned and not kept.
  auto tiny = std::make_shared<WindowCache>(16);
  cached.set_cache(tiny);
  EXPECT_EQ(cached.load_window(3).t, plain.load_window(3).t);
  EXPECT_EQ(tiny->bytes(), 0u);
}
