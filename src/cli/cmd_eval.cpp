// premamba eval DATA: SR / NR / DA of the model and of the classic filters on a labelled
// EventRain-27K dataset (or a labelled recording), per rain intensity, as the paper's Table 1,
// with the efficiency table (Table 2) measured in the same run.
#include <fmt/format.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <random>

#include "cli/common.hpp"
#include "premamba/derain.hpp"
#include "premamba/derainer.hpp"
#include "premamba/eval.hpp"
#include "premamba/eventrain.hpp"
#include "premamba/filters.hpp"
#include "premamba/flops.hpp"
#include "premamba/viz.hpp"

namespace premamba::cli {

namespace fs = std::filesystem;

namespace {

struct EvalFlags {
  InputFlags in;
  std::string data, split = "test", methods = "all", model, out, window = "100ms",
                    thresholds = "0.5";
  int windows = 5, limit = 0;
  uint64_t seed = 0;
  bool quiet = false, no_roc = false;
};

/// The windows to score, by group, in stream order: (events with labels, scored?).
struct Group {
  std::string name;
  std::vector<size_t> refs;    // dataset windows (dataset input)
  std::vector<Window> stream;  // recording input
  std::vector<uint8_t> scored;
};

/// Every `limit`-th share of the windows (evenly spaced), or all.
std::vector<uint8_t> pick(size_t n, int limit) {
  std::vector<uint8_t> s(n, limit <= 0 ? 1 : 0);
  if (limit > 0)
    for (int k = 0; k < limit && size_t(k) < n; ++k)
      s[size_t((double(k) + 0.5) * double(n) / double(std::min<size_t>(n, size_t(limit))))] = 1;
  return s;
}

/// "0.3,0.5,0.7" -> thresholds in [0, 1), in the order given.
std::vector<double> parse_thresholds(const std::string& text) {
  std::vector<double> out;
  for (const std::string& item : split_commas(text)) {
    const std::optional<double> v = parse_number(item);
    if (!v || !(*v >= 0 && *v < 1))
      throw std::invalid_argument("--threshold '" + text + "': '" + item +
                                  "' is not a probability in [0, 1)");
    out.push_back(*v);
  }
  return out;
}

/// The series with its points sorted along x, so that the curve is drawn left to right.
PlotSeries sorted_by_x(const PlotSeries& s) {
  std::vector<size_t> order(s.x.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return s.x[a] < s.x[b]; });
  PlotSeries sorted = s;
  for (size_t i = 0; i < order.size(); ++i)
    sorted.x[i] = s.x[order[i]], sorted.y[i] = s.y[order[i]];
  return sorted;
}

struct MethodResult {
  std::string method, title;
  bool model = false;    // the network (one result per threshold), else a filter
  double threshold = 0;  // model: rain when the rain probability exceeds this
  std::map<std::string, ScoreAccumulator> by_group;
  ScoreAccumulator all;
  double seconds = 0;
  uint64_t events = 0;     // scored events (the current windows)
  uint64_t processed = 0;  // events the method processed: the model sees every window of a
                           // sample (n times each event in the official evaluation)
  int64_t parameters = 0;
  double flops = 0;  // measured (model only)
};

}  // namespace

