// The evaluation driver (evaluation.hpp): data opened once, each method scored on every group,
// windows in stream order. Scoring follows the official tester (pointcept/engines/test.py): per
// sample SR / NR on the current window's events, then the mean over samples.
#include "premamba/evaluation.hpp"

#include "premamba/derainer_torch.hpp"
#include "premamba/engine.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <filesystem>

#include "premamba/checkpoint.hpp"
#include "premamba/derainer.hpp"
#include "premamba/error.hpp"
#include "premamba/eventrain.hpp"
#include "premamba/flops.hpp"
#include "premamba/test_protocol.hpp"
#include "premamba/windows.hpp"

namespace premamba {

namespace fs = std::filesystem;

namespace {

/// `limit` windows of n, evenly spaced, or all (limit <= 0).
std::vector<uint8_t> pick(size_t n, int limit) {
  std::vector<uint8_t> s(n, limit <= 0 ? 1 : 0);
  if (limit > 0)
    for (int k = 0; k < limit && size_t(k) < n; ++k)
      s[size_t((double(k) + 0.5) * double(n) / double(std::min<size_t>(n, size_t(limit))))] = 1;
  return s;
}

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace

std::vector<std::string> parse_eval_methods(const std::string& list,
                                            const std::string& model_path) {
  std::vector<std::string> methods;
  for (size_t i = 0; i <= list.size();) {
    const size_t j = std::min(list.find(',', i), list.size());
    const std::string m = list.substr(i, j - i);
    if (m == "all" || m == "filters") {
      if (m == "all") methods.push_back("model");
      for (const auto& name : filters::filter_methods()) methods.push_back(name);
    } else if (!m.empty()) {
      if (m != "model") filters::filter_method_info(m);  // throws on an unknown name
      methods.push_back(m);
    }
    i = j + 1;
  }
  const auto model = std::find(methods.begin(), methods.end(), "model");
  if (model != methods.end() && model_path.empty()) {
    if (list != "all") throw std::invalid_argument("method 'model' needs --model CHECKPOINT");
    methods.erase(model);  // "all" without a model: the filters
  }
  return methods;
}

/// The windows to score, by group, in stream order.
struct Evaluation::Data {
  struct Group {
    std::string name;
    std::vector<size_t> refs;    // dataset windows (dataset input)
    std::vector<Window> stream;  // recording input
    std::vector<uint8_t> scored;
    size_t size() const { return refs.empty() ? stream.size() : refs.size(); }
  };
  std::vector<Group> groups;
  std::unique_ptr<EventRainDataset> ds;
  Geometry geometry;  // recording input

