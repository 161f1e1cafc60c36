// The evaluation driver (what `premamba eval` runs): the model and the classic filters scored
// on labelled data, per group (rain intensity), as the paper's Table 1, with the efficiency
// table (Table 2) measured in the same run, the filters' ROC sweeps and the model's threshold
// curve. The data is an EventRain-27K root (every sample as the official test loader builds it)
// or one labelled recording (cut into windows; the model's samples are the official sliding
// ones, each window the current one of its own sample).
#pragma once
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "premamba/filters.hpp"
#include "premamba/io.hpp"
#include "premamba/metrics.hpp"
#include "premamba/pickle_value.hpp"
#include "premamba/threshold.hpp"

namespace premamba {

struct EvalOptions {
  std::string data;            // EventRain-27K root (synthetic or EVK4 layout) or a recording
  std::string split = "test";  // dataset: train, val, test, all, or groups ("5mm,50mm")
  ReadOptions read;            // recording input
  int64_t window_us = 100000;  // recording input: window length
  int windows = 5;             // windows per model sample
  /// Score at most this many windows per group, evenly spaced (0: all). The filters still see
  /// every window before a scored one (they are streaming).
  int limit = 0;
  uint64_t seed = 0;  // the model's voxel picks and order permutations
  /// "model" and filter names, in table order (parse_eval_methods).
  std::vector<std::string> methods;
  std::string model;  // the checkpoint of "model"
  /// Model: rain when the rain probability exceeds T, each T scored from one pass (0.5 is the
  /// official argmax of the summed softmax). Rows "model" (one threshold) or "model@T". Empty:
  /// the model's calibrated threshold (Checkpoint::threshold), else 0.5, as derain uses it.
  std::vector<double> thresholds;
  /// How each threshold applies to a window (threshold.hpp); none: the model's calibrated rule.
  std::optional<ThresholdRule> threshold_rule;
  bool roc = true;  // sweep each filter's parameter (MethodInfo::sweep) for the ROC curves
  /// A recording without rain: without labels every event is background, so only SR means
  /// anything (the dry-scene check of issue 12). A recording labelled with rain is refused.
  bool dry = false;
};

/// "model,stcf", "filters" (every filter), "all" (the model, when a checkpoint is known, and
/// every filter). Throws std::invalid_argument for an unknown name, and for "model" named
/// without a checkpoint (`model_path` empty).
std::vector<std::string> parse_eval_methods(const std::string& list, const std::string& model_path);

/// One row of the tables.
struct MethodResult {
  std::string method, title;
  bool model = false;    // the network (one result per threshold), else a filter
  double threshold = 0;  // model: rain when the rain probability exceeds this
  ThresholdRule threshold_rule = ThresholdRule::Fixed;  // model: how the threshold applies
  std::map<std::string, ScoreAccumulator> by_group;
  ScoreAccumulator all;
  double seconds = 0;      // the method's own compute time on the scored windows
  uint64_t events = 0;     // scored events (the current windows)
  uint64_t processed = 0;  // events the method processed: the model sees every window of a
                           // sample (n times each event in the official evaluation)
  int64_t parameters = 0;
  double flops = 0;  // measured (model only)
};

/// A curve of pooled operating points: a filter's parameter sweep or the model's thresholds.
struct RocCurve {
  std::string method;
  std::string param;                 // "threshold" for the model, else MethodInfo::sweep.param
  std::vector<double> values;        // the parameter at each point
  std::vector<double> removed_bg;    // 1 - pooled SR
  std::vector<double> removed_rain;  // pooled NR
};

struct EvalReport {
  std::vector<std::string> groups;  // in data order
  std::vector<MethodResult> results;
  std::vector<RocCurve> roc;  // the model's (when scored) first, then each filter's
  bool dry = false;  // EvalOptions::dry: no rain, so the tables show SR and the share kept only
};

/// Progress: events scored so far.
using EvalProgress = std::function<void(uint64_t)>;

/// The data opened once; methods scored on it. Throws std::invalid_argument (no windows, a
/// recording without labels, a bad split) and what the readers throw.
class Evaluation {
 public:
  explicit Evaluation(EvalOptions opt);
  ~Evaluation();
  Evaluation(const Evaluation&) = delete;
  Evaluation& operator=(const Evaluation&) = delete;

  const EvalOptions& options() const { return opt_; }
  std::vector<std::string> groups() const;

