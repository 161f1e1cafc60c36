// A minimal Python pickle reader for PyTorch checkpoints (`torch.save`'s data.pkl, protocol 2):
// enough of the pickle machine to rebuild dicts, lists, tuples, numbers, strings, tensors
// (torch._utils._rebuild_tensor_v2 / _rebuild_parameter over the archive's storages) and to keep
// any other object (optimizer, scheduler, numpy scalars) as an opaque value.
#pragma once

#include <torch/torch.h>

#include <functional>
#include <memory>
#include <string>
#include <vector>

namespace premamba::pickle {

struct Value;
using ValuePtr = std::shared_ptr<Value>;

struct Value {
  enum class Kind {
    None,
    Bool,
    Int,
    Float,
    String,
    Bytes,
    Tuple,
    List,
    Dict,
    Global,
    Storage,
    Tensor,
    Object
  };
  Kind kind = Kind::None;
  int64_t i = 0;                // Bool, Int
  double f = 0;                 // Float
  std::string s;                // String, Bytes; Global / Object: "module.name"
  std::vector<ValuePtr> items;  // Tuple, List; Dict: key0, value0, key1, value1, ...
  torch::Tensor tensor;         // Storage (1-d, flat), Tensor
  ValuePtr args, state;         // Object: constructor arguments and BUILD state

  /// Dict lookup by string key; nullptr if absent or not a dict.
  ValuePtr get(const std::string& key) const;
  std::string describe() const;  // for error messages: "dict", "tensor [16, 2]", ...
};

/// Loads storage `key` (the persistent id's third field) as a flat tensor of `dtype`.
using StorageLoader =
    std::function<torch::Tensor(const std::string& key, torch::ScalarType dtype, int64_t numel)>;

/// Runs the pickle program `bytes`. `file` names it in errors (FormatError with the byte offset).
ValuePtr unpickle(const std::vector<uint8_t>& bytes, const std::string& file,
                  const StorageLoader& load_storage);

}  // namespace premamba::pickle
