// premamba derain IN OUT --model M: classify every event of a recording as rain or background
// with PRE-Mamba and write the background (or rain, or all with labels) events.
#include <fmt/format.h>

#include <algorithm>
#include <cassert>
#include <chrono>
#include <optional>
#include <random>

#include "cli/common.hpp"
#include "premamba/checkpoint.hpp"
#include "premamba/derain.hpp"
#include "premamba/engine.hpp"
#include "premamba/profile.hpp"

namespace premamba::cli {

namespace {

// Sliding mode's default stride: one pass every 2 windows costs half of the official one pass
// per window and stayed within 0.01 DA of it on 32-window recordings (docs/results.md).
constexpr int kDefaultStride = 2;

struct DerainFlags {
  InputFlags in;
  std::string src, dst, model, emit = "background", mode = "sliding", probabilities, to = "auto";
  std::string window = "100ms", origin = "first";
  int windows = 5;
  int stride = kDefaultStride;  // sliding: one pass every `stride` windows, for the newest
  double threshold = 0.5;
  uint64_t seed = 0;
  bool quiet = false, profile = false;
};

/// Streaming sink: events of classified windows go to the output (and the side file).
struct Sink {
  std::unique_ptr<EventWriter> out, probs;
  std::string emit;
  double threshold;
  uint64_t written = 0, seen = 0;
  // Confusion counts against the input's labels, where it has them (current-window events).
  Confusion scores;

