// What the ops' autograd nodes (ops/*_autograd.cpp, mlp_train_cpu.cpp) share. Internal.
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <vector>

namespace premamba::ops::autograd_support {

// LibTorch 1.13's Function::apply cannot take undefined tensors: an absent optional input
// travels as an empty bool tensor. Real arguments are validated floating point, so the
// placeholder cannot be mistaken for one.
inline torch::Tensor placeholder_if_absent(const torch::Tensor& t) {
  return t.defined() ? t : torch::empty({0}, torch::kBool);
}
inline bool is_placeholder(const torch::Tensor& t) {
  return t.scalar_type() == torch::kBool && t.numel() == 0;
}
/// The argument as the op takes it: undefined for a placeholder.
inline torch::Tensor unless_placeholder(const torch::Tensor& t) {
  return is_placeholder(t) ? torch::Tensor() : t;
}

/// The scalar types of `ts`, for ctx->saved_data (the fused nodes compute in the input's type
/// and hand every parameter's gradient back in the parameter's own).
inline std::vector<int64_t> scalar_types(at::TensorList ts) {
  std::vector<int64_t> out;
  for (const auto& t : ts) out.push_back(int64_t(t.scalar_type()));
  return out;
}
/// grads[first + i] cast to types[i].
inline void cast_to(std::vector<torch::Tensor>& grads, const std::vector<int64_t>& types,
                    size_t first) {
  for (size_t i = 0; i < types.size(); ++i)
    grads[first + i] = grads[first + i].to(c10::ScalarType(types[i]));
}

}  // namespace premamba::ops::autograd_support
