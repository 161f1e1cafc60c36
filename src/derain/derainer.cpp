// Derainer (derainer.hpp): windows from chunks, the context modes, the test protocol per sample.
#include "premamba/derainer.hpp"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <numeric>
#include <stdexcept>

#include <fmt/format.h>

#include "premamba/error.hpp"

#ifndef PREMAMBA_SOURCE_DIR
#define PREMAMBA_SOURCE_DIR ""
#endif

namespace premamba {

namespace fs = std::filesystem;

std::string default_model_path() {
  if (const char* env = std::getenv("PREMAMBA_MODEL"); env && *env) return env;
  std::vector<fs::path> tried;
  std::error_code ec;
  const fs::path exe = fs::read_symlink("/proc/self/exe", ec);
  if (!ec) tried.push_back(exe.parent_path().parent_path() / "models" / "premamba_sim.pth");
  if (*PREMAMBA_SOURCE_DIR)
    tried.push_back(fs::path(PREMAMBA_SOURCE_DIR) / "models" / "premamba_sim.pth");
  tried.push_back(fs::path("models") / "premamba_sim.pth");
  std::string list;
  for (const fs::path& p : tried) {
    if (fs::exists(p)) return p.string();
    list += (list.empty() ? "" : ", ") + p.string();
  }
  throw std::invalid_argument("no model given and no default model found (tried " + list +
                              "; set PREMAMBA_MODEL or pass a model path)");
}

namespace {
class RuntimePredictor final : public SamplePredictor {
 public:
  RuntimePredictor(std::shared_ptr<const runtime::Network> net, int64_t parameters)
      : net_(std::move(net)), parameters_(parameters) {}
  runtime::SampleProbabilities predict(const Sample& s, std::mt19937_64& rng,
                                       OrderPermutation& perm) override {
    return runtime::predict_sample(*net_, s, TestProtocolOptions{}, rng, perm);
  }
  int64_t parameter_count() const override { return parameters_; }

