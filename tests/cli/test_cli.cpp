// End-to-end: the premamba program as a user runs it (exit codes, output, files left behind).
#include <sys/wait.h>

#include <algorithm>
#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>

#include <fmt/format.h>

#include "premamba/checkpoint.hpp"
#include "premamba/io.hpp"
#include "premamba/toy_scene.hpp"
#include "premamba/viz.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::testing;

namespace {
CmdResult run(const std::string& args) {
  return run_cli(args);
}
const std::string kSample = source_dir() + "/samples/rainy_street.raw";
}  // namespace

TEST(Cli, InfoOnTheShippedSample) {
  const CmdResult r = run("info " + kSample);
  ASSERT_EQ(r.code, 0) << r.out;
  const EventBuffer ev = read_events(kSample);
  EXPECT_NE(r.out.find("format    evt3"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("geometry  346x260"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("events    " + std::to_string(ev.size())), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("polarity  ON"), std::string::npos);
  const CmdResult j = run("info --json " + real_data("evt3_pedestrians.raw"));
  ASSERT_EQ(j.code, 0) << j.out;
  EXPECT_NE(j.out.find("\"events\": 5000"), std::string::npos) << j.out;
  EXPECT_NE(j.out.find("\"width\": 1280"), std::string::npos);
}

TEST(Cli, ConvertEveryWritableFormatAndBack) {
  TempDir dir;
  const EventBuffer ref = read_events(source_dir() + "/samples/rainy_street_labelled.npz");
  std::string prev = source_dir() + "/samples/rainy_street_labelled.npz";
  for (const char* ext : {".npy", ".txt", ".dat", ".raw", ".h5", ".aedat4", ".npz"}) {
    const std::string out = dir.file(std::string("c") + ext);
    const CmdResult r = run("convert -q --geometry 346x260 " + prev + " " + out);
    ASSERT_EQ(r.code, 0) << ext << ": " << r.out;
    const EventBuffer back = read_events(out, {Format::Auto, {346, 260}});
    expect_same_events(back, ref);
    prev = out;
  }
  // EVT2 by flag.
  const CmdResult r = run("convert -q --to evt2 " + kSample + " " + dir.file("e2.raw"));
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_EQ(detect_format(dir.file("e2.raw")), Format::Evt2);
  expect_same_events(read_events(dir.file("e2.raw")), read_events(kSample));
}

// A text file has no geometry: the RAW writer needs one before the first chunk, so convert takes
// the extent of all events (a first pass), not of the first chunk (2^20 events).
TEST(Cli, ConvertWithoutGeometryUsesTheExtentOfAllEvents) {
  TempDir dir;
  {
    std::string s;
    s.reserve(size_t(14) << 20);
    for (int i = 0; i < (1 << 20) + 10; ++i)
      s += std::to_string(i) + " " + std::to_string(i % 100) + " 7 1\n";
    s += "2000000 639 479 0\n";
    put_text(dir.file("big.txt"), s);
  }
  const CmdResult r = run("convert -q " + dir.file("big.txt") + " " + dir.file("big.raw"));
  ASSERT_EQ(r.code, 0) << r.out;
  const EventBuffer back = read_events(dir.file("big.raw"));
  EXPECT_EQ(back.geometry, (Geometry{640, 480}));
  ASSERT_EQ(back.size(), size_t(1 << 20) + 11);
  EXPECT_EQ(back.x.back(), 639);
}

TEST(Cli, BadInputExitsNonZeroAndLeavesNoOutput) {
  TempDir dir;
  {
    std::ofstream f(dir.file("bad.txt"));
    f << "0.1 1 2 1\n0.2 1 2 1\nnan 3 4 1\n";
  }
  const CmdResult r = run("convert " + dir.file("bad.txt") + " " + dir.file("out.npz"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.out.find("bad.txt: line 3"), std::string::npos) << r.out;
  EXPECT_FALSE(std::filesystem::exists(dir.file("out.npz")));
  size_t files = 0;
  for (auto& e : std::filesystem::directory_iterator(dir.path())) files += e.is_regular_file();
  EXPECT_EQ(files, 1u) << "a temporary output was left behind";
  const CmdResult missing = run("info " + dir.file("nope.raw"));
  EXPECT_NE(missing.code, 0);
  EXPECT_NE(missing.out.find("nope.raw"), std::string::npos);
  EXPECT_NE(run("render " + kSample + " " + dir.file("x.png") + " --duration 0").code, 0);
}

TEST(Cli, RenderGridOfLabelledSample) {
  TempDir dir;
  const CmdResult r = run("render " + source_dir() + "/samples/rainy_street_labelled.npz " +
                          dir.file("g.png") + " --grid 4 --duration 20ms --from 100ms");
  ASSERT_EQ(r.code, 0) << r.out;
  const Image im = read_png(dir.file("g.png"));
  EXPECT_EQ(im.width, 2 * 346 + 4);
  EXPECT_EQ(im.height, 2 * 260 + 4);
  const auto c = palette_colours(false);
  size_t rain = 0, clean = 0;
  for (int y = 0; y < im.height; ++y)
    for (int x = 0; x < im.width; ++x) {
      rain += im.at(x, y) == c.rain;
      clean += im.at(x, y) == c.clean;
    }
  EXPECT_GT(rain, 100u);
  EXPECT_GT(clean, 100u);
}

TEST(Cli, ConvertSortOrdersByTimeAndKeepsEveryEvent) {
  TempDir dir;
  // The labelled sample with its events in a scrambled order (ties in t included).
  const EventBuffer sample = read_events(source_dir() + "/samples/rainy_street_labelled.npz");
  std::vector<size_t> rows(sample.size());
  for (size_t i = 0; i < rows.size(); ++i) rows[i] = (i * 7919) % rows.size();
  ASSERT_NE(sample.size() % 7919, 0u);  // 7919 is prime: rows is a permutation
  const EventBuffer in = sample.gather(rows);
  ASSERT_FALSE(in.is_time_sorted());
  const std::string src = dir.file("scrambled.npz");
  write_events(src, in);
  const CmdResult r = run("convert -q --sort " + src + " " + dir.file("sorted.npz"));
  ASSERT_EQ(r.code, 0) << r.out;
  const EventBuffer out = read_events(dir.file("sorted.npz"));
  ASSERT_EQ(out.size(), in.size());
  EXPECT_TRUE(out.is_time_sorted());
  EventBuffer want = in;
  want.sort_by_time();  // stable: the same order as the command's
  expect_same_events(out, want);
  ASSERT_TRUE(out.has_labels());
  EXPECT_EQ(out.label, want.label);
}

TEST(Cli, ModelInfoCountsFlops) {
  const std::string w = shared_dir() + "/weights/premamba_synthetic_official.pth";
  const CmdResult r = run("--threads 2 model-info --window 30ms " + w);  // 150 ms of toy
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("parameters  264632"), std::string::npos) << r.out;
  const size_t at = r.out.find("GFLOPs per 100K events");
  ASSERT_NE(at, std::string::npos) << r.out;
  // The figure before it: tens of GFLOPs for this network (docs/results.md).
  const size_t line = r.out.rfind('\n', at) + 1;
  const double g = std::stod(r.out.substr(line, at - line));
  EXPECT_GT(g, 5);
  EXPECT_LT(g, 200);
  const CmdResult quick = run("model-info --no-flops " + w);
  ASSERT_EQ(quick.code, 0) << quick.out;
  EXPECT_EQ(quick.out.find("GFLOPs"), std::string::npos) << quick.out;
}

// Issue 14, item 16: filter / derain / convert with OUT naming IN replaced the recording.
TEST(Cli, AnOutputThatIsTheInputIsRefusedAndTheInputKept) {
  TempDir dir;
  const std::string in = dir.file("rec.raw");
  std::filesystem::copy_file(kSample, in);
  const std::vector<uint8_t> before = file_bytes(in);
  std::filesystem::create_symlink(in, dir.file("link.raw"));
  for (const std::string& cmd :
       {"filter --method baf " + in + " " + in, "derain " + in + " " + dir.file("link.raw"),
        "convert " + in + " " + dir.path().string() + "/./rec.raw"}) {
    const CmdResult r = run(cmd);
    EXPECT_NE(r.code, 0) << cmd;
    EXPECT_NE(r.out.find("is the input file"), std::string::npos) << cmd << ": " << r.out;
    EXPECT_EQ(file_bytes(in), before) << cmd;
  }
}

// Issue 14, item 15: thresholds outside [0, 1) removed all or nothing without a word; item 5:
// --threads 1000 started about 2000 threads.
TEST(Cli, OutOfRangeOptionsAreErrorsNamingTheFlag) {
  TempDir dir;
  for (const char* t : {"-0.5", "2", "nan", "1"}) {
    const CmdResult r =
        run("derain --threshold " + std::string(t) + " " + kSample + " " + dir.file("o.raw"));
    EXPECT_NE(r.code, 0) << t;
    EXPECT_NE(r.out.find("--threshold"), std::string::npos) << t << ": " << r.out;
    EXPECT_FALSE(std::filesystem::exists(dir.file("o.raw")));
  }
  const CmdResult w = run("derain --windows 0 " + kSample + " " + dir.file("o.raw"));
  EXPECT_NE(w.out.find("--windows must be in 1..64"), std::string::npos) << w.out;
  const CmdResult many = run("--threads 1000 info " + kSample);
  EXPECT_EQ(many.code, 0) << many.out;
}

// Issue 14, item 20: SIGTERM / SIGINT left OUT.tmp-PID-RAND files of up to 155 MB behind.
TEST(Cli, ASignalRemovesTheTemporaryOutput) {
  TempDir dir;
  for (const char* sig : {"TERM", "INT"}) {
    // derain of the sample takes seconds; the signal comes while the output is being written.
    const std::string cmd = std::string("timeout -s ") + sig + " 1.5 " + PREMAMBA_CLI +
                            " --threads 1 derain " + kSample + " " + dir.file("out.h5") +
                            " > /dev/null 2>&1";
    const int st = std::system(cmd.c_str());
    ASSERT_TRUE(WIFEXITED(st));
    EXPECT_EQ(WEXITSTATUS(st), 124) << sig << ": the run ended before the signal";
    size_t left = 0;
    for (auto& e : std::filesystem::directory_iterator(dir.path()))
      ++left, ADD_FAILURE() << e.path();
    EXPECT_EQ(left, 0u) << sig;
  }
}

// Issue 14, item 12: converting a labelled file to raw / dat / aedat4 dropped the labels silently.
TEST(Cli, ConvertSaysWhenTheOutputCannotKeepTheLabels) {
  TempDir dir;
  const std::string labelled = source_dir() + "/samples/rainy_street_labelled.npz";
  for (const char* ext : {"raw", "dat", "aedat4"}) {
    const CmdResult r = run("convert " + labelled + " " + dir.file(std::string("o.") + ext));
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_NE(r.out.find("warning: "), std::string::npos) << ext << ": " << r.out;
    EXPECT_NE(r.out.find("labels of"), std::string::npos) << ext << ": " << r.out;
  }
  for (const std::string& args :
       {labelled + " " + dir.file("o.npz"), labelled + " " + dir.file("n.raw") + " --no-labels",
        kSample + " " + dir.file("u.dat")}) {
    const CmdResult r = run("convert " + args);
    ASSERT_EQ(r.code, 0) << r.out;
    EXPECT_EQ(r.out.find("warning"), std::string::npos) << args << ": " << r.out;
  }
}

// Issue 14, item 4b: times that RAW cannot reach without gigabytes of padding are refused with
// the way out, and `convert --rebase` takes it: times shifted so that the first event is at 0.
TEST(Cli, ConvertRebaseShiftsEpochTimesIntoRaw) {
  TempDir dir;
  EventBuffer ev;
  ev.geometry = {64, 48};
  const int64_t epoch = 1605537493718345;  // DVXplorer times are epoch microseconds
  for (int k = 0; k < 100; ++k)
    ev.push_back(uint16_t(k % 64), uint16_t(k % 48), epoch + 37 * k, k & 1);
  write_events(dir.file("epoch.npz"), ev);
  const CmdResult refused = run("convert " + dir.file("epoch.npz") + " " + dir.file("o.raw"));
  EXPECT_NE(refused.code, 0);
  EXPECT_NE(refused.out.find("--rebase"), std::string::npos) << refused.out;
  EXPECT_FALSE(std::filesystem::exists(dir.file("o.raw")));
  const CmdResult r = run("convert --rebase " + dir.file("epoch.npz") + " " + dir.file("o.raw"));
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("shifted by -" + std::to_string(epoch) + " us"), std::string::npos) << r.out;
  const EventBuffer back = read_events(dir.file("o.raw"));
  ASSERT_EQ(back.size(), ev.size());
  for (size_t i = 0; i < ev.size(); ++i) EXPECT_EQ(back.t[i], ev.t[i] - epoch) << i;
  EXPECT_EQ(back.x, ev.x);
}

// Issue 14, item 6: `render --grid 64 --scale 16` of a 346x260 file needed over 6 GB. The
// picture is bounded before anything is read, naming the options; what fits renders tile by
// tile into the one output image.
TEST(Cli, RenderRefusesPicturesBeyondItsBound) {
  TempDir dir;
  const CmdResult big = run("render --grid 64 --scale 16 " + kSample + " " + dir.file("big.png"));
  EXPECT_NE(big.code, 0);
  EXPECT_NE(big.out.find("--scale"), std::string::npos) << big.out;
  EXPECT_NE(big.out.find("pixels"), std::string::npos) << big.out;
  EXPECT_FALSE(std::filesystem::exists(dir.file("big.png")));
  const CmdResult ok = run("render --grid 6 --columns 3 --scale 2 --duration 10ms " + kSample +
                           " " + dir.file("ok.png"));
  ASSERT_EQ(ok.code, 0) << ok.out;
  const Image img = read_png(dir.file("ok.png"));
  const Geometry g = open_reader(kSample)->info().geometry;
  EXPECT_EQ(img.width, 3 * 2 * g.width + 2 * 4);
  EXPECT_EQ(img.height, 2 * 2 * g.height + 4);
}

// Issue 14, item 25: the "no partial output" tests failed before any writer opened. Here each
// command fails in the middle of its stream, after its writer has written: convert and filter
// on a text file whose line 1,100,001 is garbage (the first chunk of 2^20 events is written
// first), derain on events whose last window comes 2^32 us later, which its .dat output
// refuses after the earlier windows were written. Each exits non-zero, names the problem, and
// leaves nothing but the input.
TEST(Cli, AFailureInTheMiddleOfTheStreamLeavesNoOutput) {
  TempDir dir;
  {
    std::string text;
    text.reserve(20u << 20);
    for (int i = 0; i < 1'100'000; ++i)
      text += std::to_string(i) + " " + std::to_string(i % 300) + " " + std::to_string(i % 200) +
              " " + std::to_string(i & 1) + "\n";
    text += "12 garbage here 1\n";
    put_text(dir.file("bad.txt"), text);
  }
  const auto only_inputs_left = [&](const std::vector<std::string>& inputs) {
    for (auto& e : std::filesystem::directory_iterator(dir.path())) {
      const std::string name = e.path().filename().string();
      EXPECT_NE(std::find(inputs.begin(), inputs.end(), name), inputs.end())
          << "left behind: " << name;
    }
  };
  for (const std::string cmd : {"convert", "filter --method baf"}) {
    for (const char* out : {"o.npz", "o.raw", "o.h5"}) {
      // --geometry: no first pass over the input (which would fail before a writer opens).
      const CmdResult r =
          run(cmd + " --geometry 300x200 " + dir.file("bad.txt") + " " + dir.file(out));
      EXPECT_NE(r.code, 0) << cmd << " -> " << out;
      EXPECT_NE(r.out.find("line 1100001"), std::string::npos) << r.out;
      only_inputs_left({"bad.txt"});
    }
  }
  ToySceneOptions toy;
  toy.geometry = {96, 72};
  toy.duration_us = 450000;
  toy.seed = 9;
  toy.rain_drops_per_s = 400;
  EventBuffer ev = toy_rain_scene(toy);
  ev.push_back(5, 5, ev.t.back() + (int64_t(1) << 32), 1);
  if (ev.has_labels()) ev.label.push_back(kLabelBackground);
  write_events(dir.file("gap.npz"), ev);
  const CmdResult r = run("derain -q --emit all " + dir.file("gap.npz") + " " + dir.file("o.dat") +
                          " --probabilities " + dir.file("p.npz"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.out.find("o.dat"), std::string::npos) << r.out;
  only_inputs_left({"bad.txt", "gap.npz"});
}

// Issue 12: a threshold chosen on validation data travels with the model. calibrate writes it
// into a copy of the checkpoint; model-info shows it; derain and eval use it unless told
// otherwise; a floor no threshold reaches is an error that writes nothing.
TEST(Cli, CalibrateStoresAThresholdThatDerainAndEvalUse) {
  TempDir dir;
  const std::string labelled = source_dir() + "/samples/rainy_street_labelled.npz";
  const std::string shipped = source_dir() + "/models/premamba_sim.pth";
  const std::string cal = dir.file("cal.pth");
  const std::string common = "--threads 2 calibrate -q --limit 2 --threshold 0.3,0.7 " + labelled +
                             " --model " + shipped + " --rule fixed --out " + cal;
  CmdResult r = run(common + " --min-sr 0.999");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.out.find("no threshold keeps a mean SR of 0.999"), std::string::npos) << r.out;
  EXPECT_FALSE(std::filesystem::exists(cal));
  r = run(common + " --min-sr 0 --table " + dir.file("cal.md"));
  ASSERT_EQ(r.code, 0) << r.out;
  const size_t at = r.out.find("chosen threshold ");
  ASSERT_NE(at, std::string::npos) << r.out;
  const double chosen = std::stod(r.out.substr(at + 17));
  EXPECT_TRUE(chosen == 0.3 || chosen == 0.7) << r.out;
  EXPECT_TRUE(std::filesystem::exists(dir.file("cal.md")));
  r = run("model-info --no-flops " + cal);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("threshold   " + fmt::format("{}", chosen) + " (calibrated"),
            std::string::npos)
      << r.out;
  // derain without --threshold = derain --threshold <chosen>, and not the 0.5 of the original.
  const std::string in = source_dir() + "/samples/rainy_street.raw";
  auto derain = [&](const std::string& model, const std::string& extra, const std::string& out) {
    const CmdResult d = run("--threads 2 derain " + in + " " + dir.file(out) + " -m " + model +
                            " --mode chunked " + extra);
    EXPECT_EQ(d.code, 0) << d.out;
    return d.out;
  };
  const std::string own = derain(cal, "", "own.npz");
  EXPECT_NE(own.find("the model's calibrated one"), std::string::npos) << own;
  derain(shipped, fmt::format("--threshold {}", chosen), "given.npz");
  const std::string half = derain(cal, "--threshold 0.5", "half.npz");
  EXPECT_EQ(half.find("calibrated"), std::string::npos) << half;
  const EventBuffer a = read_events(dir.file("own.npz")), b = read_events(dir.file("given.npz")),
                    c = read_events(dir.file("half.npz"));
  EXPECT_EQ(a.t, b.t);
  EXPECT_NE(a.size(), c.size());
  // eval: the calibrated threshold is its row "model".
  r = run("--threads 2 eval " + labelled + " --methods model --limit 2 --no-roc -m " + cal +
          " --out " + dir.file("eval"));
  ASSERT_EQ(r.code, 0) << r.out;
  const std::vector<uint8_t> bytes = file_bytes(dir.file("eval/results.json"));
  const std::string json(bytes.begin(), bytes.end());
  EXPECT_NE(json.find(fmt::format("\"threshold\": {}", chosen)), std::string::npos) << json;
  // The checkpoint is not replaced by its calibrated copy.
  r = run("calibrate -q --limit 1 " + labelled + " --model " + cal + " --out " + cal);
  EXPECT_NE(r.code, 0);
  // The adaptive rule travels too: model-info names it, derain applies it by default.
  const std::string adaptive = dir.file("adaptive.pth");
  r = run("--threads 2 calibrate -q --limit 2 --threshold 0.1 --min-sr 0 --rule adaptive " +
          labelled + " --model " + shipped + " --out " + adaptive);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("chosen threshold 0.1 (adaptive rule)"), std::string::npos) << r.out;
  r = run("model-info --no-flops " + adaptive);
  EXPECT_NE(r.out.find("rule        adaptive"), std::string::npos) << r.out;
  EXPECT_NE(derain(adaptive, "", "ad.npz").find(", adaptive)"), std::string::npos);
  derain(shipped, "--threshold 0.1 --threshold-rule adaptive", "ad_given.npz");
  derain(shipped, "--threshold 0.1 --threshold-rule fixed", "fixed_01.npz");
  const EventBuffer ad = read_events(dir.file("ad.npz"));
  EXPECT_EQ(ad.t, read_events(dir.file("ad_given.npz")).t);
  EXPECT_GT(ad.size(), read_events(dir.file("fixed_01.npz")).size());  // it keeps more
  r = run("derain " + in + " " + dir.file("x.npz") + " --threshold-rule sometimes");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.out.find("sometimes"), std::string::npos) << r.out;
  // A dry recording (here the unlabelled sample, called rain-free) bounds the choice: no
  // threshold keeps all of its events, so the floor 1 is refused and nothing is written.
  const std::string dry_cal = dir.file("dry.pth");
  r = run("--threads 2 calibrate -q --limit 2 --threshold 0.3,0.7 " + labelled + " --model " +
          shipped + " --min-sr 0 --dry " + in + " --dry-min-sr 1 --out " + dry_cal);
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.out.find("--dry-min-sr"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("(dry) SR"), std::string::npos) << r.out;  // the table came first
  EXPECT_FALSE(std::filesystem::exists(dry_cal));
  r = run("--threads 2 eval " + in + " --dry --methods model,stcf --limit 2 --no-roc -m " +
          shipped + " --out " + dir.file("dry_eval"));
  ASSERT_EQ(r.code, 0) << r.out;
  const std::vector<uint8_t> dry_md = file_bytes(dir.file("dry_eval/table.md"));
  EXPECT_NE(std::string(dry_md.begin(), dry_md.end()).find(" all SR / kept |"), std::string::npos);
  const std::vector<uint8_t> dry_js = file_bytes(dir.file("dry_eval/results.json"));
  EXPECT_NE(std::string(dry_js.begin(), dry_js.end()).find("\"dry\": true"), std::string::npos);
  EXPECT_FALSE(std::filesystem::exists(dir.file("dry_eval/roc.png")));  // no rain, no curve
  r = run("--threads 2 eval " + in + " --methods stcf --limit 2 --no-roc");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.out.find("a dry recording"), std::string::npos) << r.out;
}

