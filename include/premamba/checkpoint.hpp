// PyTorch checkpoints (`torch.save` zip archives: data.pkl + data/<key> storages) read without
// Python: the official PRE-Mamba `.pth` files ({"epoch", "state_dict", "optimizer", "scheduler"},
// tensors saved on cuda:0, keys prefixed "module."), mapped to CPU tensors; and written in the
// same layout, so that training checkpoints of premamba load in the official Python code too.
#pragma once

#include <torch/torch.h>

#include "premamba/model_file.hpp"  // load_pickle, save_pickle, ModelFile
#include "premamba/pickle_torch.hpp"
#include "premamba/pickle_value.hpp"
#include "premamba/threshold.hpp"

#include <optional>
#include <string>
#include <utility>
#include <vector>

namespace premamba {

struct Checkpoint {
  std::string path;
  int64_t epoch = -1;  // -1 when the file has none
  /// The model's parameters and buffers in file order, keys without the "module." prefix.
  std::vector<std::pair<std::string, torch::Tensor>> state_dict;
  /// The rain threshold the model was calibrated for (`premamba calibrate`: "premamba" ->
  /// "threshold" in data.pkl); none when the file has none (then 0.5, the official argmax).
  std::optional<double> threshold;
  /// How the threshold is applied ("premamba" -> "threshold_rule"; fixed when absent).
  ThresholdRule threshold_rule = ThresholdRule::Fixed;

  const torch::Tensor* find(const std::string& key) const;
  int64_t parameter_count() const;  // elements of all floating tensors except BatchNorm stats
};

/// Copies the checkpoint tensors whose keys start with `prefix` into the parameters and buffers
/// of `module` (key = prefix + the module's own name, e.g. "backbone.embedding." +
/// "stem.0.weight"). Strict: a missing, unexpected or mis-shaped key throws std::invalid_argument
/// listing them all.
void load_into(torch::nn::Module& module, const Checkpoint& ck, const std::string& prefix = "",
               bool strict = true);

/// Reads a `.pth`. Throws FormatError naming the file and what is wrong: not a zip, no data.pkl,
/// an unknown pickle opcode, a storage missing from the archive or of the wrong size, no
/// state_dict. A bare state dict (torch.save(model.state_dict())) is accepted too.
Checkpoint load_checkpoint(const std::string& path);

/// Writes the model of checkpoint `in` as `out` with its calibrated threshold: epoch,
/// state_dict, best_metric_value and our "premamba" data are kept, with "premamba" ->
/// {"threshold": T, "threshold_rule": "fixed" | "adaptive", "calibration": what it was chosen
/// on} set (a bare state dict becomes
/// {"state_dict": it, "premamba": ...}). The optimizer and scheduler state are left out: the copy
/// is for inference; training resumes from the original. Throws std::invalid_argument for T
/// outside [0, 1), and what load_checkpoint / save_pickle throw.
void write_calibrated_checkpoint(const std::string& in, const std::string& out, double threshold,
                                 pickle::ValuePtr calibration,
                                 ThresholdRule rule = ThresholdRule::Fixed);

/// Everything a training run saves and resumes from. The layout is the official one
/// ({"epoch", "state_dict", "optimizer", "scheduler", "scaler", "best_metric_value"}) plus
/// "premamba" for our own resume data, so torch.load of PyTorch 1.13+ reads our files.
struct TrainingCheckpoint {
  int64_t epoch = 0;
  /// Model parameters and buffers, keys without the prefix; written as "module." + key (the
  /// official DDP-trained files' keys).
  std::vector<std::pair<std::string, torch::Tensor>> state_dict;
  /// torch.optim.AdamW.state_dict(): {"state": {param_index: {"step": tensor(float scalar),
  /// "exp_avg": T, "exp_avg_sq": T}}, "param_groups": [{"lr", "betas": (b1, b2), "eps",
  /// "weight_decay", "amsgrad", "foreach": None, "maximize", "capturable", "initial_lr",
  /// "max_lr", "min_lr", "base_momentum", "max_momentum", "params": [indices]}]}. nullptr: None.
  pickle::ValuePtr optimizer;
  /// OneCycleLR.state_dict(): {"total_steps", "_schedule_phases": [{"end_step", "start_lr",
  /// "end_lr", "start_momentum", "end_momentum"}], "cycle_momentum", "use_beta1", "base_lrs",
  /// "last_epoch", "_step_count", "verbose", "_get_lr_called_within_step", "_last_lr"}.
  pickle::ValuePtr scheduler;
  double best_metric_value = 0;
  /// Free-form resume data (RNG state, config, ...). nullptr: not written.
  pickle::ValuePtr extra;
  /// load_training_checkpoint(): the whole data.pkl tree (keys of other programs included).
  pickle::ValuePtr root;
};

/// The module's parameters then buffers (named_parameters / named_buffers order).
std::vector<std::pair<std::string, torch::Tensor>> state_dict_of(const torch::nn::Module& module);

/// Writes `ck` as torch.save would (zip: <archive>/data.pkl, <archive>/data/<key> stored and
/// 64-byte aligned, <archive>/version "3"), through a temporary file renamed into place.
/// Throws std::invalid_argument (naming path and element) for a value Python could not load,
/// IoError naming the path when writing fails.
void save_checkpoint(const std::string& path, const TrainingCheckpoint& ck);

/// Reads a training checkpoint back: epoch, state_dict (prefix "module." removed), optimizer,
/// scheduler, best_metric_value, extra (each nullptr / default when absent) and the root tree.
TrainingCheckpoint load_training_checkpoint(const std::string& path);

/// The weighted mean of the parameters of checkpoints of one model: a "model soup" (Wortsman et
/// al., ICML 2022), which for fine-tuned siblings of one parent scores like their ensemble at the
/// cost of one model. `weights` (one per path, >= 0, not all 0; empty: equal) are normalised.
/// Floating tensors (BatchNorm statistics included) are averaged in double precision and stored
/// in their own dtype; integer ones (num_batches_tracked) are taken from the first file. The
/// result has no optimizer, scheduler or threshold: calibrate it before use. epoch is the
/// highest of the inputs', extra {"averaged_from": [paths], "average_weights": [normalised]}.
/// Throws std::invalid_argument for fewer than two paths or bad weights, and naming the file and
/// key for a key that is missing, extra, or of another shape or dtype than in the first file.
TrainingCheckpoint average_checkpoints(const std::vector<std::string>& paths,
                                       const std::vector<double>& weights = {});

}  // namespace premamba
