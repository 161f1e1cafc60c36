// The evaluation driver (evaluation.hpp) as a library: method lists, filters scored per window,
// the ROC sweep against direct runs, the model's thresholds from one pass, and the report.
#include <gtest/gtest.h>

#include <filesystem>

#include <fmt/format.h>

#include "premamba/checkpoint.hpp"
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

CalibrationOptions calibration(std::vector<std::string> sets, double min_sr,
                               RuleChoice choice = RuleChoice::Fixed) {
  CalibrationOptions co;
  co.sets = std::move(sets);
  co.min_sr = min_sr;
  co.choice = choice;
  return co;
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

// Both rules from one pass: the adaptive rows keep at least the fixed rows' background, equal
// them at a threshold of the cap (0.9) and differ where windows hold more rain probability.
TEST(Evaluation, TheAdaptiveRuleIsScoredFromTheSamePass) {
  EvalOptions o = sample_options({"model"});
  o.model = premamba::testing::source_dir() + "/models/premamba_sim.pth";
  o.limit = 2;
  o.thresholds = {0.05, 0.9};
  const std::vector<MethodResult> rows =
      Evaluation(o).score_model({ThresholdRule::Fixed, ThresholdRule::Adaptive});
  ASSERT_EQ(rows.size(), 4u);
  EXPECT_EQ(rows[0].method, "model@0.05");
  EXPECT_EQ(rows[2].method, "model@0.05 adaptive");
  EXPECT_EQ(rows[2].threshold_rule, ThresholdRule::Adaptive);
  EXPECT_EQ(rows[3].threshold, 0.9);
  const Scores f05 = rows[0].all.result(), a05 = rows[2].all.result();
  EXPECT_GT(a05.pooled.sr, f05.pooled.sr);  // the toy street's windows average above 5 %
  EXPECT_EQ(rows[3].all.result().total.bg_removed, rows[1].all.result().total.bg_removed);
  EXPECT_EQ(rows[3].all.result().total.rain_removed, rows[1].all.result().total.rain_removed);
  // The options' rule, alone: rows named as with the fixed one.
  o.threshold_rule = ThresholdRule::Adaptive;
  const std::vector<MethodResult> alone = Evaluation(o).score_model();
  ASSERT_EQ(alone.size(), 2u);
  EXPECT_EQ(alone[0].method, "model@0.05");
  EXPECT_EQ(alone[0].all.result().total.bg_removed, a05.total.bg_removed);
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

TEST(Evaluation, TheCalibrationRuleKeepsTheFloorAndPrefersTheHigherThresholdOnATie) {
  auto row = [](double t, double sr, double da) {
    ThresholdScores r;
    r.threshold = t;
    r.mean = Score{sr, 2 * da - sr, da};
    return r;
  };
  const std::vector<ThresholdScores> rows = {row(0.2, 0.90, 0.86), row(0.3, 0.95, 0.84),
                                             row(0.4, 0.97, 0.84), row(0.5, 0.99, 0.80)};
  EXPECT_EQ(choose_threshold(rows, 0.0), std::optional<size_t>(0));   // the best DA
  EXPECT_EQ(choose_threshold(rows, 0.95), std::optional<size_t>(2));  // a tie: the higher one
  EXPECT_EQ(choose_threshold(rows, 0.98), std::optional<size_t>(3));
  EXPECT_EQ(choose_threshold(rows, 0.995), std::nullopt);
  EXPECT_EQ(choose_threshold({}, 0.0), std::nullopt);
  // A dry recording's floor rules out the thresholds that remove too much of a rain-free scene.
  std::vector<ThresholdScores> dry = rows;
  for (size_t i = 0; i < dry.size(); ++i) dry[i].dry_sr = {0.99, 0.95 + 0.01 * double(i)};
  EXPECT_EQ(choose_threshold(dry, 0.0, 0.0), std::optional<size_t>(0));
  EXPECT_EQ(choose_threshold(dry, 0.0, 0.97), std::optional<size_t>(2));  // 0.2 and 0.3 fail
  EXPECT_EQ(choose_threshold(dry, 0.0, 0.98), std::optional<size_t>(3));
  EXPECT_EQ(choose_threshold(dry, 0.0, 0.999), std::nullopt);  // the first recording's 0.99
  EXPECT_EQ(calibration_thresholds().size(), 19u);
  EXPECT_DOUBLE_EQ(calibration_thresholds().front(), 0.05);
  EXPECT_DOUBLE_EQ(calibration_thresholds().back(), 0.95);
}

// Each set is one pass of the model at every threshold; the mean counts each set once.
TEST(Evaluation, CalibrationAveragesTheSetsScoredByTheModelPass) {
  EvalOptions o = sample_options({});
  o.model = premamba::testing::source_dir() + "/models/premamba_sim.pth";
  o.limit = 2;
  o.thresholds = {0.3, 0.7};
  // The rows of a calibration are the fixed rule's; score the model the same way (the shipped
  // model carries its own, adaptive, rule).
  o.threshold_rule = ThresholdRule::Fixed;
  const std::string street = o.data;
  const Calibration c = calibrate_threshold(o, calibration({street, street}, 0.0));
  ASSERT_EQ(c.rows.size(), 2u);
  o.data = street;
  o.methods = {"model"};
  const std::vector<MethodResult> direct = Evaluation(o).score_model();
  for (size_t i = 0; i < 2; ++i) {
    ASSERT_EQ(c.rows[i].per_set.size(), 2u);
    const Score d = direct[i].all.result().mean;
    EXPECT_DOUBLE_EQ(c.rows[i].per_set[0].da, d.da);
    EXPECT_DOUBLE_EQ(c.rows[i].per_set[1].da, d.da);  // the same set again, the same seed
    EXPECT_DOUBLE_EQ(c.rows[i].mean.sr, d.sr);
  }
  EXPECT_LT(c.rows[0].mean.sr, c.rows[1].mean.sr);  // 0.3 removes more background than 0.7
  ASSERT_TRUE(c.chosen);
  EXPECT_EQ(*c.chosen, choose_threshold(c.rows, 0.0).value());
  const std::string table = calibration_table(c);
  EXPECT_NE(table.find("| **" + fmt::format("{}", c.rows[*c.chosen].threshold) + "** |"),
            std::string::npos)
      << table;
  EXPECT_THROW(calibrate_threshold(o, calibration({}, 0.9)), std::invalid_argument);
  EXPECT_THROW(calibrate_threshold(o, calibration({street}, 1.5)), std::invalid_argument);
  // Auto: the fixed rule's threshold, and the adaptive rule from the same pass where it scores
  // higher there; it only raises cuts, so its SR is never lower.
  const Calibration both = calibrate_threshold(o, calibration({street}, 0.0, RuleChoice::Auto));
  ASSERT_EQ(both.adaptive_rows.size(), 2u);
  ASSERT_TRUE(both.chosen);
  EXPECT_EQ(*both.chosen, choose_threshold(both.rows, 0.0).value());
  EXPECT_DOUBLE_EQ(both.rows[0].mean.da, c.rows[0].per_set[0].da);
  for (size_t i = 0; i < 2; ++i) EXPECT_GE(both.adaptive_rows[i].mean.sr, both.rows[i].mean.sr);
  const bool adaptive_wins =
      both.adaptive_rows[*both.chosen].mean.da > both.rows[*both.chosen].mean.da;
  EXPECT_EQ(both.rule, adaptive_wins ? ThresholdRule::Adaptive : ThresholdRule::Fixed);
  EXPECT_EQ(&both.chosen_scores(),
            adaptive_wins ? &both.adaptive_rows[*both.chosen] : &both.rows[*both.chosen]);
  EXPECT_NE(calibration_table(both).find("adaptive: mean SR / NR / DA"), std::string::npos);
  EXPECT_EQ(calibration_record(both)->at("threshold_rule")->as_str(), to_string(both.rule));
  EXPECT_EQ(calibrate_threshold(o, calibration({street}, 0.0, RuleChoice::Adaptive)).rule,
            ThresholdRule::Adaptive);
  EXPECT_THROW(parse_rule_choice("best"), std::invalid_argument);
  // No thresholds given: the model's calibrated one (0.5 when it has none) is what eval scores.
  o.thresholds.clear();
  const std::vector<MethodResult> plain = Evaluation(o).score_model();
  ASSERT_EQ(plain.size(), 1u);
  EXPECT_EQ(plain[0].threshold, load_checkpoint(o.model).threshold.value_or(0.5));
  EXPECT_EQ(plain[0].method, "model");
}

// A recording without rain scored as all background (--dry): its confusion is what the same
// events labelled background give, only SR means anything, and a calibration keeps its floor.
TEST(Evaluation, DryRecordingsAreAllBackgroundAndBoundTheCalibration) {
  const std::string raw = premamba::testing::source_dir() + "/samples/rainy_street.raw";
  premamba::testing::TempDir dir;
  EventBuffer ev = read_events(raw);
  ASSERT_FALSE(ev.has_labels());
  ev.label.assign(ev.size(), 0);
  const std::string labelled_bg = dir.file("background.npz");
  write_events(labelled_bg, ev);
  EvalOptions o = sample_options({"model"});
  o.model = premamba::testing::source_dir() + "/models/premamba_sim.pth";
  o.limit = 2;
  o.thresholds = {0.3, 0.7};
  o.threshold_rule = ThresholdRule::Fixed;  // as the calibration's rows below
  const std::string labelled = o.data;
  o.data = raw;
  o.dry = true;
  const std::vector<MethodResult> dry = Evaluation(o).score_model();
  o.data = labelled_bg;
  o.dry = false;
  const std::vector<MethodResult> as_bg = Evaluation(o).score_model();
  ASSERT_EQ(dry.size(), 2u);
  for (size_t i = 0; i < 2; ++i) {
    const Confusion a = dry[i].all.result().total, b = as_bg[i].all.result().total;
    EXPECT_EQ(a.rain_kept + a.rain_removed, 0u);
    EXPECT_EQ(a.bg_kept + a.bg_removed, dry[i].events);
    EXPECT_EQ(a.bg_kept, b.bg_kept);
    EXPECT_EQ(a.bg_removed, b.bg_removed);
  }
  const double sr03 = dry[0].all.result().pooled.sr, sr07 = dry[1].all.result().pooled.sr;
  EXPECT_LT(sr03, sr07);  // the rain of this recording, called background, goes at 0.3
  // A dataset is labelled, and a recording labelled with rain is not dry.
  o.dry = true;
  o.data = labelled;
  try {
    Evaluation e(o);
    FAIL() << "a recording with rain labels was scored as dry";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("labelled rain"), std::string::npos) << e.what();
  }
  o.data = dir.path().string();
  EXPECT_THROW(Evaluation{o}, std::invalid_argument);
  // Calibration: each row carries the dry recording's SR, and the floor binds the choice.
  o.dry = false;
  CalibrationOptions co = calibration({labelled}, 0.0);
  co.dry = {raw};
  co.dry_min_sr = sr07;
  const Calibration c = calibrate_threshold(o, co);
  ASSERT_EQ(c.rows.size(), 2u);
  EXPECT_DOUBLE_EQ(c.rows[0].dry_sr.at(0), sr03);
  EXPECT_DOUBLE_EQ(c.rows[1].dry_sr.at(0), sr07);
  EXPECT_EQ(c.chosen, std::optional<size_t>(1));  // 0.3 keeps less of the dry scene
  EXPECT_EQ(c.chosen, choose_threshold(c.rows, 0.0, sr07));
  EXPECT_NE(calibration_table(c).find(raw + " (dry) SR"), std::string::npos);
  EXPECT_NE(calibration_table(c).find(fmt::format("{:.4f} (below the floor)", sr03)),
            std::string::npos);
  const auto rec = calibration_record(c);
  EXPECT_EQ(rec->at("dry")->items.at(0)->as_str(), raw);
  EXPECT_DOUBLE_EQ(rec->at("dry_min_sr")->as_float(), sr07);
  co.dry_min_sr = 1.5;
  EXPECT_THROW(calibrate_threshold(o, co), std::invalid_argument);
}
