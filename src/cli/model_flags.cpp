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

void print_op_profile(const OpProfile& ops, std::FILE* out) {
  double total = 0;
  for (const auto& [name, st] : ops.ops) total += st.seconds;
  std::vector<std::pair<std::string, OpStats>> rows(ops.ops.begin(), ops.ops.end());
  std::sort(rows.begin(), rows.end(),
            [](const auto& a, const auto& b) { return a.second.seconds > b.second.seconds; });
  fmt::print(out, "{:<66} {:>8} {:>6} {:>8} {:>8} {:>7} {:>6}\n", "op", "s", "%", "GFLOP",
             "GFLOP/s", "GB/s", "F/B");
  for (const auto& [name, st] : rows) {
    const double s = std::max(st.seconds, 1e-12);
    fmt::print(out, "{:<66} {:>8.3f} {:>6.1f} {:>8.3f} {:>8.2f} {:>7.2f} {:>6.2f}\n", name,
               st.seconds, 100 * st.seconds / std::max(total, 1e-12), st.flops * 1e-9,
               st.flops * 1e-9 / s, st.bytes * 1e-9 / s, st.bytes > 0 ? st.flops / st.bytes : 0.0);
  }
}

}  // namespace premamba::cli
