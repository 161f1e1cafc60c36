#include "engine/weights.hpp"

#include <stdexcept>

namespace premamba::engine {

int64_t WeightView::numel() const {
  int64_t n = 1;
  for (int64_t s : shape) n *= s;
  return n;
}

std::string shape_string(const std::vector<int64_t>& shape) {
  std::string s = "[";
  for (size_t i = 0; i < shape.size(); ++i) s += (i ? ", " : "") + std::to_string(shape[i]);
  return s + "]";
}

WeightView WeightSource::get(const std::string& name, const std::vector<int64_t>& shape) const {
  WeightView w = get_rank(name, shape.size());
  if (w.shape != shape)
    throw std::invalid_argument("weight " + full_name(name) + ": expected shape " +
                                shape_string(shape) + ", got " + shape_string(w.shape));
  return w;
}

WeightView WeightSource::get_rank(const std::string& name, size_t rank) const {
  WeightView w = find(name);
  if (!w.data) throw std::invalid_argument("weight " + full_name(name) + " is missing");
  if (w.shape.size() != rank)
    throw std::invalid_argument("weight " + full_name(name) + ": expected " + std::to_string(rank) +
                                " dimensions, got " + shape_string(w.shape));
  return w;
}

void OwnedWeights::put(const std::string& name, std::vector<int64_t> shape,
                       std::vector<float> values) {
  Array a{std::move(shape), std::move(values)};
  int64_t n = 1;
  for (int64_t s : a.shape) n *= s;
  if (n != int64_t(a.values.size()))
    throw std::invalid_argument("weight " + name + ": shape " + shape_string(a.shape) + " holds " +
                                std::to_string(n) + " values, given " +
                                std::to_string(a.values.size()));
  arrays_[name] = std::move(a);
}

WeightView OwnedWeights::find(const std::string& name) const {
  const auto it = arrays_.find(name);
  if (it == arrays_.end()) return {};
  return WeightView{it->second.values.data(), it->second.shape};
}

}  // namespace premamba::engine
