#include "cli/model_flags.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <vector>

namespace premamba::cli {

void EvalDataFlags::add_to(CLI::App& app, const std::string& limit_help) {
  app.add_option("--split", split, "dataset split: train, val, test, all, or groups (\"5mm,50mm\")")
      ->capture_default_str();
  app.add_option("--limit", limit, limit_help)->capture_default_str();
  app.add_option("--window", window, "window length of a recording input")->capture_default_str();
  app.add_option("--windows", windows, "windows per model sample")->capture_default_str();
  app.add_option("--seed", seed, "seed of the model's voxel picks and order permutation")
      ->capture_default_str();
  in.add_to(app);
}

void EvalDataFlags::fill(EvalOptions& o) const {
  o.split = split;
  o.read = in.options();
  o.window_us = parse_duration_us(window);
  o.windows = windows;
  o.limit = limit;
  o.seed = seed;
}

}  // namespace premamba::cli
