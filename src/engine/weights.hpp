// Named float32 weights as the engine packs them, without LibTorch: the LibTorch modules hand
// theirs over through fused_torch.hpp (ModuleWeights), the runtime from the checkpoint's arrays.
// Names are the state-dict names relative to a prefix ("attn.mamba.in_proj.weight").
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

namespace premamba::engine {

/// A contiguous row-major float32 array owned elsewhere.
struct WeightView {
  const float* data = nullptr;
  std::vector<int64_t> shape;
  int64_t numel() const;
};

std::string shape_string(const std::vector<int64_t>& shape);  // "[16, 4, 3]"

class WeightSource {
 public:
  virtual ~WeightSource() = default;
  /// The array `name`; nullptr data when there is none.
  virtual WeightView find(const std::string& name) const = 0;
  /// What errors call `name` (its full state-dict name).
  virtual std::string full_name(const std::string& name) const { return name; }
  /// The array `name` of shape `shape`. Throws std::invalid_argument naming the key and the
  /// shapes when it is missing or of another shape.
  WeightView get(const std::string& name, const std::vector<int64_t>& shape) const;
  /// The array `name` of rank `rank` (its sizes read by the caller); throws as get().
  WeightView get_rank(const std::string& name, size_t rank) const;
};

/// Weights held by value (the runtime's checkpoint, tests).
class OwnedWeights final : public WeightSource {
 public:
  void put(const std::string& name, std::vector<int64_t> shape, std::vector<float> values);
  WeightView find(const std::string& name) const override;
  size_t size() const { return arrays_.size(); }

 private:
  struct Array {
    std::vector<int64_t> shape;
    std::vector<float> values;
  };
  std::map<std::string, Array> arrays_;
};

/// Another source's weights under `prefix` (a block of the model: "backbone.enc.enc0.block0.").
class PrefixedWeights final : public WeightSource {
 public:
  PrefixedWeights(const WeightSource& base, std::string prefix)
      : base_(base), prefix_(std::move(prefix)) {}
  WeightView find(const std::string& name) const override { return base_.find(prefix_ + name); }
  std::string full_name(const std::string& name) const override {
    return base_.full_name(prefix_ + name);
  }

 private:
  const WeightSource& base_;
  std::string prefix_;
};

}  // namespace premamba::engine