 private:
  std::shared_ptr<const runtime::Network> net_;
  int64_t parameters_;
};

/// The model at `path` ("" = the default) on the runtime, with its calibration.
struct RuntimeModel {
  std::shared_ptr<SamplePredictor> predictor;
  std::optional<double> threshold;
  ThresholdRule rule = ThresholdRule::Fixed;
};
RuntimeModel load_runtime_model(const std::string& path) {
  runtime::LoadedNetwork l = runtime::load_network(path.empty() ? default_model_path() : path);
  return RuntimeModel{runtime_predictor(std::move(l.network), l.parameters), l.threshold,
                      l.threshold_rule};
}
}  // namespace

std::shared_ptr<SamplePredictor> runtime_predictor(std::shared_ptr<const runtime::Network> net,
                                                   int64_t parameters) {
  return std::make_shared<RuntimePredictor>(std::move(net), parameters);
}

ContextMode parse_context_mode(const std::string& name) {
  if (name == "sliding") return ContextMode::Sliding;
  if (name == "chunked") return ContextMode::Chunked;
  throw std::invalid_argument("mode '" + name + "' (expected sliding or chunked)");
}

std::string to_string(ContextMode m) {
  return m == ContextMode::Sliding ? "sliding" : "chunked";
}

void DerainerOptions::validate() const {
  if (window_us <= 0)
    throw OptionError("window", "must be > 0 us, got " + std::to_string(window_us));
  if (windows < 1 || windows > 64)
    throw OptionError("windows",
                      "must be in 1..64 (windows per sample), got " + std::to_string(windows));
  if (mode == ContextMode::Sliding && (stride < 1 || stride > windows))
    throw OptionError("stride", std::to_string(stride) + " (expected 1..n = " +
                                    std::to_string(windows) + ", the windows per sample)");
  if (threshold && !is_rain_threshold(*threshold))
    throw OptionError("threshold",
                      fmt::format("must be a probability in [0, 1), got {}", *threshold));
  if (max_points < 1)
    throw OptionError("max_points",
                      "must be >= 1 (events per sample), got " + std::to_string(max_points));
  if (geometry.width < 0 || geometry.height < 0)
    throw OptionError("sensor_size", std::to_string(geometry.width) + "x" +
                                         std::to_string(geometry.height) +
                                         " (expected non-negative sides)");
}

EventBuffer DerainedEvents::predicted_as(bool as_rain) const {
  std::vector<uint8_t> keep(rain.size());
  for (size_t i = 0; i < keep.size(); ++i) keep[i] = bool(rain[i]) == as_rain;
  EventBuffer out = events.select(keep);
  out.label.clear();
  return out;
}

EventBuffer DerainedEvents::labelled() const {
  EventBuffer out = events;
  out.prob = rain_probability;
  out.label.resize(rain.size());
  for (size_t i = 0; i < rain.size(); ++i) out.label[i] = rain[i] ? kLabelRain : kLabelBackground;
  return out;
}

namespace {

const DerainerOptions& checked(const DerainerOptions& opt) {
  opt.validate();
  return opt;
}

}  // namespace

// The options are checked before the model load.
Derainer::Derainer(const std::string& model_path, const DerainerOptions& opt) : opt_(checked(opt)) {
  RuntimeModel m = load_runtime_model(model_path);
  predictor_ = std::move(m.predictor);
  model_threshold_ = m.threshold;
  init(m.rule);
}

Derainer::Derainer(std::shared_ptr<SamplePredictor> predictor,
                   std::optional<double> model_threshold, ThresholdRule model_rule,
                   const DerainerOptions& opt)
    : predictor_(std::move(predictor)), opt_(checked(opt)), model_threshold_(model_threshold) {
  if (!predictor_) throw std::invalid_argument("Derainer: no predictor");
  init(model_rule);
}

void Derainer::init(ThresholdRule model_rule) {
  threshold_ = opt_.threshold.value_or(model_threshold_.value_or(kDefaultThreshold));
  rule_ = opt_.threshold_rule.value_or(model_rule);
  perm_.rng = &rng_;
  reset();
}

void Derainer::reset() {
  geometry_ = opt_.geometry;
  rng_.seed(opt_.seed);
  perm_.next = 0;
  // Gaps are skipped in whole passes and groups, so that the results are as without the skip.
  const int64_t period = opt_.mode == ContextMode::Sliding ? std::lcm(opt_.windows, opt_.stride)
                                                           : int64_t(opt_.windows);
  windower_.emplace(opt_.window_us, opt_.origin_us, period);
  builder_.emplace(opt_.windows);
  pending_.clear();
  newest_.reset();
  group_.clear();
}

runtime::SampleProbabilities Derainer::predict(const Sample& s) {
  const int64_t n = int64_t(s.size());
  if (n > opt_.max_points) {
    const auto [t0, t1] = std::minmax_element(s.t.begin(), s.t.end());
    const int64_t first = s.source_window.empty()
                              ? s.window_index
                              : *std::min_element(s.source_window.begin(), s.source_window.end());
    throw SampleTooLarge(
        fmt::format("the sample of window {} (windows {}..{}, t = {} .. {} us) holds {} events, "
                    "more than max_points = {} (about {:.1f} GB for the network); a shorter "
                    "--window or fewer --windows makes smaller samples, or raise --max-points",
                    s.window_index, first, s.window_index, s.t.empty() ? 0 : *t0,
                    s.t.empty() ? 0 : *t1, n, opt_.max_points, double(n) * 0.6e-6),
        s.window_index, n);
  }
  runtime::SampleProbabilities pr = predictor_->predict(s, rng_, perm_);
  if (n > largest_.events) largest_ = SampleSize{s.window_index, n, pr.network_points};
  return pr;
}

void Derainer::emit(const EventBuffer& events, const std::vector<float>& prob, int64_t begin,
                    DerainedEvents& out) {
  assert(begin >= 0 && size_t(begin) + events.size() <= prob.size());
  out.events.append(events);
  const float* window = prob.data() + begin;  // [events.size()] this window's probabilities
  const double threshold = window_threshold(rule_, threshold_, window, events.size());
  for (size_t i = 0; i < events.size(); ++i) {
    out.rain_probability.push_back(window[i]);
    out.rain.push_back(window[i] > threshold);
  }
  events_out_ += events.size();
}

// Sliding: every window enters the sample history; a pass runs when `stride` windows are pending
// (and at the end for the rest) and classifies them: they are the newest windows of the newest
// sample, positions 0 .. pending - 1 (newest first), with pending <= n.
void Derainer::classify_pending(DerainedEvents& out) {
  if (pending_.empty()) return;
  const runtime::SampleProbabilities pr = predict(*newest_);
  for (size_t i = 0; i < pending_.size(); ++i) {  // oldest first
    const size_t k = pending_.size() - 1 - i;     // its position in the sample
    assert(newest_->offsets[k + 1] - newest_->offsets[k] == int64_t(pending_[i].size()));
    emit(pending_[i], pr.rain_probability, newest_->offsets[k], out);
  }
  pending_.clear();
}

void Derainer::classify_group(DerainedEvents& out) {
  if (group_.empty()) return;
  std::vector<const Window*> ws;
  for (auto it = group_.rbegin(); it != group_.rend(); ++it) ws.push_back(&*it);  // newest first
  const Sample s = make_sample(ws);
  const runtime::SampleProbabilities pr = predict(s);
  for (size_t tn = 0; tn < group_.size(); ++tn) {  // oldest first
    const size_t k = group_.size() - 1 - tn;       // its position in the sample
    emit(group_[tn].events, pr.rain_probability, s.offsets[k], out);
  }
  group_.clear();
}

void Derainer::drain(DerainedEvents& out) {
  Window w;
  while (windower_->pop(w)) {
    if (!w.events.geometry.known()) w.events.geometry = geometry_;
    if (opt_.mode == ContextMode::Sliding) {
      pending_.push_back(w.events);
      newest_ = builder_->push(std::move(w));
      if (int(pending_.size()) == opt_.stride) classify_pending(out);
    } else {
      group_.push_back(std::move(w));
      if (int(group_.size()) == opt_.windows) classify_group(out);
    }
  }
}

DerainedEvents Derainer::push(const EventBuffer& chunk) {
  DerainedEvents out;
  if (!geometry_.known()) geometry_ = chunk.geometry_or_extent();
  out.events.geometry = geometry_;
  windower_->push(chunk);
  events_in_ += chunk.size();
  drain(out);
  return out;
}

DerainedEvents Derainer::finish() {
  DerainedEvents out;
  out.events.geometry = geometry_;
  windower_->finish();
  drain(out);
  classify_pending(out);
  classify_group(out);
  reset();
  return out;
}

}  // namespace premamba
