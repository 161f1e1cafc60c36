// premamba model-info M: what a checkpoint holds, whether it fits the network, and the FLOPs of
// the test protocol measured by counting in the ops on a sample (a file, or the toy scene).
#include <fmt/format.h>

#include <chrono>
#include <random>

#include "cli/app.hpp"
#include "cli/model_flags.hpp"
#include "premamba/checkpoint.hpp"
#include "premamba/flops.hpp"
#include "premamba/pre_mamba.hpp"
#include "premamba/test_protocol.hpp"
#include "premamba/toy_scene.hpp"

namespace premamba::cli {

namespace {

struct ModelInfoFlags {
  InputFlags in;
  std::string path, input, window = "100ms";
  int windows = 5;
  uint64_t seed = 0;
  bool no_flops = false;
};

/// The first `n` windows of the input (the toy scene when no input is given).
std::vector<Window> first_windows(const ModelInfoFlags& f, int64_t window_us, std::string& what) {
  Windower windower(window_us);
  std::vector<Window> out;
  auto drain = [&] {
    Window w;
    while (int(out.size()) < f.windows && windower.pop(w)) out.push_back(std::move(w));
  };
  if (f.input.empty()) {
    ToySceneOptions o;
    o.duration_us = window_us * f.windows;
    windower.push(toy_rain_scene(o));
    what = fmt::format("the toy rain scene ({}x{})", o.geometry.width, o.geometry.height);
  } else {
    auto reader = open_reader(f.input, f.in.options());
    EventBuffer chunk;
    while (int(out.size()) < f.windows && reader->read_chunk(chunk, size_t(1) << 18)) {
      windower.push(chunk);
      drain();
    }
    what = f.input;
  }
  windower.finish();
  drain();
  return out;
}

}  // namespace

void register_model_info(CLI::App& app, Command& run) {
  auto* cmd = app.add_subcommand("model-info", handed_over_summary("model-info"));
  auto f = std::make_shared<ModelInfoFlags>();
  cmd->add_option("MODEL", f->path, "checkpoint (.pth)")->required();
  cmd->add_option("--input", f->input,
                  "recording whose first windows make the sample (default: the toy rain scene)");
  f->in.add_to(*cmd);
  cmd->add_option("--window", f->window, "window length")->capture_default_str();
  cmd->add_option("--windows", f->windows, "windows per sample")->capture_default_str();
  cmd->add_option("--seed", f->seed, "seed of the voxel picks and order permutation")
      ->capture_default_str();
  cmd->add_flag("--no-flops", f->no_flops, "only describe the checkpoint");
  cmd->callback([f, &run] {
    run = [f] {
      if (f->windows < 1 || f->windows > 64)
        throw std::invalid_argument("--windows must be in 1..64");
      const Checkpoint ck = load_checkpoint(f->path);
      fmt::print("file        {}\n", f->path);
      fmt::print("epoch       {}\n", ck.epoch);
      fmt::print("tensors     {}\n", ck.state_dict.size());
      fmt::print("parameters  {} ({:.2f} K; the paper: 264.63 K)\n", ck.parameter_count(),
                 double(ck.parameter_count()) / 1e3);
      if (ck.threshold)
        fmt::print(
            "threshold   {} (calibrated: derain's default for this model)\n"
            "rule        {}\n",
            *ck.threshold, to_string(ck.threshold_rule));
      else
        fmt::print("threshold   none calibrated (derain uses 0.5)\n");
      PreMamba model;
      try {
        load_into(*model, ck);
        fmt::print("fits        configs/event_rain/PRE_Mamba.py (synthetic config)\n");
      } catch (const std::invalid_argument& e) {
        fmt::print("fits        NO: {}\n", e.what());
        return 1;
      }
      if (f->no_flops) return 0;
      model->eval();
      torch::NoGradGuard no_grad;
      std::string what;
      const std::vector<Window> windows = first_windows(*f, parse_duration_us(f->window), what);
      if (windows.empty()) throw std::invalid_argument(what + ": no events");
      std::vector<const Window*> newest_first;
      for (auto it = windows.rbegin(); it != windows.rend(); ++it) newest_first.push_back(&*it);
      const Sample s = make_sample(newest_first);
      std::mt19937_64 rng(f->seed);
      OrderPermutation perm;
      perm.rng = &rng;
      FlopCount fc;
      int64_t points = 0;
      const auto t0 = std::chrono::steady_clock::now();
      SamplePrediction pr;
      {
        FlopScope scope(fc);
        pr = predict_sample(model, s, TestProtocolOptions{}, rng, perm, &points);
      }
      const double secs =
          std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      const double n = double(s.size()), total = fc.total();
      fmt::print(
          "sample      {}: {} windows of {}, {} events; the test protocol kept {} and ran {} "
          "fragments, {} network points in all\n",
          what, windows.size(), f->window, s.size(), pr.presampled, pr.fragments, points);
      fmt::print("FLOPs       {:.3f} G in all ({:.3f} G multiply-adds), {:.2f} s on {} threads\n",
                 total / 1e9, fc.macs / 1e9, secs, torch::get_num_threads());
      const auto per_100k = [](double v, double count) { return v / count * 1e5 / 1e9; };
      fmt::print("            {:.2f} GFLOPs per 100K events ({:.2f} GMACs; the paper: 6.23)\n",
                 per_100k(total, n), per_100k(fc.macs, n));
      fmt::print(
          "            {:.2f} GFLOPs per 100K network points ({:.2f} GMACs, of which "
          "Linear and Conv1d layers {:.2f})\n",
          per_100k(total, double(points)), per_100k(fc.macs, double(points)),
          per_100k(fc.dense_macs, double(points)));
      fmt::print(
          "by kind     linear {:.1f} %, conv1d {:.1f} %, sparse conv {:.1f} %, selective scan "
          "{:.1f} %, norms {:.1f} %, element-wise {:.1f} %\n",
          100 * fc.linear / total, 100 * fc.conv1d / total, 100 * fc.sparse_conv / total,
          100 * fc.scan / total, 100 * fc.norm / total, 100 * fc.elementwise / total);
      return 0;
    };
  });
}

}  // namespace premamba::cli
