// premamba::Derainer: the same labels whatever the chunking, every event handed back once and in
// order, the context modes, a second stream after finish(), the CLI's probabilities equal to the
// library's, and clear errors for bad options and models.
#include <ATen/Parallel.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>

#include "golden_support.hpp"
#include "premamba/checkpoint.hpp"
#include "premamba/derainer.hpp"
#include "premamba/io.hpp"
#include "premamba/toy_scene.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::testing;

namespace {

PreMamba& model() {
  return shared_official_model();
}

/// 0.65 s of the toy rain scene: 7 windows of 100 ms, the last one partial.
const EventBuffer& recording() {
  static const EventBuffer ev = [] {
    ToySceneOptions o;
    o.geometry = {96, 72};
    o.duration_us = 650000;
    o.seed = 4;
    o.rain_drops_per_s = 400;
    return toy_rain_scene(o);
  }();
  return ev;
}

/// The whole recording through a Derainer, `chunk` events per push.
DerainedEvents run(Derainer& d, size_t chunk) {
  const EventBuffer& ev = recording();
  DerainedEvents all;
  auto take = [&](const DerainedEvents& part) {
    all.events.append(part.events);
    all.rain_probability.insert(all.rain_probability.end(), part.rain_probability.begin(),
                                part.rain_probability.end());
    all.rain.insert(all.rain.end(), part.rain.begin(), part.rain.end());
  };
  for (size_t i = 0; i < ev.size(); i += chunk)
    take(d.push(ev.slice(i, std::min(ev.size(), i + chunk))));
  take(d.finish());
  return all;
}

DerainerOptions options(ContextMode mode, int stride = 1) {
  DerainerOptions o;
  o.mode = mode;
  o.stride = stride;
  o.seed = 3;
  return o;
}

}  // namespace

TEST(Derainer, ChunkingDoesNotChangeTheLabelsAndEveryEventComesBackOnceInOrder) {
  const EventBuffer& ev = recording();
  ASSERT_GT(ev.size(), 2000u);
  for (const auto& [mode, stride] : std::vector<std::pair<ContextMode, int>>{
           {ContextMode::Sliding, 1}, {ContextMode::Sliding, 2}, {ContextMode::Chunked, 1}}) {
    SCOPED_TRACE(to_string(mode) + " stride " + std::to_string(stride));
    Derainer whole(model(), options(mode, stride));
    const DerainedEvents ref = run(whole, ev.size());
    // Windows come back in time order with the input order inside: the input, event for event
    // (toy scenes are time-sorted).
    expect_same_events(ref.events, ev, /*labels=*/true);
    ASSERT_EQ(ref.rain_probability.size(), ev.size());
    size_t rain = 0;
    for (size_t i = 0; i < ref.size(); ++i) {
      ASSERT_GE(ref.rain_probability[i], 0.f);
      ASSERT_LE(ref.rain_probability[i], 1.f);
      ASSERT_EQ(bool(ref.rain[i]), ref.rain_probability[i] > 0.5f);
      rain += ref.rain[i];
    }
    EXPECT_GT(rain, 0u);
    EXPECT_LT(rain, ref.size());
    EXPECT_EQ(whole.events_in(), ev.size());
    EXPECT_EQ(whole.events_out(), ev.size());
    for (size_t chunk : {size_t(1) << 14, size_t(977), size_t(1)}) {
      if (chunk == 1 && mode != ContextMode::Chunked) continue;  // one pass is enough for 1
      Derainer d(model(), options(mode, stride));
      const DerainedEvents got = run(d, chunk);
      expect_same_events(got.events, ev);
      EXPECT_EQ(got.rain_probability, ref.rain_probability) << "chunk " << chunk;
    }
    // finish() starts a new stream: the same recording again gives the same labels.
    EXPECT_EQ(run(whole, ev.size()).rain_probability, ref.rain_probability);
  }
}

