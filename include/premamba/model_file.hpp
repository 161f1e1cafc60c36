// PyTorch checkpoints (`torch.save` zip archives: data.pkl + data/<key> storages) read and
// written without LibTorch: the value tree (pickle_value.hpp) and the model part of a file, its
// state dict as arrays with the calibrated threshold. checkpoint.hpp builds the LibTorch
// Checkpoint on top; the runtime loads its weights from here.
#pragma once

#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "premamba/pickle_value.hpp"
#include "premamba/threshold.hpp"

namespace premamba {

/// The model in a checkpoint file.
struct ModelFile {
  std::string path;
  int64_t epoch = -1;  // -1 when the file has none
  /// Parameters and buffers in file order, keys without the "module." prefix.
  std::vector<std::pair<std::string, pickle::ArrayPtr>> state_dict;
  /// The rain threshold the model was calibrated for ("premamba" -> "threshold"); none: 0.5.
  std::optional<double> threshold;
  ThresholdRule threshold_rule = ThresholdRule::Fixed;  // "premamba" -> "threshold_rule"
};

/// Reads a `.pth` (ours or the official layout, or a bare state dict). Throws FormatError
/// naming the file and what is wrong: not a zip, no data.pkl, an unknown pickle opcode, a
/// storage missing from the archive or of the wrong size, no state_dict, a bad threshold.
ModelFile read_model_file(const std::string& path);
/// The same checks and fields on a tree already read (from load_pickle).
ModelFile model_file_from_root(const std::string& path, const pickle::ValuePtr& root);
/// The state dict `sd` (a dict of str -> tensor) as arrays, "module." removed; FormatError
/// naming the entry otherwise.
std::vector<std::pair<std::string, pickle::ArrayPtr>> state_dict_arrays(const std::string& path,
                                                                        const pickle::Value& sd);

/// Any value tree as a torch.save archive named `archive` inside the zip (written through a
/// temporary renamed into place), and its reverse (what torch.load would return, tensors as
/// arrays, unknown objects kept opaque).
void save_pickle(const std::string& path, const pickle::Value& root,
                 const std::string& archive = "archive");
pickle::ValuePtr load_pickle(const std::string& path);
/// The archive folder inside the zip: torch.save names it after the file's stem.
std::string archive_name(const std::string& path);

}  // namespace premamba
