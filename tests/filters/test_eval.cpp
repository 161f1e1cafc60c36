// premamba eval end to end on a small simulated EventRain dataset: the tables, the files, the
// plots, and the official metric recomputed from the filter's own decisions.
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "premamba/eventrain.hpp"
#include "premamba/filters.hpp"
#include "premamba/metrics.hpp"
#include "premamba/viz.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::testing;

TEST(Eval, TablesFilesAndPlotsOnASimulatedDataset) {
  TempDir dir;
  const std::string data = dir.file("data"), out = dir.file("out");
  const std::string cli = std::string(PREMAMBA_CLI) + " --threads 2 ";
  ASSERT_EQ(std::system((cli + "simulate -q --out " + data +
                         " --rain 20,150 --duration 0.3 --size 160x120 --seed 5 > /dev/null 2>&1")
                            .c_str()),
            0);
  const std::string w = shared_dir() + "/weights/premamba_synthetic_official.pth";
  const std::string cmd = cli + "eval -q " + data +
                          " --split all --methods model,baf,stcf --model " + w +
                          " --limit 1 --out " + out + " > " + dir.file("log") + " 2>&1";
  const int st = std::system(cmd.c_str());
  ASSERT_TRUE(WIFEXITED(st) && WEXITSTATUS(st) == 0) << cmd;
  namespace fs = std::filesystem;
  for (const char* f :
       {"table.md", "results.csv", "results.json", "roc.json", "roc.png", "da_by_intensity.png"})
    EXPECT_TRUE(fs::exists(out + "/" + f)) << f;
  EXPECT_EQ(read_png(out + "/roc.png").width, 720);
  std::ifstream in(out + "/results.json");
  const nlohmann::json js = nlohmann::json::parse(in);
  ASSERT_EQ(js["methods"].size(), 3u);
  EXPECT_EQ(js["methods"][0]["method"], "model");
  EXPECT_EQ(js["methods"][0]["parameters"], 264632);
  EXPECT_GT(js["methods"][0]["flops"].get<double>(), 0);
  // BAF's figures recomputed here: every window of each group in order, scored per window.
  const EventRainDataset ds(data, "all");
  std::map<std::string, ScoreAccumulator> acc;
  std::map<std::string, std::unique_ptr<filters::EventFilter>> f;
  for (size_t i = 0; i < ds.size(); ++i) {
    const EventBuffer ev = ds.load_window(i);
    auto& flt = f[ds.ref(i).group];
    if (!flt) flt = filters::make_filter("baf", ev.geometry_or_extent());
    std::vector<uint8_t> keep;
    flt->classify(ev, keep);
    // --limit 1 scores the middle window of the three.
    if (ds.ref(i).index != 1) continue;
    std::vector<uint8_t> removed(keep.size());
    for (size_t k = 0; k < keep.size(); ++k) removed[k] = !keep[k];
    acc[ds.ref(i).group].add(confusion(ev.label, removed));
  }
  const auto& baf = js["methods"][1];
  ASSERT_EQ(baf["method"], "baf");
  for (const char* g : {"20mm", "150mm"}) {
    SCOPED_TRACE(g);
    const Scores s = acc.at(g).result();
    EXPECT_EQ(baf["groups"][g]["samples"], 1);
    EXPECT_NEAR(baf["groups"][g]["DA"].get<double>(), s.mean.da, 1e-12);
    EXPECT_NEAR(baf["groups"][g]["SR"].get<double>(), s.mean.sr, 1e-12);
  }
  // A method that does not exist is a clear error.
  EXPECT_NE(std::system((cli + "eval -q " + data + " --methods rbf > /dev/null 2>&1").c_str()), 0);

  // Several thresholds from one pass: a row each, 0.5 equal to the plain run's, NR falling and
  // SR rising with the threshold, and the model's ROC curve with one point per threshold.
  const std::string out2 = dir.file("out2");
  const CmdResult r =
      run_cli("--threads 2 eval -q " + data + " --split all --methods model --model " + w +
              " --limit 1 --threshold 0.05,0.5,0.95 --out " + out2);
  ASSERT_EQ(r.code, 0) << r.out;
  std::ifstream in2(out2 + "/results.json");
  const nlohmann::json j2 = nlohmann::json::parse(in2);
  ASSERT_EQ(j2["methods"].size(), 3u);
  EXPECT_EQ(j2["methods"][1]["method"], "model@0.5");
  for (const char* key : {"SR", "NR", "DA"})
    EXPECT_EQ(j2["methods"][1]["groups"]["all"][key], js["methods"][0]["groups"]["all"][key])
        << key;
  for (int k = 0; k + 1 < 3; ++k) {
    const auto& lo = j2["methods"][k]["groups"]["all"];
    const auto& hi = j2["methods"][k + 1]["groups"]["all"];
    EXPECT_GE(lo["pooled_NR"].get<double>(), hi["pooled_NR"].get<double>());
    EXPECT_LE(lo["pooled_SR"].get<double>(), hi["pooled_SR"].get<double>());
  }
  EXPECT_GT(j2["methods"][0]["groups"]["all"]["pooled_NR"].get<double>(),
            j2["methods"][2]["groups"]["all"]["pooled_NR"].get<double>());
  std::ifstream roc_in(out2 + "/roc.json");
  EXPECT_EQ(nlohmann::json::parse(roc_in)["model"].size(), 3u);
  for (const char* bad : {"1.5", "0.5,x", "-0.1", ""}) {
    const CmdResult b =
        run_cli("eval -q " + data + " --methods model --model " + w + " --threshold '" + bad + "'");
    EXPECT_NE(b.code, 0) << bad;
    EXPECT_NE(b.out.find("--threshold"), std::string::npos) << b.out;
  }
}

TEST(Eval, ALabelledRecordingIsOneGroupOfWindows) {
  TempDir dir;
  const std::string sample = source_dir() + "/samples/rainy_street_labelled.npz";
  const CmdResult r = run_cli("eval " + sample + " --methods stcf --window 100ms --out " +
                              dir.file("o") + " --no-roc");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("rainy_street_labelled.npz SR / NR / DA"), std::string::npos) << r.out;
  std::ifstream in(dir.file("o") + "/results.json");
  const nlohmann::json js = nlohmann::json::parse(in);
  EXPECT_EQ(js["methods"][0]["groups"]["all"]["samples"], 10);  // 1 s of 100 ms windows
  // No labels: a clear error.
  const EventBuffer ev = read_events(sample);
  EventBuffer unlabelled = ev;
  unlabelled.label.clear();
  write_events(dir.file("u.npz"), unlabelled);
  const CmdResult bad = run_cli("eval " + dir.file("u.npz") + " --methods stcf");
  EXPECT_NE(bad.code, 0);
  EXPECT_NE(bad.out.find("no labels"), std::string::npos) << bad.out;
}