TEST(Derainer, ModesDifferAndStrideNIsChunked) {
  Derainer sliding(model(), options(ContextMode::Sliding, 1));
  Derainer chunked(model(), options(ContextMode::Chunked));
  DerainerOptions o = options(ContextMode::Sliding, 5);
  Derainer stride_n(model(), o);
  const auto a = run(sliding, 4096), b = run(chunked, 4096), c = run(stride_n, 4096);
  EXPECT_NE(a.rain_probability, b.rain_probability);
  // Stride n classifies windows 0..4 from the same sample as chunked mode's first group (the
  // tails differ: chunked's last group is partial, sliding's last pass has full context).
  const EventBuffer& ev = recording();
  const size_t first_group =
      size_t(std::lower_bound(ev.t.begin(), ev.t.end(), ev.t.front() + 500000) - ev.t.begin());
  ASSERT_LT(first_group, ev.size());
  EXPECT_TRUE(std::equal(b.rain_probability.begin(), b.rain_probability.begin() + long(first_group),
                         c.rain_probability.begin()));
  EXPECT_NE(b.rain_probability, c.rain_probability);
  // A threshold moves only the decision.
  o = options(ContextMode::Chunked);
  o.threshold = 0.9;
  Derainer strict(model(), o);
  const auto d = run(strict, 4096);
  EXPECT_EQ(d.rain_probability, b.rain_probability);
  size_t rain_b = 0, rain_d = 0;
  for (size_t i = 0; i < d.size(); ++i) rain_b += b.rain[i], rain_d += d.rain[i];
  EXPECT_LT(rain_d, rain_b);
  // background() is the derained stream: the events predicted background, labels dropped.
  const EventBuffer bg = b.background();
  EXPECT_EQ(bg.size(), b.size() - rain_b);
  EXPECT_FALSE(bg.has_labels());
  const EventBuffer lab = b.labelled();
  ASSERT_EQ(lab.label.size(), b.size());
  for (size_t i = 0; i < lab.size(); ++i) ASSERT_EQ(lab.label[i], b.rain[i] ? 1 : 0);
}

TEST(Derainer, AGapSkippedByTheWindowerGivesTheSameLabels) {
  // The recording, a gap, the recording again. A gap of 70 windows is iterated window by window;
  // one of 70 + 5,000 windows is mostly skipped (in whole passes and groups): the labels of
  // every event must be the same.
  const EventBuffer& ev = recording();
  const auto twice = [&](int64_t gap_windows) {
    EventBuffer b = ev;
    EventBuffer later = ev;
    const int64_t shift = (ev.t.back() / 100000 + 1 + gap_windows) * 100000;
    for (int64_t& t : later.t) t += shift;
    b.append(later);
    return b;
  };
  const EventBuffer near = twice(70), far = twice(70 + 5000);
  for (const auto& [mode, stride] :
       {std::pair{ContextMode::Sliding, 1}, std::pair{ContextMode::Sliding, 2},
        std::pair{ContextMode::Chunked, 1}}) {
    Derainer a(model(), options(mode, stride)), b(model(), options(mode, stride));
    const DerainedEvents x = a.push(near), y = b.push(far);
    const DerainedEvents xf = a.finish(), yf = b.finish();
    EXPECT_EQ(x.size() + xf.size(), near.size());
    EXPECT_EQ(y.size() + yf.size(), far.size());
    std::vector<float> px = x.rain_probability, py = y.rain_probability;
    px.insert(px.end(), xf.rain_probability.begin(), xf.rain_probability.end());
    py.insert(py.end(), yf.rain_probability.begin(), yf.rain_probability.end());
    EXPECT_EQ(px, py) << to_string(mode) << " stride " << stride;
  }
}

// The command's defaults (sliding, stride 2), and chunked groups of 3 windows over the 7 of the
// recording: two whole groups and a partial last one (issue 14, item 23).
TEST(Derainer, TheCommandWritesTheLibrarysProbabilities) {
  TempDir dir;
  const std::string in = dir.file("rec.npz"), probs = dir.file("probs.npz");
  write_events(in, recording());
  const std::string weights = shared_dir() + "/weights/premamba_synthetic_official.pth";
  for (const bool chunked : {false, true}) {
    SCOPED_TRACE(chunked ? "chunked, 3 windows" : "defaults");
    // The same thread count as this process: sums are exact per thread count only.
    const CmdResult r =
        run_cli("--threads " + std::to_string(at::get_num_threads()) + " derain " + in + " " +
                dir.file("out.npz") + " -q --seed 3 --model " + weights + " --probabilities " +
                probs + (chunked ? " --mode chunked --windows 3" : ""));
    ASSERT_EQ(r.code, 0) << r.out;
    DerainerOptions o;
    o.seed = 3;
    if (chunked) o.mode = ContextMode::Chunked, o.windows = 3;
    Derainer d(weights, o);
    const DerainedEvents lib = run(d, 1 << 18);
    const EventBuffer cli = read_events(probs);
    expect_same_events(cli, lib.events);
    ASSERT_EQ(cli.prob.size(), lib.size());
    ASSERT_EQ(lib.size(), recording().size());
    for (size_t i = 0; i < cli.size(); ++i) {
      ASSERT_FLOAT_EQ(cli.prob[i], lib.rain_probability[i]) << i;
      ASSERT_EQ(cli.label[i], lib.rain[i] ? 1 : 0) << i;
    }
    // The last, partial group is classified too: its events have probabilities of their own.
    size_t last_window = 0, last_rain = 0;
    const int64_t t_last_group = recording().t.front() + 600000;
    for (size_t i = 0; i < lib.size(); ++i)
      if (lib.events.t[i] >= t_last_group) ++last_window, last_rain += lib.rain[i];
    EXPECT_GT(last_window, 0u);
    EXPECT_GT(last_rain, 0u) << "nothing removed in the last, partial group";
    const EventBuffer out = read_events(dir.file("out.npz"));
    EXPECT_EQ(out.size(), lib.background().size());
  }
}

