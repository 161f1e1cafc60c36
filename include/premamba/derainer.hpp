// The deraining pipeline as a library object: a model, windows cut from a stream of event
// chunks, the context mode (which windows form each network sample) and the official test
// protocol per sample, and the events whose labels are final handed back with their rain
// probability. `premamba derain`, `eval` and the Python bindings are thin layers over it.
//
//   Derainer d("models/premamba_sim.pth", opt);
//   while (reader->read_chunk(chunk, n)) consume(d.push(chunk));
//   consume(d.finish());
#pragma once

#include <cstdint>
#include <optional>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include <memory>

#include "premamba/events.hpp"
#include "premamba/network.hpp"
#include "premamba/threshold.hpp"
#include "premamba/windows.hpp"

namespace premamba {

/// The shipped default model: $PREMAMBA_MODEL if set, else models/premamba_sim.pth next to the
/// running program's folder (build/premamba -> models/), in the source tree this library was
/// built from, or in the current directory. Throws std::invalid_argument listing the places
/// tried.
std::string default_model_path();

/// The official argmax of the summed softmax: the threshold of a model that was not calibrated.
constexpr double kDefaultThreshold = 0.5;

class PreMamba;          // pre_mamba.hpp (LibTorch)
struct CalibratedModel;  // derainer_torch.hpp (LibTorch)

/// What runs the network for a Derainer: the official test protocol on one sample, drawing
/// from the Derainer's generator and order permutation.
class SamplePredictor {
 public:
  virtual ~SamplePredictor() = default;
  virtual runtime::SampleProbabilities predict(const Sample& s, std::mt19937_64& rng,
                                               OrderPermutation& perm) = 0;
  virtual int64_t parameter_count() const = 0;
};

/// The runtime network (network.hpp) as a predictor: what every Derainer built from a path
/// runs, without LibTorch.
std::shared_ptr<SamplePredictor> runtime_predictor(std::shared_ptr<const runtime::Network> net,
                                                   int64_t parameters);

/// Which windows form the network's samples.
enum class ContextMode {
  /// A sample of the current window and the n - 1 before it (the official evaluation at
  /// stride 1); one pass every `stride` windows classifies the newest `stride` of its sample.
  Sliding,
  /// Consecutive groups of n windows, each a sample; every event classified once.
  Chunked,
};
ContextMode parse_context_mode(const std::string& name);  // "sliding" | "chunked"
std::string to_string(ContextMode m);

/// The largest sample a Derainer runs by default, in events: the runtime's peak memory grows
/// about 0.6 KB per event of the largest sample (docs/benchmarks.md, 1280x720 and 346x260), so
/// 16 M events stay near 10 GiB, within a 24 GiB machine with room for the rest.
constexpr int64_t kDefaultMaxPoints = 16'000'000;

/// A sample larger than DerainerOptions::max_points: the error names its window and times.
class SampleTooLarge : public std::runtime_error {
 public:
  SampleTooLarge(const std::string& what, int64_t window, int64_t events)
      : std::runtime_error(what), window(window), events(events) {}
  int64_t window;  // the sample's current window (index k)
  int64_t events;  // its events (the network's points before voxelization)
};

/// The largest sample a Derainer has run (memory is bounded by it).
struct SampleSize {
  int64_t window = -1;         // its current window (index k); -1: none yet
  int64_t events = 0;          // events (points of the pseudo point cloud)
  int64_t network_points = 0;  // points of all its network passes (test-protocol fragments)
};

/// Sliding mode's default stride: one pass every 2 windows costs half of the official one pass
/// per window and stayed within 0.01 DA of it on 32-window recordings (docs/results.md).
constexpr int kDefaultStride = 2;

struct DerainerOptions {
  int64_t window_us = 100000;        // window length (the models were trained on 100 ms)
  std::optional<int64_t> origin_us;  // start of the first window; none: the first event's time
  int windows = 5;                   // windows per sample: the current one and n - 1 before it
  ContextMode mode = ContextMode::Sliding;
  int stride = kDefaultStride;  // sliding: windows classified per pass, 1..windows (<= windows)
  /// Rain when the rain probability exceeds this, in [0, 1); none: the threshold the model was
  /// calibrated for (Checkpoint::threshold, `premamba calibrate`), else 0.5.
  std::optional<double> threshold;
  /// How the threshold applies to each window (threshold.hpp); none: the model's calibrated
  /// rule (fixed for a model without one). With `threshold` given and no rule: the model's rule
  /// at that threshold.
  std::optional<ThresholdRule> threshold_rule;
  uint64_t seed = 0;  // the test protocol's voxel picks and order permutations
  /// A sample of more events than this is an error (SampleTooLarge) instead of a machine that
  /// runs out of memory: a long --window on a busy sensor, or a burst.
  int64_t max_points = kDefaultMaxPoints;
  /// Sensor size; unknown: each chunk's geometry, else the first chunk's events' extent.
  Geometry geometry;
  /// Throws OptionError (a std::invalid_argument) naming the option and its value: window_us <= 0,
  /// windows outside 1..64, a sliding stride outside 1..windows (chunked mode ignores it),
  /// threshold outside [0, 1) or NaN, a negative geometry.
  void validate() const;
};

/// What push() and finish() hand back: events whose labels are final, in stream order (window
/// by window; within a window, input order), with the input's columns (its labels, if any, are
/// the ground truth and stay as they were).
struct DerainedEvents {
  EventBuffer events;
  std::vector<float> rain_probability;  // [events.size()] in [0, 1]
  std::vector<uint8_t> rain;            // [events.size()] rain_probability > its window's threshold
  size_t size() const { return events.size(); }
  /// The events predicted rain (as_rain) or background, input labels dropped.
  EventBuffer predicted_as(bool as_rain) const;
  /// The events predicted background: the derained stream.
  EventBuffer background() const { return predicted_as(false); }
  /// The input events with `prob` set and `label` replaced by the prediction (0 / 1).
  EventBuffer labelled() const;
};

class Derainer {
 public:
  /// model_path "" = default_model_path(); the network runs on the runtime (no LibTorch).
  /// Throws std::invalid_argument for bad options (before the model is read) and what
  /// runtime::load_network throws.
  explicit Derainer(const std::string& model_path = "", const DerainerOptions& opt = {});
  /// Any predictor, with the threshold and rule its model was calibrated for (none: not).
  Derainer(std::shared_ptr<SamplePredictor> predictor, std::optional<double> model_threshold,
           ThresholdRule model_rule, const DerainerOptions& opt);
  /// A LibTorch model (the reference engine, training's validation): defined in libpremamba
  /// (derainer_torch.cpp), so only programs that link LibTorch call these. A model without a
  /// calibrated threshold: options().threshold, else kDefaultThreshold.
  Derainer(PreMamba model, const DerainerOptions& opt);
  Derainer(const CalibratedModel& model, const DerainerOptions& opt);
  Derainer(const Derainer&) = delete;  // holds a pointer to its own generator
  Derainer& operator=(const Derainer&) = delete;