  EventBuffer window_events(const Group& g, size_t k) const {
    if (ds) return ds->load_window(g.refs[k]);
    return g.stream[k].events;
  }
};

Evaluation::Evaluation(EvalOptions opt) : opt_(std::move(opt)), data_(std::make_unique<Data>()) {
  for (double t : opt_.thresholds)
    if (!is_rain_threshold(t))
      throw OptionError("threshold", fmt::format("{} is not a probability in [0, 1)", t));
  Data& d = *data_;
  if (fs::is_directory(opt_.data)) {
    if (opt_.dry)
      throw std::invalid_argument(opt_.data +
                                  ": a dataset is labelled; 'dry' applies to a recording");
    d.ds = std::make_unique<EventRainDataset>(opt_.data, opt_.split);
    // Consecutive samples of a group share all but one window: a few recent ones kept.
    d.ds->set_cache(std::make_shared<WindowCache>(size_t(256) << 20));
    std::map<std::string, size_t> at;
    for (size_t i = 0; i < d.ds->size(); ++i) {
      const std::string& g = d.ds->ref(i).group;
      if (!at.count(g)) at[g] = d.groups.size(), d.groups.push_back(Data::Group{g, {}, {}, {}});
      d.groups[at[g]].refs.push_back(i);
    }
    for (auto& g : d.groups) g.scored = pick(g.refs.size(), opt_.limit);
  } else {
    EventBuffer ev = read_events(opt_.data, opt_.read);
    if (opt_.dry) {
      const auto rain = std::find(ev.label.begin(), ev.label.end(), int8_t(1));
      if (rain != ev.label.end())
        throw std::invalid_argument(
            fmt::format("{}: event {} is labelled rain; a dry recording has none", opt_.data,
                        rain - ev.label.begin()));
      ev.label.assign(ev.size(), 0);  // every event background (kLabelUnknown ones too)
    }
    if (!ev.has_labels())
      throw std::invalid_argument(opt_.data +
                                  ": no labels (eval needs labelled events, or a dry recording)");
    d.geometry = ev.geometry_or_extent();
    Data::Group g{fs::path(opt_.data).filename().string(), {}, {}, {}};
    g.stream = split_windows(ev, opt_.window_us);
    g.scored = pick(g.stream.size(), opt_.limit);
    d.groups.push_back(std::move(g));
  }
  if (d.groups.empty()) throw std::invalid_argument(opt_.data + ": no windows to evaluate");
}

Evaluation::~Evaluation() = default;

std::vector<std::string> Evaluation::groups() const {
  std::vector<std::string> names;
  for (const auto& g : data_->groups) names.push_back(g.name);
  return names;
}

MethodResult Evaluation::score_filter(const std::string& m, const filters::FilterOptions& fo,
                                      const EvalProgress& progress) const {
  const Data& d = *data_;
  MethodResult r;
  r.method = m;
  r.title = filters::filter_method_info(m).title;
  for (const Data::Group& g : d.groups) {
    EventBuffer first = d.window_events(g, 0);
    const Geometry geom = d.ds ? first.geometry_or_extent() : d.geometry;
    auto filter = filters::make_filter(m, geom.known() ? geom : Geometry{1280, 720}, fo);
    std::vector<uint8_t> keep, removed;
    std::vector<int8_t> label;
    for (size_t k = 0; k < g.size(); ++k) {
      const EventBuffer ev = k == 0 ? first : d.window_events(g, k);
      const auto t0 = std::chrono::steady_clock::now();
      filter->classify(ev, keep);
      const double dt = seconds_since(t0);
      if (!g.scored[k]) continue;
      r.seconds += dt;
      removed.resize(keep.size());
      for (size_t i = 0; i < keep.size(); ++i) removed[i] = !keep[i];
      label = ev.label;
      label.resize(ev.size(), kLabelUnknown);
      const Confusion c = confusion(label, removed);
      r.by_group[g.name].add(c);
      r.all.add(c);
      r.events += ev.size();
      r.processed += ev.size();
      if (progress) progress(r.events);
    }
  }
  return r;
}

std::vector<MethodResult> Evaluation::score_model(const EvalProgress& progress) const {
  return score_model({}, progress);
}

std::vector<MethodResult> Evaluation::score_model(const std::vector<ThresholdRule>& rule_list,
                                                  const EvalProgress& progress) const {
  const Data& d = *data_;
  // The samples are built here (dataset windows, or the official sliding samples of a
  // recording); the Derainer runs the test protocol on each with its seeded state.
  DerainerOptions dopt;
  dopt.seed = opt_.seed;
  dopt.windows = opt_.windows;
  dopt.stride = 1;
  dopt.threshold_rule = opt_.threshold_rule;
  // The runtime network, or the LibTorch modules for --engine reference.
  const std::unique_ptr<Derainer> owned =
      inference_engine() == InferenceEngine::reference
          ? std::make_unique<Derainer>(load_calibrated_model(opt_.model), dopt)
          : std::make_unique<Derainer>(opt_.model, dopt);
  Derainer& derainer = *owned;
  // No thresholds given: the model's calibrated one (else 0.5), as derain uses it; likewise the
  // rule.
  const std::vector<double> thresholds =
      opt_.thresholds.empty() ? std::vector<double>{derainer.threshold()} : opt_.thresholds;
  const std::vector<ThresholdRule> rules =
      rule_list.empty() ? std::vector<ThresholdRule>{derainer.threshold_rule()} : rule_list;
  const size_t nt = thresholds.size();
  std::vector<MethodResult> rows(rules.size() * nt);  // [rule, threshold]
  MethodResult& r = rows[0];  // the pass's cost and sizes, copied to the other rows at the end
  r.title = "PRE-Mamba (" + fs::path(opt_.model).filename().string() + ")";
  r.parameters = derainer.predictor().parameter_count();
  FlopCount fc;
  std::vector<int8_t> label;
  std::vector<uint8_t> removed;
  for (const Data::Group& g : d.groups) {
    SampleBuilder builder(opt_.windows);
    for (size_t k = 0; k < g.size(); ++k) {
      Sample s;
      if (d.ds) {
        if (!g.scored[k]) continue;
        s = d.ds->load_sample(g.refs[k], opt_.windows);
      } else {
        s = builder.push(g.stream[k]);
        if (!g.scored[k]) continue;
      }
      const auto t0 = std::chrono::steady_clock::now();
      runtime::SampleProbabilities pr;
      {
        FlopScope scope(fc);
        pr = derainer.predict(s);
      }
      r.seconds += seconds_since(t0);
      const size_t cur = s.current_size();
      label.assign(s.label.begin(), s.label.begin() + long(cur));
      removed.assign(cur, 0);
      const size_t scored = std::min(cur, pr.rain_probability.size());  // all, in practice
      for (size_t ri = 0; ri < rules.size(); ++ri)
        for (size_t ti = 0; ti < nt; ++ti) {
          // 0.5 is the official argmax of the two summed softmax scores.
          const double th =
              window_threshold(rules[ri], thresholds[ti], pr.rain_probability.data(), scored);
          for (size_t i = 0; i < cur; ++i)
            removed[i] = th == 0.5 ? pr.predicted.size() > i && pr.predicted[i] == 1
                                   : i < scored && pr.rain_probability[i] > th;
          const Confusion c = confusion(label, removed);
          rows[ri * nt + ti].by_group[g.name].add(c);
          rows[ri * nt + ti].all.add(c);
        }
      r.events += cur;
      r.processed += s.size();
      if (progress) progress(r.events);
    }
  }
  r.flops = fc.total();
  for (size_t ti = 0; ti < rows.size(); ++ti) {
    MethodResult& row = rows[ti];
    if (ti > 0) {  // the same pass: its cost and sizes
      row.title = r.title, row.parameters = r.parameters, row.flops = r.flops;
      row.seconds = r.seconds, row.events = r.events, row.processed = r.processed;
    }
    row.model = true;
    row.threshold = thresholds[ti % nt];
    row.threshold_rule = rules[ti / nt];
    if (row.threshold_rule == ThresholdRule::Adaptive)
      row.title = "PRE-Mamba (" + fs::path(opt_.model).filename().string() + ", adaptive)";
    row.method = nt == 1 ? std::string("model") : fmt::format("model@{}", thresholds[ti % nt]);
    if (rules.size() > 1 && row.threshold_rule == ThresholdRule::Adaptive)
      row.method = fmt::format("model@{} adaptive", thresholds[ti % nt]);
  }
  return rows;
}

EvalReport Evaluation::run(const EvalProgress& progress) const {
  EvalReport rep;
  rep.groups = groups();
  rep.dry = opt_.dry;
  uint64_t before = 0;  // events of the methods already scored, for one running total
  const EvalProgress running = [&](uint64_t n) {
    if (progress) progress(before + n);
  };
  for (const std::string& m : opt_.methods) {
    if (m == "model") {
      for (MethodResult& row : score_model(running)) rep.results.push_back(std::move(row));
    } else {
      rep.results.push_back(score_filter(m, filters::FilterOptions{}, running));
    }
    before += rep.results.back().events;
  }
  if (!opt_.roc || opt_.dry) return rep;  // no rain: no curve of rain removed
  RocCurve model{"model", "threshold", {}, {}, {}};
  for (const MethodResult& r : rep.results) {
    if (r.model) {
      const Score p = r.all.result().pooled;
      model.values.push_back(r.threshold);
      model.removed_bg.push_back(1 - p.sr);
      model.removed_rain.push_back(p.nr);
      continue;
    }
    const filters::MethodInfo& info = filters::filter_method_info(r.method);
    RocCurve c{r.method, info.sweep.param, {}, {}, {}};
    for (double v : info.sweep.values) {
      const Score q =
          score_filter(r.method, filters::with_param(filters::FilterOptions{}, info.sweep.param, v))
              .all.result()
              .pooled;
      c.values.push_back(v);
      c.removed_bg.push_back(1 - q.sr);
      c.removed_rain.push_back(q.nr);
    }
    rep.roc.push_back(std::move(c));
  }
  if (!model.values.empty()) rep.roc.insert(rep.roc.begin(), std::move(model));
  return rep;
}

}  // namespace premamba
