// The value tree of a Python pickle as torch.save writes it (checkpoints): what the reader
// builds from data.pkl and what the writer turns back into one, plus a small builder API so that
// training code can put any optimizer / scheduler / resume state into a checkpoint. No LibTorch:
// tensors are Arrays (contiguous copies); pickle_torch.hpp converts them to torch::Tensor.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace premamba::pickle {

/// The element types of torch storages (torch.<T>Storage); Unsupported: a tensor of another
/// type handed to the writer (complex, quantized...), which refuses it naming the element.
enum class DType {
  Float32,
  Float64,
  Float16,
  BFloat16,
  Int64,
  Int32,
  Int16,
  Int8,
  UInt8,
  Bool,
  Unsupported
};
size_t element_size(DType d);  // 0 for Unsupported
/// The storage class without "torch." ("FloatStorage"), nullptr for Unsupported.
const char* storage_type(DType d);
/// The dtype of storage class `name` ("torch.FloatStorage"); Unsupported when unknown.
DType storage_dtype(const std::string& name);

/// A tensor as the pickle tree holds it: a contiguous row-major copy of its elements (a view is
/// copied out of its storage on reading). A storage is an Array of one dimension.
struct Array {
  DType dtype = DType::Float32;
  std::string dtype_name;      // for Unsupported: what it was ("ComplexFloat")
  std::vector<int64_t> shape;  // [] for a scalar
  std::vector<uint8_t> bytes;  // numel() * element_size(dtype)
  int64_t numel() const;
  /// Element i as a double (every dtype but Unsupported).
  double element(int64_t i) const;
  /// The elements as float32 (the runtime's weights).
  std::vector<float> to_float() const;
};
using ArrayPtr = std::shared_ptr<const Array>;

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
  std::string s;                // String (UTF-8), Bytes; Global / Object: "module.name"
  std::vector<ValuePtr> items;  // Tuple, List; Dict: key0, value0, key1, value1, ...
  bool ordered = false;         // Dict: a collections.OrderedDict (state dicts)
  ArrayPtr array;               // Storage (1-d, flat), Tensor
  ValuePtr args, state;         // Object: constructor arguments and BUILD state

  /// Dict lookup by string / integer key; nullptr if absent or not a dict.
  ValuePtr get(const std::string& key) const;
  ValuePtr get(int64_t key) const;
  /// As get() but throws std::out_of_range naming the key and what this value is.
  ValuePtr at(const std::string& key) const;
  /// Dict: replaces the value of an equal key (str / int keys) or appends; returns *this.
  Value& set(ValuePtr key, ValuePtr value);
  Value& set(const std::string& key, ValuePtr value);
  /// List: appends.
  Value& push_back(ValuePtr value);
  /// Number of items (tuple, list) or entries (dict).
  size_t size() const { return kind == Kind::Dict ? items.size() / 2 : items.size(); }

  /// Typed access; throws std::invalid_argument naming the actual kind on a mismatch.
  int64_t as_int() const;             // Int or Bool
  double as_float() const;            // Float, Int or Bool; a 1-element tensor too (AdamW "step")
  bool as_bool() const;               // Bool or Int
  const std::string& as_str() const;  // String or Bytes
  const Array& as_array() const;      // Tensor

  std::string describe() const;  // for error messages: "dict", "tensor [16, 2]", ...
};

// Builders.
ValuePtr none();
ValuePtr boolean(bool b);
ValuePtr integer(int64_t i);
ValuePtr real(double f);
ValuePtr str(std::string s);
ValuePtr bytes(std::string b);
ValuePtr tensor(Array a);  // Kind::Tensor
ValuePtr tuple(std::vector<ValuePtr> items = {});
ValuePtr list(std::vector<ValuePtr> items = {});
ValuePtr dict();
ValuePtr ordered_dict();

}  // namespace premamba::pickle
