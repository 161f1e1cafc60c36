#include "premamba/pickle_torch.hpp"

#include <cstring>
#include <stdexcept>

namespace premamba::pickle {

namespace {
torch::ScalarType scalar_type(DType d) {
  switch (d) {
    case DType::Float32: return torch::kFloat32;
    case DType::Float64: return torch::kFloat64;
    case DType::Float16: return torch::kFloat16;
    case DType::BFloat16: return torch::kBFloat16;
    case DType::Int64: return torch::kInt64;
    case DType::Int32: return torch::kInt32;
    case DType::Int16: return torch::kInt16;
    case DType::Int8: return torch::kInt8;
    case DType::UInt8: return torch::kUInt8;
    case DType::Bool: return torch::kBool;
    case DType::Unsupported: break;
  }
  throw std::invalid_argument("a tensor of an unsupported dtype");
}
DType dtype_of(torch::ScalarType t) {
  for (DType d : {DType::Float32, DType::Float64, DType::Float16, DType::BFloat16, DType::Int64,
                  DType::Int32, DType::Int16, DType::Int8, DType::UInt8, DType::Bool})
    if (scalar_type(d) == t) return d;
  return DType::Unsupported;
}
}  // namespace

torch::Tensor to_tensor(const Array& a) {
  torch::Tensor t = torch::empty(a.shape, torch::TensorOptions().dtype(scalar_type(a.dtype)));
  if (!a.bytes.empty()) std::memcpy(t.data_ptr(), a.bytes.data(), a.bytes.size());
  return t;
}

Array to_array(const torch::Tensor& t0) {
  Array a;
  a.dtype = dtype_of(t0.scalar_type());
  a.shape = t0.sizes().vec();
  if (a.dtype == DType::Unsupported || t0.is_sparse() || t0.is_quantized()) {
    a.dtype = DType::Unsupported;
    a.dtype_name = t0.is_sparse() ? "sparse" : c10::toString(t0.scalar_type());
    return a;
  }
  const torch::Tensor t = t0.detach().to(torch::kCPU).contiguous();
  a.bytes.resize(size_t(t.numel()) * element_size(a.dtype));
  if (!a.bytes.empty()) std::memcpy(a.bytes.data(), t.data_ptr(), a.bytes.size());
  return a;
}

ValuePtr tensor(const torch::Tensor& t) {
  if (!t.defined()) throw std::invalid_argument("pickle::tensor() of an undefined tensor");
  return tensor(to_array(t));
}

torch::Tensor as_tensor(const Value& v) {
  return to_tensor(v.as_array());
}

}  // namespace premamba::pickle
