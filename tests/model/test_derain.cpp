// The test protocol on awkward inputs (one event, one window, empty windows), determinism, and
// `premamba derain` end to end on a small generated recording.
#include <sys/wait.h>

#include <cstdio>

#include <fstream>

#include "golden_support.hpp"
#include "premamba/io.hpp"
#include "premamba/test_protocol.hpp"
#include "premamba/toy_scene.hpp"

using namespace premamba;
using namespace premamba::testing;

namespace {
PreMamba& model() {
  return shared_official_model();
}
SamplePrediction predict(const Sample& s, uint64_t seed = 0) {
  std::mt19937_64 rng(seed);
  OrderPermutation perm;
  perm.rng = &rng;
  return predict_sample(model(), s, {}, rng, perm);
}
void expect_valid(const SamplePrediction& p, size_t n) {
  ASSERT_EQ(p.rain_probability.size(), n);
  for (float v : p.rain_probability) {
    EXPECT_GE(v, 0.0f);
    EXPECT_LE(v, 1.0f);
  }
}
EventBuffer scene(int64_t us, uint64_t seed) {
  ToySceneOptions o;
  o.geometry = {64, 48};
  o.duration_us = us;
  o.seed = seed;
  o.rain_drops_per_s = 300;
  return toy_rain_scene(o);
}
}  // namespace

TEST(Derain, OneEventOneWindowAndEmptyWindowsWork) {
  EventBuffer one;
  one.geometry = {64, 48};
  one.push_back(10, 10, 5, 1);
  expect_valid(predict(SampleBuilder(5).push(split_windows(one)[0])), 5);  // 1 event x 5 windows

  const EventBuffer ev = scene(100000, 3);
  const auto ws = split_windows(ev, 100000);
  ASSERT_EQ(ws.size(), 1u);
  const Sample single = SampleBuilder(1).push(ws[0]);  // one window only
  expect_valid(predict(single), single.size());

  // Windows 1 and 2 empty: a gap in the recording.
  EventBuffer gap = scene(100000, 4);
  const EventBuffer late = scene(100000, 5);
  for (size_t i = 0; i < late.size(); ++i)
    gap.push_back(late.x[i], late.y[i], late.t[i] + 300000, late.p[i]);
  gap.label.clear();
  SampleBuilder b(5);
  Sample last;
  for (auto& w : split_windows(gap, 100000)) last = b.push(w);
  EXPECT_EQ(last.offsets[2] - last.offsets[1], 0);  // tn = 1 empty
  expect_valid(predict(last), last.size());
}

TEST(Derain, DeterministicForASeed) {
  const auto ws = split_windows(scene(200000, 6), 100000);
  SampleBuilder b(2);
  b.push(ws[0]);
  const Sample s = b.push(ws[1]);
  const auto a = predict(s, 7), c = predict(s, 7);
  EXPECT_EQ(a.rain_probability, c.rain_probability);
  EXPECT_GE(a.fragments, 1);
}

