// premamba model-info M: what a checkpoint holds and whether it fits the network.
#include <fmt/format.h>

#include "cli/common.hpp"
#include "premamba/checkpoint.hpp"
#include "premamba/model.hpp"

namespace premamba::cli {

void register_model_info(CLI::App& app, Command& run) {
  auto* cmd = app.add_subcommand("model-info", "describe a PRE-Mamba checkpoint");
  auto path = std::make_shared<std::string>();
  cmd->add_option("MODEL", *path, "checkpoint (.pth)")->required();
  cmd->callback([path, &run] {
    run = [path] {
      const Checkpoint ck = load_checkpoint(*path);
      fmt::print("file        {}\n", *path);
      fmt::print("epoch       {}\n", ck.epoch);
      fmt::print("tensors     {}\n", ck.state_dict.size());
      fmt::print("parameters  {} ({:.2f} K; the paper: 264.63 K)\n", ck.parameter_count(),
                 double(ck.parameter_count()) / 1e3);
      PreMamba model;
      try {
        load_into(*model, ck);
        fmt::print("fits        configs/event_rain/PRE_Mamba.py (synthetic config)\n");
      } catch (const std::invalid_argument& e) {
        fmt::print("fits        NO: {}\n", e.what());
        return 1;
      }
      return 0;
    };
  });
}

}  // namespace premamba::cli
