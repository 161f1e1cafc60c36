// premamba calibrate DATA... --model M --out M2: the rain threshold of a model chosen on
// validation data (the highest mean DA that keeps --min-sr of the background) and written into
// a copy of the checkpoint, which derain, eval and the Python Derainer then use by default.
#include <fmt/format.h>

#include "cli/app.hpp"
#include "cli/model_flags.hpp"
#include "premamba/atomic_file.hpp"
#include "premamba/checkpoint.hpp"
#include "premamba/evaluation.hpp"

namespace premamba::cli {

namespace {

struct CalibrateFlags {
  EvalDataFlags data_flags{"all"};
  std::vector<std::string> data, dry;
  std::string model, out, thresholds, table, rule = "auto";
  double min_sr = 0.95, dry_min_sr = 0.98;
  bool quiet = false;
};

}  // namespace

void register_calibrate(CLI::App& app, Command& run) {
  auto* cmd = app.add_subcommand("calibrate", handed_over_summary("calibrate"));
  auto f = std::make_shared<CalibrateFlags>();
  cmd->add_option("DATA", f->data,
                  "labelled validation data: EventRain-27K roots or labelled recordings (each "
                  "set counts once in the mean); never the data you report on")
      ->required();
  cmd->add_option("--model,-m", f->model, "checkpoint to calibrate (default: the shipped model)");
  cmd->add_option("--out,-o", f->out,
                  "the calibrated checkpoint to write (.pth; without it the table is only "
                  "printed)");
  cmd->add_option("--min-sr", f->min_sr,
                  "the share of background a threshold must keep (mean SR over the sets)")
      ->capture_default_str();
  cmd->add_option("--dry", f->dry,
                  "recordings without rain (every event background): a threshold must keep "
                  "--dry-min-sr of each one's events; never the recordings you report on");
  cmd->add_option("--dry-min-sr", f->dry_min_sr,
                  "the share of each dry recording's events a threshold must keep")
      ->capture_default_str();
  auto* threshold_opt =
      cmd->add_option("--threshold", f->thresholds,
                      "comma-separated thresholds to try (default 0.05, 0.10, ..., 0.95)");
  cmd->add_option("--table", f->table, "also write the table (markdown) to this file");
  cmd->add_option("--rule", f->rule,
                  "threshold rule: fixed; adaptive (per window, the threshold rises to the "
                  "window's mean rain probability, capped at 0.9; the calibrated value is its "
                  "floor); auto: the fixed rule's threshold, then adaptive if that scores a "
                  "higher mean DA at it")
      ->check(CLI::IsMember({"fixed", "adaptive", "auto"}))
      ->capture_default_str();
  f->data_flags.add_to(*cmd, "score at most N windows per group, evenly spaced");
  cmd->add_flag("-q,--quiet", f->quiet, "no progress line");
  cmd->callback([f, threshold_opt, &run] {
    const bool threshold_given = threshold_opt->count() > 0;
    run = [f, threshold_given] {
      for (const auto& [flag, floor] :
           {std::pair{"--min-sr", f->min_sr}, std::pair{"--dry-min-sr", f->dry_min_sr}})
        if (!(floor >= 0 && floor <= 1))
          throw std::invalid_argument(
              fmt::format("{} {} (expected a share in [0, 1])", flag, floor));
      EvalOptions o;
      if (threshold_given) o.thresholds = parse_numbers(f->thresholds);
      o.model = f->model.empty() ? default_model_path() : f->model;
      f->data_flags.fill(o);
      if (!f->out.empty()) refuse_output_over_input(o.model, f->out);
      Progress prog("calibrating", stderr_is_terminal() && !f->quiet);
      uint64_t seen = 0;
      CalibrationOptions co;
      co.sets = f->data;
      co.min_sr = f->min_sr;
      co.dry = f->dry;
      co.dry_min_sr = f->dry_min_sr;
      co.choice = parse_rule_choice(f->rule);
      const Calibration c =
          calibrate_threshold(o, co, [&](uint64_t n) { prog.update(seen = n, -1); });
      prog.done(seen);
      const std::string table = calibration_table(c);
      fmt::print("{}", table);
      if (!f->table.empty()) write_file_atomically(f->table, table);
      if (!c.chosen) {
        double best_sr = 0, at = 0;
        for (const ThresholdScores& r : c.rows)
          if (r.mean.sr > best_sr) best_sr = r.mean.sr, at = r.threshold;
        if (best_sr >= f->min_sr)  // the labelled floor is reachable: a dry recording is not
          throw std::invalid_argument(fmt::format(
              "no threshold keeps a mean SR of {} and {} of each dry recording's events (the "
              "table shows each one's SR): lower --dry-min-sr or try higher thresholds",
              f->min_sr, f->dry_min_sr));
        throw std::invalid_argument(fmt::format(
            "no threshold keeps a mean SR of {} (the highest is {:.4f}, at {}): lower --min-sr "
            "or try higher thresholds",
            f->min_sr, best_sr, at));
      }
      const ThresholdScores& r = c.chosen_scores();
      fmt::print(
          "chosen threshold {} ({} rule): mean SR {:.4f}, NR {:.4f}, DA {:.4f} (min SR {})\n",
          r.threshold, to_string(c.rule), r.mean.sr, r.mean.nr, r.mean.da, f->min_sr);
      for (size_t i = 0; i < c.dry.size(); ++i)
        fmt::print("  dry {}: SR {:.4f} (min {})\n", c.dry[i], r.dry_sr[i], f->dry_min_sr);
      if (!f->out.empty()) {
        write_calibrated_checkpoint(o.model, f->out, r.threshold, calibration_record(c), c.rule);
        fmt::print("-> {}\n", f->out);
      }
      return 0;
    };
  });
}

}  // namespace premamba::cli