  /// Feeds the next chunk (events in time order, also across chunks; a chunk that goes back in
  /// time throws std::invalid_argument naming the event). Returns the events whose labels
  /// became final: those of windows that closed and, in sliding mode, whose pass ran.
  DerainedEvents push(const EventBuffer& chunk);
  /// Ends the stream: classifies what is left (the last, partial window and group). The
  /// Derainer can then be used for a new stream (window origin, context and seed restart).
  DerainedEvents finish();

  /// The official test protocol on one ready-made sample (eval on dataset samples): the rain
  /// probability of each of its events. Uses and advances the Derainer's random state. Throws
  /// SampleTooLarge for a sample over options().max_points.
  runtime::SampleProbabilities predict(const Sample& s);
  /// The largest sample run so far (by events).
  const SampleSize& largest_sample() const { return largest_; }

  const DerainerOptions& options() const { return opt_; }
  /// The threshold in use: the options', else the model's calibrated one, else 0.5.
  double threshold() const { return threshold_; }
  /// The threshold the model was calibrated for (none: not calibrated).
  std::optional<double> model_threshold() const { return model_threshold_; }
  /// The rule in use: the options', else the model's calibrated one (fixed when it has none).
  ThresholdRule threshold_rule() const { return rule_; }
  SamplePredictor& predictor() { return *predictor_; }
  /// Events pushed and events handed back since construction (over every stream).
  uint64_t events_in() const { return events_in_; }
  uint64_t events_out() const { return events_out_; }

 private:
  void init(ThresholdRule model_rule);
  void reset();
  void drain(DerainedEvents& out);
  void classify_pending(DerainedEvents& out);
  void classify_group(DerainedEvents& out);
  void emit(const EventBuffer& events, const std::vector<float>& prob, int64_t begin,
            DerainedEvents& out);

  std::shared_ptr<SamplePredictor> predictor_;
  DerainerOptions opt_;
  double threshold_ = kDefaultThreshold;
  std::optional<double> model_threshold_;
  ThresholdRule rule_ = ThresholdRule::Fixed;
  Geometry geometry_;
  std::mt19937_64 rng_;
  OrderPermutation perm_;
  std::optional<Windower> windower_;
  std::optional<SampleBuilder> builder_;
  std::vector<EventBuffer> pending_;  // sliding: windows awaiting their pass, oldest first
  std::optional<Sample> newest_;      // sliding: the sample of the newest window
  std::vector<Window> group_;         // chunked: the group being filled, oldest first
  uint64_t events_in_ = 0, events_out_ = 0;
  SampleSize largest_;
};

}  // namespace premamba