TEST(Derain, CommandPartitionsTheStream) {
  TempDir dir;
  const EventBuffer ev = scene(300000, 8);
  write_events(dir.file("in.raw"), ev);
  const std::string w = shared_dir() + "/weights/premamba_synthetic_official.pth";
  auto run = [&](const std::string& args) {
    const std::string cmd = std::string(PREMAMBA_CLI) + " --threads 2 derain -q " +
                            dir.file("in.raw") + " " + args + " --model " + w +
                            " --mode chunked --windows 3 > /dev/null 2>&1";
    const int st = std::system(cmd.c_str());
    return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  };
  ASSERT_EQ(run(dir.file("bg.raw")), 0);
  ASSERT_EQ(run(dir.file("rain.raw") + " --emit rain"), 0);
  ASSERT_EQ(run(dir.file("all.npz") + " --emit all --probabilities " + dir.file("p.npy")), 0);
  const EventBuffer bg = read_events(dir.file("bg.raw")), rain = read_events(dir.file("rain.raw"));
  const EventBuffer all = read_events(dir.file("all.npz")), probs = read_events(dir.file("p.npy"));
  EXPECT_EQ(bg.size() + rain.size(), ev.size());
  ASSERT_EQ(all.size(), ev.size());
  ASSERT_EQ(probs.prob.size(), ev.size());
  size_t predicted_rain = 0;
  for (size_t i = 0; i < all.size(); ++i) {
    predicted_rain += all.label[i] == kLabelRain;
    EXPECT_EQ(all.label[i] == kLabelRain, probs.prob[i] > 0.5f) << i;
  }
  EXPECT_EQ(predicted_rain, rain.size());
  // Same seed, same result.
  ASSERT_EQ(run(dir.file("bg2.raw")), 0);
  expect_same_events(read_events(dir.file("bg2.raw")), bg);
  // A missing checkpoint is a clear error, no output.
  const std::string cmd = std::string(PREMAMBA_CLI) + " derain -q " + dir.file("in.raw") + " " +
                          dir.file("x.raw") + " --model " + dir.file("none.pth") +
                          " > /dev/null 2>&1";
  EXPECT_NE(std::system(cmd.c_str()), 0);
  EXPECT_FALSE(std::filesystem::exists(dir.file("x.raw")));
  // Without --model: $PREMAMBA_MODEL (here the official weights) gives the same result as
  // passing it; a PREMAMBA_MODEL that does not exist is named in the error.
  const std::string base =
      std::string(PREMAMBA_CLI) + " --threads 2 derain -q " + dir.file("in.raw") + " ";
  const std::string tail = " --mode chunked --windows 3 > " + dir.file("log.txt") + " 2>&1";
  ASSERT_EQ(std::system(("PREMAMBA_MODEL=" + w + " " + base + dir.file("bg3.raw") + tail).c_str()),
            0);
  expect_same_events(read_events(dir.file("bg3.raw")), bg);
  EXPECT_NE(std::system(
                ("PREMAMBA_MODEL=" + dir.file("gone.pth") + " " + base + dir.file("bg4.raw") + tail)
                    .c_str()),
            0);
  std::ifstream log(dir.file("log.txt"));
  const std::string text((std::istreambuf_iterator<char>(log)), std::istreambuf_iterator<char>());
  EXPECT_NE(text.find("gone.pth"), std::string::npos) << text;
}

namespace {
/// SR / NR / DA that `premamba derain` prints for a labelled input.
struct Scores {
  double sr = -1, nr = -1, da = -1;
};
Scores derain_scores(const std::string& args) {
  const CmdResult r = run_cli("--threads 2 derain " + args);
  EXPECT_EQ(r.code, 0) << r.out;
  const std::string& out = r.out;
  Scores s;
  const size_t at = out.find("labels in the input: SR ");
  EXPECT_NE(at, std::string::npos) << out;
  if (at != std::string::npos)
    std::sscanf(out.c_str() + at,
                "labels in the input: SR %lf (background kept), NR %lf (rain "
                "removed), DA %lf",
                &s.sr, &s.nr, &s.da);
  return s;
}
}  // namespace

// The golden inputs as recordings (five 20 ms windows from t = 0, sorted by time with
// `convert --sort`), derained whole in both context modes: the model keeps the background and
// removes a share of the rain in both (docs/results.md has the figures for several seeds;
// deterministic for the seed and thread count). The strength feature must be -1 / +1: with 0 / 1
// (our buffers' polarity) the same runs removed much less rain in chunked mode.
TEST(Derain, BothModesOnTheGoldenRecordings) {
  TempDir dir;
  const std::string w = shared_dir() + "/weights/premamba_synthetic_official.pth";
  for (const std::string c : {"caseB_346x260"}) {  // A: docs/results.md (test time)
    SCOPED_TRACE(c);
    const std::string rec = dir.file(c + ".npz");
    const std::string conv = std::string(PREMAMBA_CLI) + " convert -q --sort " + golden_dir() +
                             "/" + c + "_input.npz " + rec;
    ASSERT_EQ(std::system(conv.c_str()), 0);
    const std::string common = rec + " " + dir.file("out.npz") + " --model " + w +
                               " --window 20ms --origin 0 --seed 0 --mode ";
    for (const std::string mode : {"sliding", "chunked"}) {
      SCOPED_TRACE(mode);
      const Scores s = derain_scores(common + mode);
      EXPECT_GT(s.sr, 0.99);
      EXPECT_GT(s.nr, 0.18);
      EXPECT_NEAR(s.da, 0.5 * (s.sr + s.nr), 1e-4);
    }
  }
}