  /// A filter over every group, windows in stream order (a fresh filter per group).
  MethodResult score_filter(const std::string& method, const filters::FilterOptions& fo,
                            const EvalProgress& progress = {}) const;
  /// The model at every threshold of the options, from one pass: one result per threshold.
  std::vector<MethodResult> score_model(const EvalProgress& progress = {}) const;
  /// The same pass scored under each rule (empty: the options' rule, else the model's): rows
  /// rule-major, thresholds in the options' order; with several rules the adaptive rows are
  /// named "model@T adaptive".
  std::vector<MethodResult> score_model(const std::vector<ThresholdRule>& rules,
                                        const EvalProgress& progress = {}) const;
  /// Every method of the options, in order, and the ROC curves when asked for.
  EvalReport run(const EvalProgress& progress = {}) const;

 private:
  struct Data;
  EvalOptions opt_;
  std::unique_ptr<Data> data_;
};

/// One threshold of a calibration: the model's official scores (per-sample means) on each data
/// set, and their mean over the sets (each set counts once, whatever its size); and the share of
/// each dry recording's events it keeps (pooled SR).
struct ThresholdScores {
  double threshold = 0;
  std::vector<Score> per_set;
  Score mean;
  std::vector<double> dry_sr;  // [dry recording]
};

/// Which threshold rules a calibration may choose.
enum class RuleChoice {
  Fixed,     // the fixed rule only (rows)
  Adaptive,  // the adaptive rule only (rows): the threshold is its floor
  /// Both from one pass: the fixed rule's threshold, then the adaptive rule at that threshold
  /// when its mean DA there is higher (its SR is not lower: the rule only raises thresholds).
  Auto,
};
RuleChoice parse_rule_choice(const std::string& name);  // fixed | adaptive | auto

/// What a calibration scores and the constraints of its choice.
struct CalibrationOptions {
  std::vector<std::string> sets;  // labelled validation data (EvalOptions::data), in order
  double min_sr = 0.95;           // the mean SR over `sets` a threshold must keep
  /// Recordings without rain (EvalOptions::dry): each must keep dry_min_sr of its events. They
  /// let a calibration lower the cut only as far as rain-free scenes allow.
  std::vector<std::string> dry;
  double dry_min_sr = 0.98;
  RuleChoice choice = RuleChoice::Fixed;
};

/// What `premamba calibrate` measures and chooses (calibration.cpp).
struct Calibration {
  std::vector<std::string> sets;      // the data sets, in order
  std::vector<std::string> dry;       // the dry recordings, in order
  std::vector<ThresholdScores> rows;  // in the order of the thresholds (RuleChoice::Adaptive:
                                      // under the adaptive rule, else the fixed one)
  std::vector<ThresholdScores> adaptive_rows;  // RuleChoice::Auto: the adaptive rule's rows
  double min_sr = 0, dry_min_sr = 0;
  RuleChoice choice = RuleChoice::Fixed;
  std::optional<size_t> chosen;               // index into rows; none: no threshold keeps min_sr
  ThresholdRule rule = ThresholdRule::Fixed;  // the rule chosen with it
  /// The chosen threshold's scores under the chosen rule (chosen must be set).
  const ThresholdScores& chosen_scores() const;
};

/// The thresholds a calibration tries when none are given: 0.05, 0.10, ..., 0.95.
std::vector<double> calibration_thresholds();

/// The rule: the highest mean DA among the thresholds whose mean SR >= min_sr and whose SR on
/// every dry recording >= dry_min_sr; a tie goes to the higher threshold (it keeps more
/// background). None when no threshold meets both.
std::optional<size_t> choose_threshold(const std::vector<ThresholdScores>& rows, double min_sr,
                                       double dry_min_sr = 0);

/// Scores base.model on each data set and dry recording (`base.data` is ignored; base.methods
/// too: the model only; base.thresholds empty: calibration_thresholds()), one pass per set, and
/// chooses. Throws std::invalid_argument for no data sets or a floor outside [0, 1], and what
/// Evaluation throws.
Calibration calibrate_threshold(const EvalOptions& base, const CalibrationOptions& co,
                                const EvalProgress& progress = {});

/// The calibration as a markdown table (a row per threshold, the chosen one marked) and as the
/// value stored with the threshold in the checkpoint ("calibration": sets, rule, scores).
std::string calibration_table(const Calibration& c);
pickle::ValuePtr calibration_record(const Calibration& c);

/// The report as text and files (report.cpp).
std::string eval_table_scores(const EvalReport& r);      // Table 1 (markdown)
std::string eval_table_efficiency(const EvalReport& r);  // Table 2 (markdown)
std::string eval_results_csv(const EvalReport& r);
std::string eval_results_json(const EvalReport& r);
/// table.md, results.csv, results.json, da_by_intensity.png, and with curves roc.png and
/// roc.json, each through a temporary file renamed into place.
void write_eval_report(const EvalReport& r, const std::string& out_dir);

}  // namespace premamba
