// premamba train: trains PRE-Mamba on EventRain-27K layouts (or `premamba simulate` output) with
// the official recipe; a JSON config mirrors the official one, flags override it.
#include <fmt/format.h>

#include <fstream>
#include <sstream>

#include "cli/app.hpp"
#include "cli/model_flags.hpp"
#include "premamba/train.hpp"

namespace premamba::cli {

namespace {

struct TrainFlags {
  std::string config;
  std::vector<std::string> sets, data, val;
  std::string out, finetune, master, split, val_split;
  int64_t epochs = 0, batch = 0, max_steps = -1, point_max = -1, accumulate = 0, eval_every = -1;
  int64_t seed = -1;
  int world_size = 0, rank = -1;
  double lr = 0;
  bool resume = false, quiet = false, print_config = false, profile = false;
};

std::vector<std::string> split_list(const std::vector<std::string>& in) {
  std::vector<std::string> out;
  for (const std::string& s : in) {
    std::stringstream ss(s);
    for (std::string part; std::getline(ss, part, ',');)
      if (!part.empty()) out.push_back(part);
  }
  return out;
}

}  // namespace

void register_train(CLI::App& app, Command& run) {
  auto f = std::make_shared<TrainFlags>();
  CLI::App* cmd = app.add_subcommand("train", handed_over_summary("train"));
  cmd->add_option("--config,-c", f->config, "JSON config (see `premamba train --print-config`)");
  cmd->add_option("--set", f->sets,
                  "override a config field: key=value (e.g. loss.lovasz_weight=1)");
  cmd->add_option("--data,-d", f->data, "training dataset root(s), comma-separated or repeated");
  cmd->add_option("--val", f->val, "validation dataset root(s)");
  cmd->add_option("--split", f->split, "split of the training roots (train, all, 5mm,50mm, ...)");
  cmd->add_option("--val-split", f->val_split, "split of the validation roots");
  cmd->add_option("--out,-o", f->out, "output folder (model/, log.jsonl, curves.png)");
  cmd->add_option("--epochs", f->epochs, "epochs");
  cmd->add_option("--batch-size", f->batch, "global batch size (all ranks)");
  cmd->add_option("--accumulate", f->accumulate,
                  "shards per step and process (gradient accumulation)");
  cmd->add_option("--lr", f->lr, "peak learning rate of the non-block parameters");
  cmd->add_option("--max-steps", f->max_steps, "stop after this many steps (0: no limit)");
  cmd->add_option("--point-max", f->point_max,
                  "cap on points per sample after SphereCrop (0: none)");
  cmd->add_option("--eval-every", f->eval_every, "epochs between validations (0: never)");
  cmd->add_option("--seed", f->seed, "seed of initialisation, sampling and augmentation");
  cmd->add_flag("--resume", f->resume, "continue from <out>/model/model_last.pth");
  cmd->add_option("--finetune", f->finetune, "start from these weights (e.g. the official .pth)");
  cmd->add_option("--world-size", f->world_size, "data-parallel processes");
  cmd->add_option("--rank", f->rank, "this process's rank");
  cmd->add_option("--master", f->master, "rank 0's host:port (TCP rendezvous)");
  cmd->add_flag("-q,--quiet", f->quiet, "no progress lines");
  cmd->add_flag("--profile", f->profile,
                "print the wall time of each forward / backward op summed over the run");
  cmd->add_flag("--print-config", f->print_config, "print the resulting config as JSON and exit");
  cmd->callback([f, &run] {
    run = [f]() -> int {
      TrainConfig c;
      if (!f->config.empty()) {
        std::ifstream in(f->config);
        if (!in) throw std::invalid_argument(f->config + ": cannot open the config file");
        std::stringstream ss;
        ss << in.rdbuf();
        c = config_from_json(ss.str(), f->config);
      }
      for (const std::string& s : f->sets) config_set(c, s);
      if (!f->data.empty()) c.train_roots = split_list(f->data);
      if (!f->val.empty()) c.val_roots = split_list(f->val);
      if (!f->split.empty()) c.train_split = f->split;
      if (!f->val_split.empty()) c.val_split = f->val_split;
      if (!f->out.empty()) c.out_dir = f->out;
      if (f->epochs > 0) c.epochs = f->epochs;
      if (f->batch > 0) c.batch_size = f->batch;
      if (f->accumulate > 0) c.accumulate = f->accumulate;
      if (f->lr > 0) c.lr = f->lr;
      if (f->max_steps >= 0) c.max_steps = f->max_steps;
      if (f->point_max >= 0) c.augment.point_max = f->point_max;
      if (f->eval_every >= 0) c.eval_every = f->eval_every;
      if (f->seed >= 0) c.seed = f->seed;
      if (f->resume) c.resume = true;
      if (!f->finetune.empty()) c.finetune = f->finetune;
      if (f->world_size > 0) c.world_size = f->world_size;
      if (f->rank >= 0) c.rank = f->rank;
      if (!f->master.empty()) c.master = f->master;
      if (f->quiet) c.progress = false;
      // Re-validate the combination (world size, batch, rank) after the overrides.
      c = config_from_json(config_to_json(c), "train options");
      if (f->print_config) {
        fmt::print("{}\n", config_to_json(c));
        return 0;
      }
      Trainer t(c);
      t.on_progress = [](const std::string& line) { fmt::print(stderr, "{}", line); };
      ProfileRecording profile(f->profile);
      t.run();
      if (f->profile) print_op_profile(profile.ops);
      if (c.rank == 0 && !f->quiet)
        fmt::print("trained {} steps; checkpoints in {}/model\n", t.global_step(), c.out_dir);
      return 0;
    };
  });
}

}  // namespace premamba::cli
