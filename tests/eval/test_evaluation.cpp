// The evaluation driver (evaluation.hpp) as a library: method lists, filters scored per window,
// the ROC sweep against direct runs, the model's thresholds from one pass, and the report.
#include <gtest/gtest.h>

#include <filesystem>

#include "premamba/evaluation.hpp"
#include "test_support.hpp"

using namespace premamba;

namespace {

EvalOptions sample_options(std::vector<std::string> methods) {
  EvalOptions o;
  o.data = premamba::testing::source_dir() + "/samples/rainy_street_labelled.npz";
  o.methods = std::move(methods);
  o.limit = 3;
  return o;
}

}  // namespace

TEST(Evaluation, MethodListsExpandAndRefuseWhatCannotRun) {
  const std::vector<std::string> filters = filters::filter_methods();
  EXPECT_EQ(parse_eval_methods("all", ""), filters);  // no checkpoint: the filters only
  std::vector<std::string> all = {"model"};
  all.insert(all.end(), filters.begin(), filters.end());
  EXPECT_EQ(parse_eval_methods("all", "m.pth"), all);
  EXPECT_EQ(parse_eval_methods("stcf,model", "m.pth"), (std::vector<std::string>{"stcf", "model"}));
  EXPECT_THROW(parse_eval_methods("model", ""), std::invalid_argument);
  EXPECT_THROW(parse_eval_methods("stcf,median", "m.pth"), std::invalid_argument);
}

TEST(Evaluation, RocPointAtTheDefaultEqualsTheTableRow) {
  EvalOptions o = sample_options({"stcf", "dwf"});
  const Evaluation ev(o);
  const EvalReport rep = ev.run();
  ASSERT_EQ(rep.results.size(), 2u);
  ASSERT_EQ(rep.roc.size(), 2u);
  EXPECT_EQ(rep.groups, (std::vector<std::string>{"rainy_street_labelled.npz"}));
  const MethodResult& stcf = rep.results[0];
  EXPECT_EQ(stcf.all.result().samples, 3u);  // --limit 3
  EXPECT_GT(stcf.events, 0u);
  // The sweep's 2000 us point is a separate run at the default dt: the same pooled scores.
  const RocCurve& c = rep.roc[0];
  EXPECT_EQ(c.method, "stcf");
  EXPECT_EQ(c.param, "dt_us");
  const auto at = std::find(c.values.begin(), c.values.end(), 2000.0) - c.values.begin();
  ASSERT_LT(size_t(at), c.values.size());
  const Score p = stcf.all.result().pooled;
  EXPECT_DOUBLE_EQ(c.removed_bg[size_t(at)], 1 - p.sr);
  EXPECT_DOUBLE_EQ(c.removed_rain[size_t(at)], p.nr);
  // A longer window keeps more: removed background falls along the sweep.
  EXPECT_GE(c.removed_bg.front(), c.removed_bg.back());
  EXPECT_GT(c.removed_bg.front(), c.removed_bg.back());
}

TEST(Evaluation, ModelThresholdsComeFromOnePass) {
  EvalOptions o = sample_options({"model"});
  o.model = premamba::testing::source_dir() + "/models/premamba_sim.pth";
  o.limit = 2;
  o.thresholds = {0.5, 0.2, 0.8};
  o.roc = true;
  const EvalReport rep = Evaluation(o).run();
  ASSERT_EQ(rep.results.size(), 3u);
  EXPECT_EQ(rep.results[0].method, "model@0.5");
  EXPECT_EQ(rep.results[1].method, "model@0.2");
  const Score mid = rep.results[0].all.result().pooled, low = rep.results[1].all.result().pooled,
              high = rep.results[2].all.result().pooled;
  EXPECT_GE(low.nr, mid.nr);  // a lower threshold removes more rain and more background
  EXPECT_GE(mid.nr, high.nr);
  EXPECT_LE(low.sr, high.sr);
  EXPECT_GT(low.nr, high.nr);
  for (const MethodResult& r : rep.results) {
    EXPECT_EQ(r.events, rep.results[0].events);  // one pass: the same cost on every row
    EXPECT_EQ(r.seconds, rep.results[0].seconds);
    EXPECT_GT(r.parameters, 0);
  }
  ASSERT_EQ(rep.roc.size(), 1u);
  EXPECT_EQ(rep.roc[0].values, o.thresholds);
  EXPECT_DOUBLE_EQ(rep.roc[0].removed_rain[1], low.nr);
}

TEST(Evaluation, ReportFilesAreWrittenWithOneRowPerMethodAndGroup) {
  EvalOptions o = sample_options({"baf", "ts"});
  o.roc = false;
  const EvalReport rep = Evaluation(o).run();
  const std::string dir = ::testing::TempDir() + "/premamba_eval_report";
  std::filesystem::remove_all(dir);
  write_eval_report(rep, dir);
  for (const char* f : {"table.md", "results.csv", "results.json", "da_by_intensity.png"})
    EXPECT_TRUE(std::filesystem::exists(dir + "/" + f)) << f;
  EXPECT_FALSE(std::filesystem::exists(dir + "/roc.png"));  // no sweeps asked for
  const std::string csv = eval_results_csv(rep);
  EXPECT_EQ(std::count(csv.begin(), csv.end(), '\n'), 1 + 2 * 2);  // header, (group + all) x 2
  EXPECT_NE(eval_table_scores(rep).find("| baf |"), std::string::npos);
  EXPECT_NE(eval_table_efficiency(rep).find("| ts | 0 | - |"), std::string::npos);
}

TEST(Evaluation, BadDataIsRefusedWithTheReason) {
  EvalOptions o = sample_options({"stcf"});
  o.thresholds = {1.0};
  EXPECT_THROW(Evaluation{o}, std::invalid_argument);
  o = sample_options({"stcf"});
  o.data = premamba::testing::source_dir() + "/samples/rainy_street.raw";  // no labels
  try {
    Evaluation e(o);
    FAIL() << "an unlabelled recording was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("no labels"), std::string::npos) << e.what();
  }
}