  void put(const EventBuffer& ev, const std::vector<float>& prob) {
    std::vector<uint8_t> keep(ev.size()), removed(ev.size());
    EventBuffer labelled = ev;
    labelled.prob = prob;
    labelled.label.resize(ev.size());
    for (size_t i = 0; i < ev.size(); ++i) {
      const bool rain = prob[i] > threshold;
      labelled.label[i] = rain ? kLabelRain : kLabelBackground;
      keep[i] = emit == "all" || (emit == "rain") == rain;
      removed[i] = rain;
    }
    if (ev.has_labels()) scores += confusion(ev.label, removed);
    seen += ev.size();
    if (probs) probs->write(labelled);
    EventBuffer sel = emit == "all" ? labelled : ev.select(keep);
    if (emit != "all") sel.label.clear();  // the input's labels stay out of the output stream
    written += sel.size();
    out->write(sel);
  }
};

}  // namespace

void register_derain(CLI::App& app, Command& run) {
  auto* cmd = app.add_subcommand("derain", "remove rain (or snow) events with PRE-Mamba");
  auto f = std::make_shared<DerainFlags>();
  cmd->add_option("IN", f->src, "input event file")->required();
  cmd->add_option("OUT", f->dst, "output event file (format by extension, or --to)")->required();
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
  cmd->add_option("--threshold", f->threshold, "rain when the rain probability exceeds this")
      ->capture_default_str();
  cmd->add_option("--emit", f->emit,
                  "background (derained stream), rain, or all (with predicted labels)")
      ->capture_default_str();
  cmd->add_option(
      "--probabilities", f->probabilities,
      "also write every event with its rain probability and predicted label (.npy/.npz/.h5/.txt)");
  cmd->add_option("--to", f->to, "output format")->capture_default_str();
  cmd->add_option("--seed", f->seed, "seed of the voxel picks and order permutations")
      ->capture_default_str();
  cmd->add_flag("-q,--quiet", f->quiet, "no progress line");
  cmd->add_flag("--profile", f->profile, "print the time spent per stage");
  cmd->callback([f, stride_opt, &run] {
    const bool stride_given = stride_opt->count() > 0;
    run = [f, stride_given] {
      if (f->emit != "background" && f->emit != "rain" && f->emit != "all")
        throw std::invalid_argument("--emit '" + f->emit + "' (expected background, rain or all)");
      if (f->mode != "sliding" && f->mode != "chunked")
        throw std::invalid_argument("--mode '" + f->mode + "' (expected sliding or chunked)");
      if (f->windows < 1 || f->windows > 64)
        throw std::invalid_argument("--windows must be in 1..64");
      if (stride_given && f->mode != "sliding")
        throw std::invalid_argument("--stride applies to --mode sliding only");
      if (!stride_given) f->stride = std::min(kDefaultStride, f->windows);
      if (f->stride < 1 || f->stride > f->windows)
        throw std::invalid_argument("--stride " + std::to_string(f->stride) + " (expected 1..n = " +
                                    std::to_string(f->windows) + ", the windows per sample)");
      const int64_t window_us = parse_duration_us(f->window);
      stage_profile() = StageProfile{};
      stage_profile().enabled = f->profile;
      OpProfile ops;
      FlopCount flop_count;
      std::optional<OpProfileScope> op_scope;
      std::optional<FlopScope> flop_scope;
      if (f->profile) {
        op_scope.emplace(ops);
        flop_scope.emplace(flop_count);
      }
      const auto t_start = std::chrono::steady_clock::now();
      if (f->model.empty()) f->model = default_model_path();
      const Checkpoint ck = load_checkpoint(f->model);
      PreMamba model;
      load_into(*model, ck);
      model->eval();
      torch::NoGradGuard no_grad;

      auto reader = open_reader(f->src, f->in.options());
      Geometry g = reader->info().geometry;
      WriteOptions wo;
      wo.format = parse_format(f->to);
      Sink sink;
      sink.emit = f->emit;
      sink.threshold = f->threshold;
      std::mt19937_64 rng(f->seed);
      OrderPermutation perm;
      perm.rng = &rng;
      TestProtocolOptions topt;
      std::optional<int64_t> origin;
      if (f->origin != "first") origin = parse_duration_us(f->origin);
      Windower windower(window_us, origin);
      SampleBuilder builder(f->windows);
      std::vector<Window> group;  // chunked mode
      Progress prog("deraining", stderr_is_terminal() && !f->quiet);
      uint64_t done = 0;

      auto open_outputs = [&](const Geometry& geom) {
        if (sink.out) return;
        sink.out = open_writer(f->dst, geom, wo);
        if (!f->probabilities.empty()) sink.probs = open_writer(f->probabilities, geom, {});
      };
      // Sliding: every window enters the sample history; a pass runs when `stride` windows are
      // pending (and at the end for the rest) and classifies them: they are the newest points
      // of the newest sample, positions 0 .. pending - 1 (newest first), with pending <= n.
      std::vector<EventBuffer> pending;  // oldest first
      std::optional<Sample> newest;
      auto classify_pending = [&]() {
        if (pending.empty()) return;
        const SamplePrediction pr = predict_sample(model, *newest, topt, rng, perm);
        for (size_t i = 0; i < pending.size(); ++i) {  // oldest first
          const size_t k = pending.size() - 1 - i;     // its position in the sample
          assert(newest->offsets[k + 1] - newest->offsets[k] == int64_t(pending[i].size()));
          std::vector<float> prob(pr.rain_probability.begin() + newest->offsets[k],
                                  pr.rain_probability.begin() + newest->offsets[k + 1]);
          sink.put(pending[i], prob);
        }
        pending.clear();
      };
      auto classify_sliding = [&](Window w) {
        pending.push_back(w.events);
        newest = builder.push(std::move(w));
        if (int(pending.size()) == f->stride) classify_pending();
      };
      auto classify_group = [&]() {
        if (group.empty()) return;
        std::vector<const Window*> ws;
        for (auto it = group.rbegin(); it != group.rend(); ++it)
          ws.push_back(&*it);  // newest first
        const Sample s = make_sample(ws);
        const SamplePrediction pr = predict_sample(model, s, topt, rng, perm);
        for (const Window& w : group) {  // oldest first: tn = group.size() - 1 - position
          const size_t tn = size_t(&w - &group.front());
          const size_t k = group.size() - 1 - tn;
          std::vector<float> prob(pr.rain_probability.begin() + s.offsets[k],
                                  pr.rain_probability.begin() + s.offsets[k + 1]);
          sink.put(w.events, prob);
        }
        group.clear();
      };
      auto drain = [&]() {
        Window w;
        while (windower.pop(w)) {
          if (!w.events.geometry.known()) w.events.geometry = g;
          done += w.events.size();
          if (f->mode == "sliding") {
            classify_sliding(std::move(w));
          } else {
            group.push_back(std::move(w));
            if (int(group.size()) == f->windows) classify_group();
          }
          prog.update(done, reader->progress());
        }
      };
      EventBuffer chunk;
      while (reader->read_chunk(chunk, size_t(1) << 18)) {
        if (!g.known()) g = chunk.geometry_or_extent();  // formats without geometry
        open_outputs(g);
        windower.push(chunk);
        drain();
      }
      windower.finish();
      open_outputs(g.known() ? g : Geometry{1, 1});
      drain();
      classify_pending();
      classify_group();
      sink.out->close();
      if (sink.probs) sink.probs->close();
      prog.done(done);
      const double wall =
          std::chrono::duration<double>(std::chrono::steady_clock::now() - t_start).count();
      if (f->profile) {
        const StageProfile& sp = stage_profile();
        fmt::print(
            "time {:.2f} s, {:.0f} events/s; per stage (s): voxelise {:.2f}, serialise {:.2f}, "
            "kernel map {:.2f}, "
            "STDF {:.2f}, cpe (sparse conv) {:.2f}, MS3M {:.2f}, MLP {:.2f}, pool {:.2f}, unpool "
            "{:.2f}, head {:.2f}\n",
            wall, double(sink.seen) / wall, sp.voxelise, sp.serialise, sp.kernel_map, sp.stdf,
            sp.cpe, sp.mssm, sp.mlp, sp.pool, sp.unpool, sp.head);
        if (sp.block > 0) fmt::print("fused blocks (cpe + MS3M + MLP) {:.2f} s\n", sp.block);
        fmt::print(
            "engine {} ({}), {} threads; {:.2f} GFLOP counted, {:.2f} GFLOP/s of wall time\n",
            to_string(inference_engine()), simd_level(), torch::get_num_threads(),
            flop_count.total() * 1e-9, flop_count.total() * 1e-9 / wall);
        print_op_profile(ops);
      }
      if (!f->quiet) {
        fmt::print("{} events in, {} events out ({} emitted) -> {}\n", sink.seen, sink.written,
                   f->emit, f->dst);
        print_label_scores(sink.scores);
      }
      return 0;
    };
  });
}

}  // namespace premamba::cli
