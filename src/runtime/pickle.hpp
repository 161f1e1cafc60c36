// A minimal Python pickle reader for PyTorch checkpoints (`torch.save`'s data.pkl, protocol 2):
// enough of the pickle machine to rebuild dicts, lists, tuples, numbers, strings, tensors
// (torch._utils._rebuild_tensor_v2 / _rebuild_parameter over the archive's storages) and to keep
// any other object (optimizer, scheduler, numpy scalars) as an opaque value; and the writer
// (protocol 2, the opcodes torch.save emits) for the same tree.
#pragma once

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "premamba/pickle_value.hpp"

namespace premamba::pickle {

/// Loads storage `key` (the persistent id's third field) as a flat array of `numel` `dtype`s.
using StorageLoader =
    std::function<ArrayPtr(const std::string& key, DType dtype, int64_t numel)>;

/// Runs the pickle program `bytes`. `file` names it in errors (FormatError with the byte offset).
ValuePtr unpickle(const std::vector<uint8_t>& bytes, const std::string& file,
                  const StorageLoader& load_storage);

/// A pickle program and the storages its tensors refer to (key "0", "1", ... in order of
/// appearance; each an array whose bytes go to <archive>/data/<key>).
struct Pickled {
  std::vector<uint8_t> program;
  std::vector<std::pair<std::string, ArrayPtr>> storages;
};

/// Writes `root` as torch.save does (protocol 2). Tensors become _rebuild_tensor_v2 over a
/// contiguous CPU copy. Throws std::invalid_argument naming the offending element's path in the
/// tree ("root['optimizer']['state'][3]") for what Python could not load: a cycle, an unhashable
/// dict key, a bare storage, invalid UTF-8, an unsupported tensor dtype.
Pickled dump(const Value& root);

}  // namespace premamba::pickle
