// premamba derain IN OUT --model M: classify every event of a recording as rain or background
// with PRE-Mamba and write the background (or rain, or all with labels) events.
#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <optional>

#include <omp.h>

#include "cli/common.hpp"
#include "premamba/derainer.hpp"
#include "premamba/engine.hpp"
#include "premamba/profile.hpp"

namespace premamba::cli {

namespace {

struct DerainFlags {
  InputFlags in;
  std::string src, dst, model, emit = "background", mode = "sliding", probabilities, to = "auto";
  std::string window = "100ms", origin = "first";
  int windows = 5;
  int stride = kDefaultStride;           // sliding: one pass every `stride` windows, for the newest
  double threshold = kDefaultThreshold;  // used when --threshold is given
  std::string threshold_rule;            // empty: the model's
  uint64_t seed = 0;
  int64_t max_points = kDefaultMaxPoints;
  bool quiet = false, profile = false, stats = false;
};

/// `--stats`: per output batch (the windows one input chunk completed), to stderr: how far the
/// written events trail the newest input event (event time), and the throughput so far.
struct LiveStats {
  bool enabled = false;
  std::chrono::steady_clock::time_point start = std::chrono::steady_clock::now();
  int64_t newest_in = 0;
  bool any_in = false;
  int64_t batches = 0;
  double lag_sum_ms = 0, lag_max_ms = 0;

  void saw_input(const EventBuffer& chunk) {
    if (!enabled || chunk.t.empty()) return;
    const int64_t newest = *std::max_element(chunk.t.begin(), chunk.t.end());
    newest_in = any_in ? std::max(newest_in, newest) : newest;
    any_in = true;
  }
  void wrote(const DerainedEvents& d, uint64_t events_in, uint64_t events_out) {
    if (!enabled || d.size() == 0) return;
    const int64_t newest_out = *std::max_element(d.events.t.begin(), d.events.t.end());
    const double lag_ms = double(newest_in - newest_out) * 1e-3;
    ++batches;
    lag_sum_ms += lag_ms;
    lag_max_ms = std::max(lag_max_ms, lag_ms);
    const double wall = seconds();
    fmt::print(stderr,
               "stats: batch {}: {} events classified, {} written in all; input at t = {} us, "
               "output at t = {} us, lag {:.1f} ms; {:.0f} events/s\n",
               batches, d.size(), events_out, newest_in, newest_out, lag_ms,
               wall > 0 ? double(events_in) / wall : 0.0);
    std::fflush(stderr);
  }
  void summary(uint64_t events_in, uint64_t events_out, const SampleSize& largest) const {
    if (!enabled) return;
    const double wall = seconds();
    fmt::print(stderr,
               "stats: {} events in, {} out in {:.3f} s ({:.0f} events/s); {} batches, lag mean "
               "{:.1f} ms, max {:.1f} ms (event time)\n",
               events_in, events_out, wall, wall > 0 ? double(events_in) / wall : 0.0, batches,
               batches ? lag_sum_ms / double(batches) : 0.0, lag_max_ms);
    if (largest.window >= 0)
      fmt::print(stderr,
                 "stats: largest sample: window {}, {} events, {} network points (memory grows "
                 "with it)\n",
                 largest.window, largest.events, largest.network_points);
  }
  double seconds() const {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  }
};

/// Streaming sink: events whose labels are final go to the output (and the side file).
struct Sink {
  std::unique_ptr<EventWriter> out, probs;
  std::string emit;
  uint64_t written = 0, seen = 0;
  // Confusion counts against the input's labels, where it has them.
  Confusion scores;