void register_eval(CLI::App& app, Command& run) {
  auto* cmd = app.add_subcommand(
      "eval", "SR / NR / DA of the model and the filters on labelled data (the paper's tables)");
  auto f = std::make_shared<EvalFlags>();
  cmd->add_option("DATA", f->data,
                  "EventRain-27K root (synthetic or EVK4 layout), or a labelled "
                  "recording")
      ->required();
  cmd->add_option("--split", f->split,
                  "dataset split: train, val, test, all, or groups (\"5mm,50mm\")")
      ->capture_default_str();
  cmd->add_option("--methods", f->methods,
                  "comma-separated: model, filters (every filter), a filter name, or all")
      ->capture_default_str();
  cmd->add_option("--model,-m", f->model, "checkpoint for the method 'model'");
  cmd->add_option("--limit", f->limit,
                  "score at most N windows per group, evenly spaced (the filters still see "
                  "every window before them)")
      ->capture_default_str();
  cmd->add_option("--window", f->window, "window length of a recording input")
      ->capture_default_str();
  cmd->add_option("--windows", f->windows, "windows per model sample")->capture_default_str();
  cmd->add_option("--seed", f->seed, "seed of the model's voxel picks and order permutation")
      ->capture_default_str();
  cmd->add_option("--threshold", f->thresholds,
                  "model: rain when the rain probability exceeds this; a comma-separated list "
                  "scores each from one pass (rows model@T, and the model's ROC curve)")
      ->capture_default_str();
  cmd->add_option("--out", f->out, "folder for table.md, results.csv and results.json");
  f->in.add_to(*cmd);
  cmd->add_flag("--no-roc", f->no_roc, "skip the filters' parameter sweeps (roc.png)");
  cmd->add_flag("-q,--quiet", f->quiet, "no progress line");
  cmd->callback([f, &run] {
    run = [f] {
      const std::vector<double> thresholds = parse_thresholds(f->thresholds);
      // Methods.
      std::vector<std::string> methods;
      for (size_t i = 0; i <= f->methods.size();) {
        const size_t j = std::min(f->methods.find(',', i), f->methods.size());
        const std::string m = f->methods.substr(i, j - i);
        if (m == "all" || m == "filters") {
          if (m == "all") methods.push_back("model");
          for (const auto& name : filters::filter_methods()) methods.push_back(name);
        } else if (!m.empty()) {
          if (m != "model") filters::filter_method_info(m);  // throws on an unknown name
          methods.push_back(m);
        }
        i = j + 1;
      }
      const bool want_model = std::find(methods.begin(), methods.end(), "model") != methods.end();
      if (want_model && f->model.empty()) {
        try {
          f->model = default_model_path();
        } catch (const std::invalid_argument&) {
        }
      }
      if (want_model && f->model.empty()) {
        if (f->methods == "all") {
          methods.erase(std::find(methods.begin(), methods.end(), "model"));
        } else {
          throw std::invalid_argument("method 'model' needs --model CHECKPOINT");
        }
      }
      // Data: a dataset root or one recording.
      std::vector<Group> groups;
      std::unique_ptr<EventRainDataset> ds;
      Geometry geometry;
      if (fs::is_directory(f->data)) {
        ds = std::make_unique<EventRainDataset>(f->data, f->split);
        std::map<std::string, size_t> at;
        for (size_t i = 0; i < ds->size(); ++i) {
          const std::string& g = ds->ref(i).group;
          if (!at.count(g)) at[g] = groups.size(), groups.push_back(Group{g, {}, {}, {}});
          groups[at[g]].refs.push_back(i);
        }
        for (auto& g : groups) g.scored = pick(g.refs.size(), f->limit);
      } else {
        EventBuffer ev = read_events(f->data, f->in.options());
        if (!ev.has_labels())
          throw std::invalid_argument(f->data + ": no labels (eval needs labelled events)");
        geometry = ev.geometry_or_extent();
        Group g{fs::path(f->data).filename().string(), {}, {}, {}};
        g.stream = split_windows(ev, parse_duration_us(f->window));
        g.scored = pick(g.stream.size(), f->limit);
        groups.push_back(std::move(g));
      }
      if (groups.empty()) throw std::invalid_argument(f->data + ": no windows to evaluate");
      auto window_events = [&](const Group& g, size_t k) {
        if (ds) return ds->load_window(g.refs[k]);
        return g.stream[k].events;
      };

      // A filter over every group, windows in stream order (scored ones counted).
      auto score_filter = [&](const std::string& m, const filters::FilterOptions& fo) {
        MethodResult r;
        r.method = m;
        r.title = filters::filter_method_info(m).title;
        for (const Group& g : groups) {
          const size_t n = ds ? g.refs.size() : g.stream.size();
          EventBuffer first = window_events(g, 0);
          const Geometry geom = ds ? first.geometry_or_extent() : geometry;
          auto filter = filters::make_filter(m, geom.known() ? geom : Geometry{1280, 720}, fo);
          std::vector<uint8_t> keep;
          for (size_t k = 0; k < n; ++k) {
            const EventBuffer ev = k == 0 ? first : window_events(g, k);
            const auto t0 = std::chrono::steady_clock::now();
            filter->classify(ev, keep);
            const double dt =
                std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
            if (!g.scored[k]) continue;
            r.seconds += dt;
            std::vector<uint8_t> removed(keep.size());
            for (size_t i = 0; i < keep.size(); ++i) removed[i] = !keep[i];
            std::vector<int8_t> label = ev.label;
            label.resize(ev.size(), kLabelUnknown);
            const Confusion c = confusion(label, removed);
            r.by_group[g.name].add(c);
            r.all.add(c);
            r.events += ev.size();
            r.processed += ev.size();
          }
        }
        return r;
      };

      std::vector<MethodResult> results;
      Progress prog("evaluating", stderr_is_terminal() && !f->quiet);
      uint64_t seen = 0;
      std::vector<MethodResult> extra;  // the model at the second and further thresholds
      for (const std::string& m : methods) {
        MethodResult r;
        r.method = m;
        if (m == "model") {
          r.model = true;
          extra.assign(thresholds.size() - 1, MethodResult{});
          r.title = "PRE-Mamba (" + fs::path(f->model).filename().string() + ")";
          // The samples are built here (dataset windows, or the official sliding samples of a
          // recording); the Derainer runs the test protocol on each with its seeded state.
          DerainerOptions dopt;
          dopt.seed = f->seed;
          dopt.windows = f->windows;
          dopt.stride = 1;
          Derainer derainer(f->model, dopt);
          for (const auto& p : derainer.model()->parameters()) r.parameters += p.numel();
          FlopCount fc;
          for (const Group& g : groups) {
            SampleBuilder builder(f->windows);
            const size_t n = ds ? g.refs.size() : g.stream.size();
            for (size_t k = 0; k < n; ++k) {
              Sample s;
              if (ds) {
                if (!g.scored[k]) continue;
                s = ds->load_sample(g.refs[k], f->windows);
              } else {
                s = builder.push(g.stream[k]);
                if (!g.scored[k]) continue;
              }
              const auto t0 = std::chrono::steady_clock::now();
              SamplePrediction pr;
              {
                FlopScope scope(fc);
                pr = derainer.predict(s);
              }
              r.seconds +=
                  std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
              const size_t cur = s.current_size();
              std::vector<int8_t> label(s.label.begin(), s.label.begin() + long(cur));
              std::vector<uint8_t> removed(cur);
              for (size_t ti = 0; ti < thresholds.size(); ++ti) {
                // 0.5 is the official argmax of the two summed softmax scores.
                const double th = thresholds[ti];
                for (size_t i = 0; i < cur; ++i)
                  removed[i] = th == 0.5
                                   ? pr.predicted.size() > i && pr.predicted[i] == 1
                                   : pr.rain_probability.size() > i && pr.rain_probability[i] > th;
                const Confusion c = confusion(label, removed);
                MethodResult& dst = ti == 0 ? r : extra[ti - 1];
                dst.by_group[g.name].add(c);
                dst.all.add(c);
              }
              r.events += cur;
              r.processed += s.size();
              seen += cur;
              prog.update(seen, -1);
            }
          }
          r.flops = fc.total();
          for (size_t ti = 0; ti < thresholds.size(); ++ti) {
            MethodResult& dst = ti == 0 ? r : extra[ti - 1];
            if (ti > 0) {  // the same pass: its cost and sizes
              dst.title = r.title, dst.parameters = r.parameters, dst.flops = r.flops;
              dst.seconds = r.seconds, dst.events = r.events, dst.processed = r.processed;
            }
            dst.model = true;
            dst.threshold = thresholds[ti];
            dst.method = thresholds.size() == 1 ? "model" : fmt::format("model@{}", thresholds[ti]);
          }
        } else {
          r = score_filter(m, filters::FilterOptions{});
          seen += r.events;
          prog.update(seen, -1);
        }
        results.push_back(std::move(r));
        for (auto& e : extra) results.push_back(std::move(e));
        extra.clear();
      }
      prog.done(seen);

      // Table 1: per group SR / NR / DA (the official per-sample means), and all groups.
      std::string t1 = "| method |";
      std::string sep = "|---|";
      for (const Group& g : groups) t1 += " " + g.name + " SR / NR / DA |", sep += "---|";
      t1 += " all SR / NR / DA |\n" + sep + "---|\n";
      for (const auto& r : results) {
        t1 += "| " + r.method + " |";
        for (const Group& g : groups) {
          const auto it = r.by_group.find(g.name);
          const Scores s = it == r.by_group.end() ? Scores{} : it->second.result();
          t1 += fmt::format(" {:.3f} / {:.3f} / {:.3f} |", s.mean.sr, s.mean.nr, s.mean.da);
        }
        const Scores a = r.all.result();
        t1 += fmt::format(" {:.3f} / {:.3f} / {:.3f} |\n", a.mean.sr, a.mean.nr, a.mean.da);
      }
      // Table 2: efficiency, measured here.
      // Per 100K processed events (what the paper's Table 2 times: "processing 100K events").
      double slowest = 0;
      for (const auto& r : results)
        if (r.processed) slowest = std::max(slowest, r.seconds / double(r.processed));
      std::string t2 =
          "| method | parameters | GFLOPs / 100K events | time / 100K events (s) | relative speed "
          "|\n|---|---|---|---|---|\n";
      for (const auto& r : results) {
        const double per = r.processed ? r.seconds / double(r.processed) : 0;
        t2 += fmt::format(
            "| {} | {} | {} | {:.4f} | {:.1f}x |\n", r.method,
            r.model ? fmt::format("{:.2f} K", double(r.parameters) / 1e3) : std::string("0"),
            r.model && r.processed
                ? fmt::format("{:.2f}", r.flops / double(r.processed) * 1e5 / 1e9)
                : std::string("-"),
            per * 1e5, per > 0 ? slowest / per : 0.0);
      }
      // Machine-readable results.
      nlohmann::json js;
      std::string csv =
          "method,group,samples,SR,NR,DA,pooled_SR,pooled_NR,pooled_DA,precision,F1,events\n";
      for (const auto& r : results) {
        nlohmann::json jm = {{"method", r.method},         {"title", r.title},
                             {"seconds", r.seconds},       {"events", r.events},
                             {"parameters", r.parameters}, {"flops", r.flops}};
        if (r.model) jm["threshold"] = r.threshold;
        auto add = [&](const std::string& g, const Scores& s) {
          jm["groups"][g] = {
              {"samples", s.samples},      {"SR", s.mean.sr},          {"NR", s.mean.nr},
              {"DA", s.mean.da},           {"pooled_SR", s.pooled.sr}, {"pooled_NR", s.pooled.nr},
              {"pooled_DA", s.pooled.da},  {"precision", s.precision}, {"F1", s.f1},
              {"events", s.total.events()}};
          csv +=
              fmt::format("{},{},{},{:.6f},{:.6f},{:.6f},{:.6f},{:.6f},{:.6f},{:.6f},{:.6f},{}\n",
                          r.method, g, s.samples, s.mean.sr, s.mean.nr, s.mean.da, s.pooled.sr,
                          s.pooled.nr, s.pooled.da, s.precision, s.f1, s.total.events());
        };
        for (const auto& [g, acc] : r.by_group) add(g, acc.result());
        add("all", r.all.result());
        js["methods"].push_back(jm);
      }
      fmt::print("{}\n{}", t1, t2);
      if (!f->out.empty()) {
        fs::create_directories(f->out);
        auto put = [&](const std::string& name, const std::string& text) {
          const fs::path p = fs::path(f->out) / name, tmp = fs::path(f->out) / (name + ".tmp");
          std::ofstream(tmp) << text;
          fs::rename(tmp, p);
        };
        put("table.md", t1 + "\n" + t2);
        put("results.csv", csv);
        put("results.json", js.dump(2) + "\n");
        // DA per intensity (bars) and the filters' ROC curves with the model's operating point.
        std::vector<std::string> names;
        for (const auto& r : results) names.push_back(r.method);
        std::vector<BarGroup> bars;
        for (const Group& g : groups) {
          BarGroup b{g.name, {}};
          for (const auto& r : results) {
            const auto it = r.by_group.find(g.name);
            b.values.push_back(it == r.by_group.end() ? 0.0 : it->second.result().mean.da);
          }
          bars.push_back(b);
        }
        PlotOptions po;
        po.title = "DA per rain intensity";
        po.ylabel = "DA";
        write_png((fs::path(f->out) / "da_by_intensity.png").string(), bar_chart(names, bars, po));
        if (!f->no_roc) {
          std::vector<PlotSeries> roc;
          nlohmann::json jroc;
          size_t colour = 0;
          PlotSeries model_curve{"model", series_colour(colour++), {}, {}, thresholds.size() > 1};
          for (const auto& r : results) {
            const Score p = r.all.result().pooled;
            if (r.model) {
              model_curve.x.push_back(1 - p.sr);
              model_curve.y.push_back(p.nr);
              jroc["model"].push_back({{"threshold", r.threshold},
                                       {"removed_background", 1 - p.sr},
                                       {"removed_rain", p.nr}});
              continue;
            }
            const filters::MethodInfo& info = filters::filter_method_info(r.method);
            PlotSeries s{r.method, series_colour(colour++), {}, {}, true};
            for (double v : info.sweep.values) {
              const MethodResult sr = score_filter(
                  r.method, filters::with_param(filters::FilterOptions{}, info.sweep.param, v));
              const Score q = sr.all.result().pooled;
              s.x.push_back(1 - q.sr);
              s.y.push_back(q.nr);
              jroc[r.method].push_back({{info.sweep.param, v},
                                        {"removed_background", 1 - q.sr},
                                        {"removed_rain", q.nr}});
            }
            roc.push_back(sorted_by_x(s));
          }
          if (!model_curve.x.empty()) roc.insert(roc.begin(), sorted_by_x(model_curve));
          PlotOptions ro;
          ro.title = "ROC: rain removed vs background removed";
          ro.xlabel = "background removed (1 - SR)";
          ro.ylabel = "rain removed (NR)";
          write_png((fs::path(f->out) / "roc.png").string(), line_plot(roc, ro));
          put("roc.json", jroc.dump(2) + "\n");
        }
      }
      return 0;
    };
  });
}

}  // namespace premamba::cli