// `--engine reference` (the LibTorch modules) and the default fast engine label a recording the
// same way (the same seed draws the same choices; the two differ by float rounding only, far
// from the 0.5 threshold on almost every event), and an unknown engine is refused.
TEST(Derain, EnginesAgreeThroughTheCli) {
  TempDir dir;
  write_events(dir.file("in.raw"), scene(200000, 3));
  const std::string base = "--threads 2 ";
  const std::string args = " derain -q " + dir.file("in.raw") + " ";
  const std::string tail = " --emit all --mode chunked --seed 4 --probabilities ";
  ASSERT_EQ(
      run_cli(base + "--engine reference" + args + dir.file("r.npz") + tail + dir.file("r.npy"))
          .code,
      0);
  ASSERT_EQ(run_cli(base + args + dir.file("f.npz") + tail + dir.file("f.npy")).code, 0);
  const EventBuffer r = read_events(dir.file("r.npy")), f = read_events(dir.file("f.npy"));
  ASSERT_EQ(r.size(), f.size());
  ASSERT_GT(r.size(), 1000u);
  size_t flips = 0;
  float worst = 0;
  for (size_t i = 0; i < r.size(); ++i) {
    worst = std::max(worst, std::abs(r.prob[i] - f.prob[i]));
    flips += (r.prob[i] > 0.5f) != (f.prob[i] > 0.5f);
  }
  EXPECT_LT(worst, 1e-4f);
  EXPECT_LE(flips, r.size() / 10000);
  const CmdResult bad = run_cli(base + "--engine turbo" + args + dir.file("x.npz"));
  EXPECT_NE(bad.code, 0);
  EXPECT_FALSE(std::filesystem::exists(dir.file("x.npz")));
}

// `--stride k` (sliding mode, one pass every k windows): the default is k = 2; k = 1 is the
// official evaluation (every window the current window of its own sample) and k = n is chunked
// mode's grouping (on a recording of whole groups: the same samples, the same draws, so the same
// probabilities bit for bit); any k classifies every event once, in order; k outside 1..n and
// k with chunked mode are refused without an output file.
TEST(Derain, StrideBetweenSlidingAndChunked) {
  TempDir dir;
  write_events(dir.file("in.raw"), scene(1000000, 6));  // 10 windows of 100 ms
  const std::string args = "--threads 2 derain -q " + dir.file("in.raw") + " ";
  const auto probs = [&](const std::string& name, const std::string& opts) {
    const CmdResult r = run_cli(args + dir.file(name + ".npz") + " --emit all --seed 2 " + opts +
                                " --probabilities " + dir.file(name + ".npy"));
    EXPECT_EQ(r.code, 0) << r.out;
    return read_events(dir.file(name + ".npy"));
  };
  const EventBuffer def = probs("default", "");
  const EventBuffer s1 = probs("s1", "--stride 1");
  const EventBuffer s2 = probs("s2", "--mode sliding --stride 2");
  const EventBuffer s3 = probs("s3", "--stride 3");
  const EventBuffer s5 = probs("s5", "--stride 5");
  const EventBuffer chunked = probs("chunked", "--mode chunked");
  ASSERT_GT(s1.size(), 1000u);
  EXPECT_EQ(def.prob, s2.prob);
  EXPECT_EQ(s5.prob, chunked.prob);
  EXPECT_NE(s3.prob, s1.prob);  // other samples classify the older windows
  EXPECT_NE(s2.prob, s1.prob);
  for (const EventBuffer* b : {&def, &s3, &s5, &chunked}) {
    ASSERT_EQ(b->size(), s1.size());
    EXPECT_EQ(b->t, s1.t);
    EXPECT_EQ(b->x, s1.x);
    for (float p : b->prob) ASSERT_TRUE(p >= 0.f && p <= 1.f);
  }
  // --windows 1: the default stride is clamped to 1, the same as asking for it.
  EXPECT_EQ(probs("w1", "--windows 1").prob, probs("w1s1", "--windows 1 --stride 1").prob);
  for (const std::string bad : {"--stride 0", "--stride 6", "--stride 2 --mode chunked"}) {
    const CmdResult r = run_cli(args + dir.file("bad.npz") + " " + bad);
    EXPECT_NE(r.code, 0) << bad;
    EXPECT_NE(r.out.find("--stride"), std::string::npos) << r.out;
    EXPECT_FALSE(std::filesystem::exists(dir.file("bad.npz"))) << bad;
  }
}