TEST(Derainer, BadOptionsAndModelsAreClearErrors) {
  auto message = [](const DerainerOptions& o, const std::string& path = "") {
    try {
      Derainer d(path, o);
    } catch (const std::exception& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  DerainerOptions o;
  o.window_us = 0;
  EXPECT_NE(message(o).find("window"), std::string::npos);
  o = {};
  o.windows = 0;
  EXPECT_NE(message(o).find("windows"), std::string::npos);
  o = {};
  o.stride = 6;
  EXPECT_NE(message(o).find("stride 6"), std::string::npos);
  o.mode = ContextMode::Chunked;  // chunked mode ignores the stride
  EXPECT_EQ(message(o, shared_dir() + "/weights/premamba_synthetic_official.pth"), "no error");
  o = {};
  o.threshold = 1.5;
  EXPECT_NE(message(o).find("threshold"), std::string::npos);
  o.threshold = std::nan("");
  EXPECT_NE(message(o).find("threshold"), std::string::npos);
  EXPECT_NE(message({}, "/no/such/model.pth").find("/no/such/model.pth"), std::string::npos);
  EXPECT_THROW(parse_context_mode("sideways"), std::invalid_argument);
  // Going back in time across chunks is refused, naming the event.
  Derainer d(model(), DerainerOptions{});
  const EventBuffer& ev = recording();
  d.push(ev.slice(1000, 2000));
  EXPECT_THROW(d.push(ev.slice(0, 10)), std::invalid_argument);
}

TEST(Derainer, ASampleOverMaxPointsIsAnErrorNamingItsWindow) {
  // Chunked, 5 windows: the first sample is windows 0..4, the first 500 ms of events.
  const EventBuffer& ev = recording();
  const int64_t first = int64_t(std::count_if(
      ev.t.begin(), ev.t.end(), [&](int64_t t) { return t < ev.t.front() + 500000; }));
  ASSERT_GT(first, int64_t(ev.size()) - first);  // the second, partial sample is the smaller
  DerainerOptions o = options(ContextMode::Chunked);
  o.max_points = first;
  {
    Derainer d(model(), o);
    run(d, 4096);
    EXPECT_EQ(d.largest_sample().window, 4);
    EXPECT_EQ(d.largest_sample().events, first);
    EXPECT_GE(d.largest_sample().network_points, 1);
  }
  o.max_points = first - 1;
  Derainer d(model(), o);
  try {
    run(d, 4096);
    FAIL() << "a sample of " << first << " events ran under max_points " << first - 1;
  } catch (const SampleTooLarge& e) {
    EXPECT_EQ(e.window, 4);
    EXPECT_EQ(e.events, first);
    const std::string m = e.what();
    EXPECT_NE(m.find("window 4 (windows 0..4"), std::string::npos) << m;
    EXPECT_NE(m.find(std::to_string(first) + " events"), std::string::npos) << m;
    EXPECT_NE(m.find("--max-points"), std::string::npos) << m;
  }
  o.max_points = 0;
  EXPECT_THROW(Derainer(model(), o), OptionError);
}

TEST(Derainer, DefaultModelIsTheShippedOne) {
  const std::string path = default_model_path();
  EXPECT_TRUE(std::filesystem::exists(path)) << path;
  EXPECT_NE(path.find("premamba_sim.pth"), std::string::npos);
}

// A calibrated checkpoint's threshold is the Derainer's default; options override it.
TEST(Derainer, TheModelsCalibratedThresholdIsTheDefault) {
  TempDir dir;
  const std::string official = shared_dir() + "/weights/premamba_synthetic_official.pth";
  const std::string cal = dir.file("calibrated.pth");
  write_calibrated_checkpoint(official, cal, 0.2, nullptr);
  EXPECT_EQ(Derainer(official, {}).threshold(), kDefaultThreshold);
  EXPECT_FALSE(Derainer(official, {}).model_threshold());
  DerainerOptions o = options(ContextMode::Chunked);
  Derainer from_file(cal, o);
  EXPECT_DOUBLE_EQ(from_file.threshold(), 0.2);
  ASSERT_TRUE(from_file.model_threshold());
  EXPECT_DOUBLE_EQ(*from_file.model_threshold(), 0.2);
  const auto calibrated = run(from_file, 4096);
  o.threshold = 0.2;
  Derainer explicit_02(official, o);  // the same runtime network, the threshold given
  const auto explicit_run = run(explicit_02, 4096);
  EXPECT_EQ(calibrated.rain_probability, explicit_run.rain_probability);
  EXPECT_EQ(calibrated.rain, explicit_run.rain);
  o.threshold = 0.5;  // given in the options: the model's own is not used
  Derainer given(cal, o);
  EXPECT_EQ(given.threshold(), 0.5);
  const auto at_half = run(given, 4096);
  EXPECT_EQ(at_half.rain_probability, calibrated.rain_probability);
  size_t rain_cal = 0, rain_half = 0;
  for (size_t i = 0; i < at_half.size(); ++i)
    rain_cal += calibrated.rain[i], rain_half += at_half.rain[i];
  EXPECT_GT(rain_cal, rain_half);  // 0.2 removes more
}

// The adaptive rule cuts each window at max(T, its mean rain probability, capped at 0.9), on
// the probabilities the fixed rule sees; windows are those of the stream (100 ms from the first
// event), in every mode. A checkpoint's rule is the default; the options override it.
TEST(Derainer, TheAdaptiveRuleCutsEachWindowAtItsMeanProbability) {
  for (const int stride : {1, 2}) {
    DerainerOptions o = options(ContextMode::Sliding, stride);
    o.threshold = 0.05;
    Derainer fixed(model(), o);
    o.threshold_rule = ThresholdRule::Adaptive;
    Derainer adaptive(model(), o);
    EXPECT_EQ(fixed.threshold_rule(), ThresholdRule::Fixed);
    EXPECT_EQ(adaptive.threshold_rule(), ThresholdRule::Adaptive);
    const auto f = run(fixed, 1000), a = run(adaptive, 1000);
    ASSERT_EQ(a.rain_probability, f.rain_probability);
    const EventBuffer& ev = a.events;
    size_t raised = 0, rain_f = 0, rain_a = 0;
    for (size_t begin = 0; begin < ev.size();) {
      const int64_t w = (ev.t[begin] - ev.t.front()) / o.window_us;
      size_t end = begin;
      while (end < ev.size() && (ev.t[end] - ev.t.front()) / o.window_us == w) ++end;
      double sum = 0;
      for (size_t i = begin; i < end; ++i) sum += a.rain_probability[i];
      const double cut = std::max(0.05, std::min(sum / double(end - begin), 0.9));
      raised += cut > 0.05;
      for (size_t i = begin; i < end; ++i) {
        ASSERT_EQ(a.rain[i], a.rain_probability[i] > cut) << "event " << i << " window " << w;
        rain_f += f.rain[i], rain_a += a.rain[i];
      }
      begin = end;
    }
    EXPECT_GT(raised, 0u);      // the toy scene's windows hold more than 5 % rain probability
    EXPECT_LT(rain_a, rain_f);  // raising a window's cut removes less
  }
  TempDir dir;
  const std::string official = shared_dir() + "/weights/premamba_synthetic_official.pth";
  const std::string cal = dir.file("adaptive.pth");
  write_calibrated_checkpoint(official, cal, 0.3, nullptr, ThresholdRule::Adaptive);
  EXPECT_EQ(Derainer(cal, {}).threshold_rule(), ThresholdRule::Adaptive);
  EXPECT_DOUBLE_EQ(Derainer(cal, {}).threshold(), 0.3);
  DerainerOptions o;
  o.threshold_rule = ThresholdRule::Fixed;
  EXPECT_EQ(Derainer(cal, o).threshold_rule(), ThresholdRule::Fixed);
  EXPECT_EQ(Derainer(official, {}).threshold_rule(), ThresholdRule::Fixed);
}
