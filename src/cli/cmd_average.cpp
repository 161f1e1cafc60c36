// premamba average IN... --out OUT: the weighted mean of checkpoints of one model (a model
// soup), to be calibrated before use.
#include <fmt/format.h>

#include "cli/app.hpp"
#include "cli/model_flags.hpp"
#include "premamba/checkpoint.hpp"

namespace premamba::cli {

namespace {

struct AverageFlags {
  std::vector<std::string> in;
  std::string out, weights;
};

}  // namespace

void register_average(CLI::App& app, Command& run) {
  auto* cmd = app.add_subcommand("average", handed_over_summary("average"));
  auto f = std::make_shared<AverageFlags>();
  cmd->add_option("IN", f->in, "checkpoints of one model (two or more .pth)")->required();
  cmd->add_option("--out,-o", f->out, "the averaged checkpoint to write (.pth)")->required();
  cmd->add_option("--weights", f->weights,
                  "comma-separated weights, one per checkpoint (default: equal)");
  cmd->callback([f, &run] {
    run = [f] {
      for (const std::string& in : f->in) refuse_output_over_input(in, f->out);
      const std::vector<double> weights =
          f->weights.empty() ? std::vector<double>() : parse_numbers(f->weights, "--weights");
      const TrainingCheckpoint avg = average_checkpoints(f->in, weights);
      save_checkpoint(f->out, avg);
      int64_t params = 0;
      for (const auto& [key, t] : avg.state_dict)
        if (t.is_floating_point()) params += t.numel();
      fmt::print(
          "averaged {} checkpoints ({} tensors, {} values) -> {}\n"
          "it has no calibrated threshold: run premamba calibrate on validation data\n",
          f->in.size(), avg.state_dict.size(), params, f->out);
      return 0;
    };
  });
}

}  // namespace premamba::cli
