// Threshold calibration (evaluation.hpp): the model scored at many thresholds on validation sets,
// each from one pass, and the threshold of the best mean DA that keeps a share of the background.
#include <fmt/format.h>

#include <algorithm>
#include <cassert>
#include <cmath>
#include <stdexcept>

#include "premamba/error.hpp"
#include "premamba/evaluation.hpp"

namespace premamba {

std::vector<double> calibration_thresholds() {
  std::vector<double> t;
  for (int k = 1; k <= 19; ++k) t.push_back(double(5 * k) / 100);  // 0.15, not 0.15000000000000002
  return t;
}

std::optional<size_t> choose_threshold(const std::vector<ThresholdScores>& rows, double min_sr,
                                       double dry_min_sr) {
  std::optional<size_t> best;
  for (size_t i = 0; i < rows.size(); ++i) {
    const ThresholdScores& r = rows[i];
    if (!(r.mean.sr >= min_sr)) continue;
    if (std::any_of(r.dry_sr.begin(), r.dry_sr.end(),
                    [&](double sr) { return !(sr >= dry_min_sr); }))
      continue;
    if (!best) {
      best = i;
      continue;
    }
    const ThresholdScores& b = rows[*best];
    if (r.mean.da > b.mean.da || (r.mean.da == b.mean.da && r.threshold > b.threshold)) best = i;
  }
  return best;
}

RuleChoice parse_rule_choice(const std::string& name) {
  if (name == "fixed") return RuleChoice::Fixed;
  if (name == "adaptive") return RuleChoice::Adaptive;
  if (name == "auto") return RuleChoice::Auto;
  throw OptionError("rule", "'" + name + "' (expected fixed, adaptive or auto)");
}

const ThresholdScores& Calibration::chosen_scores() const {
  assert(chosen);
  return rule == ThresholdRule::Adaptive && choice == RuleChoice::Auto ? adaptive_rows[*chosen]
                                                                       : rows[*chosen];
}

Calibration calibrate_threshold(const EvalOptions& base, const CalibrationOptions& co,
                                const EvalProgress& progress) {
  if (co.sets.empty()) throw std::invalid_argument("calibrate: no data sets");
  for (const double floor : {co.min_sr, co.dry_min_sr})
    if (!(floor >= 0 && floor <= 1))
      throw std::invalid_argument(fmt::format("min SR {} is not a share in [0, 1]", floor));
  Calibration c;
  c.sets = co.sets;
  c.dry = co.dry;
  c.min_sr = co.min_sr;
  c.dry_min_sr = co.dry_min_sr;
  c.choice = co.choice;
  const std::vector<ThresholdRule> rules =
      co.choice == RuleChoice::Fixed ? std::vector<ThresholdRule>{ThresholdRule::Fixed}
      : co.choice == RuleChoice::Adaptive
          ? std::vector<ThresholdRule>{ThresholdRule::Adaptive}
          : std::vector<ThresholdRule>{ThresholdRule::Fixed, ThresholdRule::Adaptive};
  EvalOptions o = base;
  o.methods = {"model"};
  o.roc = false;
  if (o.thresholds.empty()) o.thresholds = calibration_thresholds();
  const size_t nt = o.thresholds.size();
  c.rows.resize(nt);
  if (co.choice == RuleChoice::Auto) c.adaptive_rows.resize(nt);
  uint64_t before = 0;
  // One pass per set: labelled ones give per-sample scores, dry ones the share of events kept.
  const auto score = [&](const std::string& set, bool dry) {
    o.data = set;
    o.dry = dry;
    const Evaluation ev(o);
    const std::vector<MethodResult> rows =  // [rule, threshold]
        ev.score_model(rules, [&](uint64_t n) { progress ? progress(before + n) : void(); });
    for (size_t i = 0; i < rows.size(); ++i) {
      ThresholdScores& to = i < nt ? c.rows[i] : c.adaptive_rows[i - nt];
      to.threshold = rows[i].threshold;
      const Scores s = rows[i].all.result();
      if (dry)
        to.dry_sr.push_back(s.pooled.sr);
      else
        to.per_set.push_back(s.mean);
    }
    before += rows.empty() ? 0 : rows[0].events;
  };
  for (const std::string& set : co.sets) score(set, false);
  for (const std::string& rec : co.dry) score(rec, true);
  for (ThresholdScores& r : c.rows) r.mean = mean_score(r.per_set);
  for (ThresholdScores& r : c.adaptive_rows) r.mean = mean_score(r.per_set);
  c.chosen = choose_threshold(c.rows, co.min_sr, co.dry_min_sr);
  if (co.choice == RuleChoice::Adaptive) c.rule = ThresholdRule::Adaptive;
  // The adaptive rule only raises cuts: its SR, dry ones included, is never below the fixed one.
  if (co.choice == RuleChoice::Auto && c.chosen &&
      c.adaptive_rows[*c.chosen].mean.da > c.rows[*c.chosen].mean.da)
    c.rule = ThresholdRule::Adaptive;
  return c;
}

std::string calibration_table(const Calibration& c) {
  const bool both = c.choice == RuleChoice::Auto;
  std::string head = "| threshold |", rule = "|---|";
  for (const std::string& s : c.sets) head += " " + s + " SR / NR / DA |", rule += "---|";
  head += " mean SR / NR / DA |", rule += "---|";
  for (const std::string& d : c.dry) head += " " + d + " (dry) SR |", rule += "---|";
  if (both) head += " adaptive: mean SR / NR / DA |", rule += "---|";
  std::string out = head + "\n" + rule + "\n";
  for (size_t i = 0; i < c.rows.size(); ++i) {
    const ThresholdScores& r = c.rows[i];
    const bool chosen = c.chosen && *c.chosen == i;
    out += fmt::format("| {}{}{} |", chosen ? "**" : "", r.threshold, chosen ? "**" : "");
    for (const Score& s : r.per_set)
      out += fmt::format(" {:.3f} / {:.3f} / {:.3f} |", s.sr, s.nr, s.da);
    out += fmt::format(" {:.3f} / {:.3f} / {:.3f}{} |", r.mean.sr, r.mean.nr, r.mean.da,
                       r.mean.sr >= c.min_sr ? "" : " (SR below the floor)");
    for (const double sr : r.dry_sr)
      out += fmt::format(" {:.4f}{} |", sr, sr >= c.dry_min_sr ? "" : " (below the floor)");
    if (both) {
      const Score& a = c.adaptive_rows[i].mean;
      const bool marked = chosen && c.rule == ThresholdRule::Adaptive;
      out += fmt::format(" {}{:.3f} / {:.3f} / {:.3f}{} |", marked ? "**" : "", a.sr, a.nr, a.da,
                         marked ? "**" : "");
    }
    out += "\n";
  }
  return out;
}

pickle::ValuePtr calibration_record(const Calibration& c) {
  using namespace pickle;
  const auto scores = [](const std::vector<ThresholdScores>& rows) {
    auto out = list();
    for (const ThresholdScores& r : rows) {
      auto row = dict();
      row->set("threshold", real(r.threshold));
      row->set("SR", real(r.mean.sr));
      row->set("NR", real(r.mean.nr));
      row->set("DA", real(r.mean.da));
      if (!r.dry_sr.empty()) {
        auto dry = list();
        for (const double sr : r.dry_sr) dry->push_back(real(sr));
        row->set("dry_SR", dry);
      }
      out->push_back(row);
    }
    return out;
  };
  auto rec = dict();
  auto sets = list();
  for (const std::string& s : c.sets) sets->push_back(str(s));
  rec->set("sets", sets);
  rec->set("rule", str(std::string("highest mean DA (per-sample means, each set once) with mean "
                                   "SR >= min_sr") +
                       (c.dry.empty() ? "" : " and each dry recording's SR >= dry_min_sr") +
                       (c.choice == RuleChoice::Auto
                            ? "; then the adaptive rule at that threshold if its mean DA is higher"
                            : "")));
  rec->set("threshold_rule", str(to_string(c.rule)));
  rec->set("min_sr", real(c.min_sr));
  if (!c.dry.empty()) {
    auto dry = list();
    for (const std::string& d : c.dry) dry->push_back(str(d));
    rec->set("dry", dry);
    rec->set("dry_min_sr", real(c.dry_min_sr));
  }
  rec->set("scores", scores(c.rows));
  if (c.choice == RuleChoice::Auto) rec->set("adaptive_scores", scores(c.adaptive_rows));
  return rec;
}

}  // namespace premamba
