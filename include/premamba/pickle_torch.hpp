// Tensors of the pickle tree (pickle_value.hpp's Arrays) to and from LibTorch.
#pragma once

#include <torch/torch.h>

#include "premamba/pickle_value.hpp"

namespace premamba::pickle {

/// A new tensor holding the array's elements (Unsupported: std::invalid_argument).
torch::Tensor to_tensor(const Array& a);
/// A contiguous CPU copy of t (detached); a dtype without a torch storage type here (complex,
/// quantized) becomes an Unsupported array that the writer refuses naming the element.
Array to_array(const torch::Tensor& t);
/// Kind::Tensor of to_array(t); throws std::invalid_argument for an undefined tensor.
ValuePtr tensor(const torch::Tensor& t);
/// to_tensor(v.as_array()).
torch::Tensor as_tensor(const Value& v);

}  // namespace premamba::pickle
