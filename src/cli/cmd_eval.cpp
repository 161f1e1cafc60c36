// premamba eval DATA: SR / NR / DA of the model and of the classic filters on a labelled
// EventRain-27K dataset (or a labelled recording), per rain intensity, as the paper's Table 1,
// with the efficiency table (Table 2) measured in the same run. The driver is the library's
// (premamba/evaluation.hpp); this file parses the flags and prints.
#include <fmt/format.h>

#include "cli/app.hpp"
#include "cli/model_flags.hpp"
#include "premamba/derainer.hpp"
#include "premamba/evaluation.hpp"

namespace premamba::cli {

namespace {

struct EvalFlags {
  EvalDataFlags data_flags{"test"};
  std::string data, methods = "all", model, out,
                    thresholds,  // empty: the model's calibrated threshold, else 0.5
      threshold_rule;            // empty: the model's
  bool quiet = false, no_roc = false, dry = false;
};

}  // namespace

void register_eval(CLI::App& app, Command& run) {
  auto* cmd = app.add_subcommand("eval", handed_over_summary("eval"));
  auto f = std::make_shared<EvalFlags>();
  cmd->add_option("DATA", f->data,
                  "EventRain-27K root (synthetic or EVK4 layout), or a labelled "
                  "recording")
      ->required();
  cmd->add_option("--methods", f->methods,
                  "comma-separated: model, filters (every filter), a filter name, or all")
      ->capture_default_str();
  cmd->add_option("--model,-m", f->model, "checkpoint for the method 'model'");
  auto* threshold_opt = cmd->add_option(
      "--threshold", f->thresholds,
      "model: rain when the rain probability exceeds this; a comma-separated list "
      "scores each from one pass (rows model@T, and the model's ROC curve); default: "
      "the model's calibrated threshold (premamba calibrate), else 0.5");
  add_threshold_rule_option(*cmd, f->threshold_rule);
  cmd->add_option("--out", f->out, "folder for table.md, results.csv and results.json");
  f->data_flags.add_to(*cmd,
                       "score at most N windows per group, evenly spaced (the filters still see "
                       "every window before them)");
  cmd->add_flag("--dry", f->dry,
                "DATA is a recording without rain: every event is background (only SR, the "
                "share kept, means anything)");
  cmd->add_flag("--no-roc", f->no_roc, "skip the filters' parameter sweeps (roc.png)");
  cmd->add_flag("-q,--quiet", f->quiet, "no progress line");
  cmd->callback([f, threshold_opt, &run] {
    const bool threshold_given = threshold_opt->count() > 0;
    run = [f, threshold_given] {
      EvalOptions o;
      if (threshold_given) o.thresholds = parse_numbers(f->thresholds);
      o.threshold_rule = threshold_rule_flag(f->threshold_rule);
      o.dry = f->dry;
      o.model = f->model;
      if (o.model.empty()) {
        try {
          o.model = default_model_path();
        } catch (const std::invalid_argument&) {
        }
      }
      o.methods = parse_eval_methods(f->methods, o.model);
      o.data = f->data;
      f->data_flags.fill(o);
      o.roc = !f->no_roc;
      const Evaluation evaluation(o);
      Progress prog("evaluating", stderr_is_terminal() && !f->quiet);
      uint64_t seen = 0;
      const EvalReport rep = evaluation.run([&](uint64_t n) { prog.update(seen = n, -1); });
      prog.done(seen);
      fmt::print("{}\n{}", eval_table_scores(rep), eval_table_efficiency(rep));
      if (!f->out.empty()) write_eval_report(rep, f->out);
      return 0;
    };
  });
}

}  // namespace premamba::cli