  void put(const DerainedEvents& d) {
    if (d.size() == 0) return;
    if (d.events.has_labels()) scores += confusion(d.events.label, d.rain);
    seen += d.size();
    EventBuffer labelled;  // built only where it is written
    if (probs || emit == "all") labelled = d.labelled();
    if (probs) probs->write(labelled);
    // The input's labels stay out of a derained (or rain) stream.
    const EventBuffer sel = emit == "all" ? std::move(labelled) : d.predicted_as(emit == "rain");
    written += sel.size();
    out->write(sel);
  }
};

}  // namespace

void register_derain(CLI::App& app, Command& run) {
  auto* cmd = app.add_subcommand("derain", "remove rain (or snow) events with PRE-Mamba");
  auto f = std::make_shared<DerainFlags>();
  cmd->add_option("IN", f->src,
                  "input event file; - reads standard input (evt2, evt3, dat, aedat4 or text, "
                  "told by --format or by the first bytes)")
      ->required();
  cmd->add_option("OUT", f->dst,
                  "output event file (format by extension, or --to); - writes standard output "
                  "(--to evt2, evt3, dat, aedat4 or text), flushed as each window is classified")
      ->required();
  cmd->add_option("--model,-m", f->model,
                  "checkpoint (.pth); default: the shipped models/premamba_sim.pth (trained on "
                  "premamba simulate), or the official synthetic weights");
  f->in.add_to(*cmd);
  cmd->add_option("--window", f->window, "window length (the model was trained on 100 ms)")
      ->capture_default_str();
  cmd->add_option("--origin", f->origin,
                  "start of the first window: 'first' (the first event's time) or a timestamp "
                  "(us, or with a unit: 0, 1.5s)")
      ->capture_default_str();
  cmd->add_option("--windows", f->windows, "windows per sample: the current one and n-1 before it")
      ->capture_default_str();
  cmd->add_option(
         "--mode", f->mode,
         "sliding: a sample (the current window and n - 1 before it) per pass, every --stride "
         "windows (--stride 1: every window the current window of its own sample, the official "
         "evaluation); chunked: groups of n windows, each event classified once (n times "
         "cheaper than --stride 1)")
      ->capture_default_str();
  auto* stride_opt = cmd->add_option(
      "--stride", f->stride,
      "sliding mode: one network pass every k windows classifies the newest k of its "
      "sample, each keeping at least n - k windows of context (k times cheaper than "
      "k = 1, the official evaluation); 1..n, default 2 (measured within 0.01 DA of "
      "k = 1, docs/results.md)");
  auto* threshold_opt = cmd->add_option(
      "--threshold", f->threshold,
      "rain when the rain probability exceeds this; default: the model's calibrated threshold "
      "(premamba calibrate, shown by model-info), else 0.5");
  add_threshold_rule_option(*cmd, f->threshold_rule);
  cmd->add_option("--emit", f->emit,
                  "background (derained stream), rain, or all (with predicted labels)")
      ->capture_default_str();
  cmd->add_option(
      "--probabilities", f->probabilities,
      "also write every event with its rain probability and predicted label (.npy/.npz/.h5/.txt)");
  cmd->add_option("--to", f->to, "output format")->capture_default_str();
  cmd->add_option("--seed", f->seed, "seed of the voxel picks and order permutations")
      ->capture_default_str();
  cmd->add_option("--max-points", f->max_points,
                  "refuse (with an error naming the window) a sample of more events than this, "
                  "rather than run out of memory: about 0.6 KB per event")
      ->capture_default_str();
  cmd->add_flag("-q,--quiet", f->quiet, "no progress line");
  cmd->add_flag("--profile", f->profile, "print the time spent per stage");
  cmd->add_flag("--stats", f->stats,
                "print to stderr, per output batch, the lag of the written events behind the "
                "newest input event and the events/s so far, and a summary at the end");
  cmd->callback([f, stride_opt, threshold_opt, &run] {
    const bool stride_given = stride_opt->count() > 0;
    const bool threshold_given = threshold_opt->count() > 0;
    run = [f, stride_given, threshold_given] {
      if (f->emit != "background" && f->emit != "rain" && f->emit != "all")
        throw std::invalid_argument("--emit '" + f->emit + "' (expected background, rain or all)");
      DerainerOptions dopt;
      try {
        dopt.mode = parse_context_mode(f->mode);
      } catch (const std::invalid_argument&) {
        throw std::invalid_argument("--mode '" + f->mode + "' (expected sliding or chunked)");
      }
      if (stride_given && dopt.mode != ContextMode::Sliding)
        throw std::invalid_argument("--stride applies to --mode sliding only");
      if (!stride_given) f->stride = std::min(kDefaultStride, std::max(f->windows, 1));
      dopt.windows = f->windows;
      dopt.stride = f->stride;
      dopt.window_us = parse_duration_us(f->window);
      if (f->origin != "first") dopt.origin_us = parse_duration_us(f->origin);
      if (threshold_given) dopt.threshold = f->threshold;
      dopt.threshold_rule = threshold_rule_flag(f->threshold_rule);
      dopt.seed = f->seed;
      dopt.max_points = f->max_points;
      dopt.validate();  // the ranges, before the input is opened
      stage_profile() = StageProfile{};
      stage_profile().enabled = f->profile;
      ProfileRecording profile(f->profile);
      const auto t_start = std::chrono::steady_clock::now();
      refuse_output_over_input(f->src, f->dst);
      auto reader = open_reader(f->src, f->in.options());
      dopt.geometry = reader->info().geometry;
      // The runtime network, or the LibTorch modules for --engine reference.
      const bool reference = inference_engine() == InferenceEngine::reference;
      if (reference && !reference_derainer())
        throw std::invalid_argument("--engine reference runs in premamba-torch");
      const std::unique_ptr<Derainer> owned = reference
                                                  ? reference_derainer()(f->model, dopt)
                                                  : std::make_unique<Derainer>(f->model, dopt);
      Derainer& derainer = *owned;
      WriteOptions wo;
      wo.format = parse_format(f->to);
      Sink sink;
      sink.emit = f->emit;
      Progress prog("deraining", stderr_is_terminal() && !f->quiet);
      Geometry g = dopt.geometry;
      auto open_outputs = [&](const Geometry& geom) {
        if (sink.out) return;
        sink.out = open_writer(f->dst, geom, wo);
        if (!f->probabilities.empty()) sink.probs = open_writer(f->probabilities, geom, {});
      };
      // Standard output carries the events: the reports go to stderr.
      std::FILE* report = is_standard_stream(f->dst) ? stderr : stdout;
      // A live input is read in small chunks, so that a window is classified once its events
      // are in rather than once 256 K events have arrived.
      const size_t chunk_events = is_standard_stream(f->src) ? size_t(1) << 13 : size_t(1) << 18;
      LiveStats stats;
      stats.enabled = f->stats;
      const auto put = [&](const DerainedEvents& d) {
        sink.put(d);
        stats.wrote(d, derainer.events_in(), sink.written);
      };
      EventBuffer chunk;
      while (reader->read_chunk(chunk, chunk_events)) {
        if (!g.known()) g = chunk.geometry_or_extent();  // formats without geometry
        open_outputs(g);
        stats.saw_input(chunk);
        put(derainer.push(chunk));
        prog.update(derainer.events_in(), reader->progress());
      }
      open_outputs(g.known() ? g : Geometry{1, 1});
      put(derainer.finish());
      sink.out->close();
      if (sink.probs) sink.probs->close();
      prog.done(sink.seen);
      stats.summary(derainer.events_in(), sink.written, derainer.largest_sample());
      const double wall =
          std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
      if (f->profile) {
        const StageProfile& sp = stage_profile();
        fmt::print(
            report,
            "time {:.2f} s, {:.0f} events/s; per stage (s): voxelize {:.2f}, serialize {:.2f}, "
            "kernel map {:.2f}, "
            "STDF {:.2f}, cpe (sparse conv) {:.2f}, MS3M {:.2f}, MLP {:.2f}, pool {:.2f}, unpool "
            "{:.2f}, head {:.2f}\n",
            wall, double(sink.seen) / wall, sp.voxelize, sp.serialize, sp.kernel_map, sp.stdf,
            sp.cpe, sp.mssm, sp.mlp, sp.pool, sp.unpool, sp.head);
        if (sp.block > 0)
          fmt::print(report, "fused blocks (cpe + MS3M + MLP) {:.2f} s\n", sp.block);
        fmt::print(
            report,
            "engine {} ({}), {} threads; {:.2f} GFLOP counted, {:.2f} GFLOP/s of wall time\n",
            to_string(inference_engine()), simd_level(), omp_get_max_threads(),
            profile.flops.total() * 1e-9, profile.flops.total() * 1e-9 / wall);
        print_op_profile(profile.ops, report);
      }
      if (!f->quiet) {
        const char* whose = threshold_given              ? ""
                            : derainer.model_threshold() ? ", the model's calibrated one"
                                                         : ", the default";
        fmt::print(report, "{} events in, {} events out ({} emitted; threshold {}{}{}) -> {}\n",
                   sink.seen, sink.written, f->emit, derainer.threshold(), whose,
                   derainer.threshold_rule() == ThresholdRule::Adaptive ? ", adaptive" : "",
                   f->dst);
        print_label_scores(sink.scores, report);
      }
      return 0;
    };
  });
}

}  // namespace premamba::cli
