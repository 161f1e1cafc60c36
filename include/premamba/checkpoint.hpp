// PyTorch checkpoints (`torch.save` zip archives: data.pkl + data/<key> storages) read without
// Python: the official PRE-Mamba `.pth` files ({"epoch", "state_dict", "optimizer", "scheduler"},
// tensors saved on cuda:0, keys prefixed "module."), mapped to CPU tensors.
#pragma once

#include <torch/torch.h>

#include <string>
#include <utility>
#include <vector>

namespace premamba {

struct Checkpoint {
  std::string path;
  int64_t epoch = -1;  // -1 when the file has none
  /// The model's parameters and buffers in file order, keys without the "module." prefix.
  std::vector<std::pair<std::string, torch::Tensor>> state_dict;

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

}  // namespace premamba
