// The evaluation report (evaluation.hpp): the paper's two tables in markdown, results as CSV and
// JSON, DA per intensity and the ROC curves as pictures.
#include <fmt/format.h>

#include <algorithm>
#include <filesystem>
#include <nlohmann/json.hpp>

#include "premamba/atomic_file.hpp"
#include "premamba/evaluation.hpp"
#include "premamba/viz.hpp"

namespace premamba {

namespace fs = std::filesystem;

namespace {

Scores group_scores(const MethodResult& r, const std::string& group) {
  const auto it = r.by_group.find(group);
  return it == r.by_group.end() ? Scores{} : it->second.result();
}

/// The curve's points sorted along x, so that it is drawn left to right.
PlotSeries sorted_by_x(const RocCurve& c, Rgb colour, bool line) {
  std::vector<size_t> order(c.values.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::sort(order.begin(), order.end(),
            [&](size_t a, size_t b) { return c.removed_bg[a] < c.removed_bg[b]; });
  PlotSeries s{c.method, colour, {}, {}, line};
  for (size_t i : order) s.x.push_back(c.removed_bg[i]), s.y.push_back(c.removed_rain[i]);
  return s;
}

void put(const fs::path& dir, const std::string& name, const std::string& text) {
  write_file_atomically((dir / name).string(), text);
}

}  // namespace

std::string eval_table_scores(const EvalReport& rep) {
  // Per group SR / NR / DA (the official per-sample means), and all groups. Dry data has no
  // rain: SR (per-sample mean) and the share of all events kept (pooled SR).
  const std::string cols = rep.dry ? " SR / kept |" : " SR / NR / DA |";
  const auto cell = [&](const Scores& s) {
    return rep.dry ? fmt::format(" {:.3f} / {:.4f} |", s.mean.sr, s.pooled.sr)
                   : fmt::format(" {:.3f} / {:.3f} / {:.3f} |", s.mean.sr, s.mean.nr, s.mean.da);
  };
  std::string t = "| method |", sep = "|---|";
  for (const auto& g : rep.groups) t += " " + g + cols, sep += "---|";
  t += " all" + cols + "\n" + sep + "---|\n";
  for (const auto& r : rep.results) {
    t += "| " + r.method + " |";
    for (const auto& g : rep.groups) t += cell(group_scores(r, g));
    t += cell(r.all.result()) + "\n";
  }
  return t;
}

std::string eval_table_efficiency(const EvalReport& rep) {
  // Per 100K processed events (what the paper's Table 2 times: "processing 100K events").
  double slowest = 0;
  for (const auto& r : rep.results)
    if (r.processed) slowest = std::max(slowest, r.seconds / double(r.processed));
  std::string t =
      "| method | parameters | GFLOPs / 100K events | time / 100K events (s) | relative speed "
      "|\n|---|---|---|---|---|\n";
  for (const auto& r : rep.results) {
    const double per = r.processed ? r.seconds / double(r.processed) : 0;
    t += fmt::format(
        "| {} | {} | {} | {:.4f} | {:.1f}x |\n", r.method,
        r.model ? fmt::format("{:.2f} K", double(r.parameters) / 1e3) : std::string("0"),
        r.model && r.processed ? fmt::format("{:.2f}", r.flops / double(r.processed) * 1e5 / 1e9)
                               : std::string("-"),
        per * 1e5, per > 0 ? slowest / per : 0.0);
  }
  return t;
}

std::string eval_results_csv(const EvalReport& rep) {
  std::string csv =
      "method,group,samples,SR,NR,DA,pooled_SR,pooled_NR,pooled_DA,precision,F1,events\n";
  auto row = [&](const MethodResult& r, const std::string& g, const Scores& s) {
    csv += fmt::format("{},{},{},{:.6f},{:.6f},{:.6f},{:.6f},{:.6f},{:.6f},{:.6f},{:.6f},{}\n",
                       r.method, g, s.samples, s.mean.sr, s.mean.nr, s.mean.da, s.pooled.sr,
                       s.pooled.nr, s.pooled.da, s.precision, s.f1, s.total.events());
  };
  for (const auto& r : rep.results) {
    for (const auto& [g, acc] : r.by_group) row(r, g, acc.result());
    row(r, "all", r.all.result());
  }
  return csv;
}

std::string eval_results_json(const EvalReport& rep) {
  nlohmann::json js;
  js["dry"] = rep.dry;
  for (const auto& r : rep.results) {
    nlohmann::json jm = {{"method", r.method}, {"title", r.title},           {"seconds", r.seconds},
                         {"events", r.events}, {"parameters", r.parameters}, {"flops", r.flops}};
    if (r.model) {
      jm["threshold"] = r.threshold;
      jm["threshold_rule"] = to_string(r.threshold_rule);
    }
    auto add = [&](const std::string& g, const Scores& s) {
      jm["groups"][g] = {
          {"samples", s.samples},      {"SR", s.mean.sr},          {"NR", s.mean.nr},
          {"DA", s.mean.da},           {"pooled_SR", s.pooled.sr}, {"pooled_NR", s.pooled.nr},
          {"pooled_DA", s.pooled.da},  {"precision", s.precision}, {"F1", s.f1},
          {"events", s.total.events()}};
    };
    for (const auto& [g, acc] : r.by_group) add(g, acc.result());
    add("all", r.all.result());
    js["methods"].push_back(jm);
  }
  return js.dump(2) + "\n";
}

void write_eval_report(const EvalReport& rep, const std::string& out_dir) {
  const fs::path dir(out_dir);
  fs::create_directories(dir);
  put(dir, "table.md", eval_table_scores(rep) + "\n" + eval_table_efficiency(rep));
  put(dir, "results.csv", eval_results_csv(rep));
  put(dir, "results.json", eval_results_json(rep));
  // DA per intensity (bars).
  std::vector<std::string> names;
  for (const auto& r : rep.results) names.push_back(r.method);
  std::vector<BarGroup> bars;
  for (const auto& g : rep.groups) {
    BarGroup b{g, {}};
    for (const auto& r : rep.results) {
      const Scores s = group_scores(r, g);
      b.values.push_back(rep.dry ? s.pooled.sr : s.mean.da);
    }
    bars.push_back(b);
  }
  PlotOptions po;
  po.title = rep.dry ? "share of a rain-free recording kept" : "DA per rain intensity";
  po.ylabel = rep.dry ? "kept" : "DA";
  write_png((dir / "da_by_intensity.png").string(), bar_chart(names, bars, po));
  if (rep.roc.empty()) return;
  // The ROC curves: the model's thresholds (colour 0), each filter's sweep.
  std::vector<PlotSeries> roc;
  nlohmann::json jroc;
  size_t colour = 1;
  for (const RocCurve& c : rep.roc) {
    const bool model = c.method == "model";
    roc.push_back(
        sorted_by_x(c, series_colour(model ? 0 : colour++), !model || c.values.size() > 1));
    for (size_t i = 0; i < c.values.size(); ++i)
      jroc[c.method].push_back({{c.param, c.values[i]},
                                {"removed_background", c.removed_bg[i]},
                                {"removed_rain", c.removed_rain[i]}});
  }
  PlotOptions ro;
  ro.title = "ROC: rain removed vs background removed";
  ro.xlabel = "background removed (1 - SR)";
  ro.ylabel = "rain removed (NR)";
  write_png((dir / "roc.png").string(), line_plot(roc, ro));
  put(dir, "roc.json", jroc.dump(2) + "\n");
}

}  // namespace premamba
