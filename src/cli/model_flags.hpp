// What the commands that run a model share (they link LibTorch for now: premamba-torch).
#pragma once

#include <optional>

#include "cli/common.hpp"
#include "premamba/derainer_torch.hpp"  // default_model_path, load_model
#include "premamba/evaluation.hpp"
#include "premamba/profile.hpp"

namespace premamba::cli {

/// The flags eval and calibrate share: the split, how a recording is cut into samples, the
/// windows scored, the seed, and the input flags.
struct EvalDataFlags {
  InputFlags in;
  std::string split, window = "100ms";
  int windows = 5, limit = 0;
  uint64_t seed = 0;
  explicit EvalDataFlags(std::string default_split) : split(std::move(default_split)) {}
  void add_to(CLI::App& app, const std::string& limit_help);
  void fill(EvalOptions& o) const;  // split, read, window_us, windows, limit, seed
};

// The commands of premamba-torch (the runtime binary hands them over, see cli/app.hpp).
void register_model_info(CLI::App& app, Command& run);
void register_simulate(CLI::App& app, Command& run);
void register_eval(CLI::App& app, Command& run);
void register_calibrate(CLI::App& app, Command& run);
void register_average(CLI::App& app, Command& run);
void register_train(CLI::App& app, Command& run);

}  // namespace premamba::cli