// average: the mean of checkpoints of one model, written to OUT (never over an input), with no
// threshold until it is calibrated; bad weights and files of another model are named.
TEST(Cli, AverageWritesTheMeanOfCheckpointsOfOneModel) {
  TempDir dir;
  const std::string shipped = source_dir() + "/models/premamba_sim.pth";
  const std::string official = shared_dir() + "/weights/premamba_synthetic_official.pth";
  const std::string soup = dir.file("soup.pth");
  CmdResult r = run("average " + shipped + " " + official + " --weights 1,3 --out " + soup);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("averaged 2 checkpoints"), std::string::npos) << r.out;
  const Checkpoint mean = load_checkpoint(soup), a = load_checkpoint(shipped),
                   b = load_checkpoint(official);
  EXPECT_FALSE(mean.threshold);
  ASSERT_EQ(mean.state_dict.size(), a.state_dict.size());
  for (size_t k = 0; k < a.state_dict.size(); ++k) {
    const auto& [key, t] = mean.state_dict[k];
    if (!t.is_floating_point()) continue;
    EXPECT_TRUE(torch::allclose(t, 0.25 * a.state_dict[k].second + 0.75 * *b.find(key), 1e-5, 1e-6))
        << key;
  }
  r = run("model-info --no-flops " + soup);
  EXPECT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("none calibrated"), std::string::npos) << r.out;
  r = run("average " + shipped + " " + soup + " --out " + soup);
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.out.find("is the input file"), std::string::npos) << r.out;
  r = run("average " + shipped + " " + official + " --weights 1,x --out " + dir.file("w.pth"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.out.find("'x' is not a number"), std::string::npos) << r.out;
  r = run("average " + shipped + " --out " + dir.file("one.pth"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.out.find("at least two"), std::string::npos) << r.out;
  r = run("average " + shipped + " " + dir.file("absent.pth") + " --out " + dir.file("n.pth"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.out.find("absent.pth"), std::string::npos) << r.out;
  for (const char* name : {"w.pth", "one.pth", "n.pth"})
    EXPECT_FALSE(std::filesystem::exists(dir.file(name))) << name;
}

namespace {
/// A bash command line (pipes, PIPESTATUS) with $P the premamba program; its status and stdout
/// + stderr.
CmdResult run_shell(const std::string& line) {
  std::string quoted;  // for bash -c '...'
  for (const char c : "P=" + std::string(PREMAMBA_CLI) + "; " + line)
    quoted += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return run_command("bash -c '" + quoted + "' 2>&1");
}
}  // namespace

// Issue 34, item 3: derain from a pipe to a pipe writes what the file run writes, byte for byte;
// --stats goes to stderr and leaves the event stream alone; a reader that closes the pipe early
// ends the run quietly with status 0.
TEST(Cli, DerainRunsFromAPipeToAPipe) {
  TempDir dir;
  const std::string common = "--threads 2 derain --mode chunked ";
  CmdResult r = run(common + "-q " + kSample + " " + dir.file("file.raw"));
  ASSERT_EQ(r.code, 0) << r.out;
  r = run_shell("cat " + kSample + " | $P " + common + "--stats - - --to evt3 > " +
                dir.file("pipe.raw") + " 2> " + dir.file("stats.txt") + "; exit ${PIPESTATUS[1]}");
  ASSERT_EQ(r.code, 0) << r.out << file_text(dir.file("stats.txt"));
  EXPECT_EQ(file_bytes(dir.file("pipe.raw")), file_bytes(dir.file("file.raw")));
  const std::string stats = file_text(dir.file("stats.txt"));
  EXPECT_NE(stats.find("stats: batch 1:"), std::string::npos) << stats;
  EXPECT_NE(stats.find("lag mean"), std::string::npos) << stats;
  EXPECT_NE(stats.find("events in, "), std::string::npos) << stats;  // the summary, not stdout

  // The reader takes 10 bytes and goes: derain's next write meets a closed pipe.
  r = run_shell("$P " + common + "-q " + kSample + " - --to evt3 | head -c 10 > /dev/null; " +
                "exit ${PIPESTATUS[0]}");
  EXPECT_EQ(r.code, 0) << r.out;
  EXPECT_EQ(r.out.find("error"), std::string::npos) << r.out;
}

// --max-points: a sample over it is an error naming the window, with no output left behind;
// --stats reports the largest sample, which a limit of its size lets through.
TEST(Cli, DerainRefusesASampleOverMaxPointsNamingItsWindow) {
  TempDir dir;
  const std::string common = "--threads 2 derain --mode chunked -q " + kSample + " ";
  CmdResult r = run(common + dir.file("ok.raw") + " --stats");
  ASSERT_EQ(r.code, 0) << r.out;
  const size_t at = r.out.find("stats: largest sample: window ");
  ASSERT_NE(at, std::string::npos) << r.out;
  const std::string rest = r.out.substr(at);
  const int64_t events = std::stoll(rest.substr(rest.find(", ") + 2));
  ASSERT_GT(events, 1);
  r = run(common + dir.file("limit.raw") + " --max-points " + std::to_string(events));
  EXPECT_EQ(r.code, 0) << r.out;
  EXPECT_EQ(file_bytes(dir.file("limit.raw")), file_bytes(dir.file("ok.raw")));
  r = run(common + dir.file("over.raw") + " --max-points " + std::to_string(events - 1));
  EXPECT_EQ(r.code, 1) << r.out;
  EXPECT_NE(r.out.find("the sample of window "), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("more than max_points = " + std::to_string(events - 1)), std::string::npos)
      << r.out;
  EXPECT_FALSE(std::filesystem::exists(dir.file("over.raw")));
  r = run(common + dir.file("zero.raw") + " --max-points 0");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.out.find("--max-points must be >= 1"), std::string::npos) << r.out;
}

// A stream that cannot be (npz in, npz out, no format named for stdout) and a stream cut in
// the middle of a word: errors naming the stream, and no output file left.
TEST(Cli, PipesRefuseWhatCannotStreamAndNameWhereAStreamBreaks) {
  TempDir dir;
  CmdResult r = run("convert -q " + kSample + " " + dir.file("s.npz"));
  ASSERT_EQ(r.code, 0) << r.out;
  r = run_shell("cat " + dir.file("s.npz") + " | $P info -");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.out.find("standard input: npz cannot be read from a stream"), std::string::npos)
      << r.out;
  r = run_shell("$P convert " + kSample + " - --to npz > /dev/null");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.out.find("npz cannot be written to a stream"), std::string::npos) << r.out;
  r = run_shell("$P convert " + kSample + " - > /dev/null");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.out.find("--to"), std::string::npos) << r.out;

  const size_t n = file_bytes(kSample).size();
  r = run_shell("head -c " + std::to_string(n - 1) + " " + kSample + " | $P convert -q - " +
                dir.file("cut.dat"));
  EXPECT_NE(r.code, 0);
  // (The file has whole 16-bit words: the last one is cut at byte n - 2.)
  EXPECT_NE(r.out.find("standard input: byte " + std::to_string(n - 2)), std::string::npos)
      << r.out;
  EXPECT_NE(r.out.find("truncated"), std::string::npos) << r.out;
  EXPECT_FALSE(std::filesystem::exists(dir.file("cut.dat")));
  // The whole stream converts, to a pipe as well, to the file's events.
  r = run_shell("cat " + kSample + " | $P convert -q - - --to dat > " + dir.file("whole.dat"));
  ASSERT_EQ(r.code, 0) << r.out;
  expect_same_events(read_events(dir.file("whole.dat")), read_events(kSample));
}
