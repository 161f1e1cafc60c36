// average_checkpoints: the weighted mean of checkpoints of one model (a model soup).
#include <fmt/format.h>

#include <cmath>
#include <map>
#include <sstream>

#include "premamba/checkpoint.hpp"

namespace premamba {

namespace {

std::string shape_of(const torch::Tensor& t) {
  std::ostringstream s;
  s << t.sizes();
  return s.str();
}

std::vector<double> normalised_weights(const std::vector<double>& weights, size_t n) {
  if (weights.empty()) return std::vector<double>(n, 1.0 / double(n));
  if (weights.size() != n)
    throw std::invalid_argument(fmt::format(
        "average: {} weights for {} checkpoints (expected one each)", weights.size(), n));
  double sum = 0;
  for (size_t i = 0; i < n; ++i) {
    if (!(std::isfinite(weights[i]) && weights[i] >= 0))
      throw std::invalid_argument(fmt::format(
          "average: weight {} is {} (expected a finite number >= 0)", i + 1, weights[i]));
    sum += weights[i];
  }
  if (!(sum > 0)) throw std::invalid_argument("average: the weights are all 0");
  std::vector<double> w(weights);
  for (double& v : w) v /= sum;
  return w;
}

}  // namespace

TrainingCheckpoint average_checkpoints(const std::vector<std::string>& paths,
                                       const std::vector<double>& weights) {
  if (paths.size() < 2)
    throw std::invalid_argument(
        fmt::format("average: expected at least two checkpoints, got {}", paths.size()));
  const std::vector<double> w = normalised_weights(weights, paths.size());
  const Checkpoint first = load_checkpoint(paths[0]);
  TrainingCheckpoint out;
  out.epoch = std::max<int64_t>(first.epoch, 0);
  // Sums in double, one per key of the first file, in its order.
  std::vector<torch::Tensor> sums;  // each [the key's shape], float64; undefined: not floating
  std::map<std::string, size_t> index;
  for (size_t k = 0; k < first.state_dict.size(); ++k) {
    const auto& [key, t] = first.state_dict[k];
    index[key] = k;
    sums.push_back(t.is_floating_point() ? t.to(torch::kFloat64) * w[0] : torch::Tensor());
  }
  for (size_t i = 1; i < paths.size(); ++i) {
    const Checkpoint ck = load_checkpoint(paths[i]);
    out.epoch = std::max(out.epoch, ck.epoch);
    std::vector<bool> seen(first.state_dict.size(), false);
    for (const auto& [key, t] : ck.state_dict) {
      const auto it = index.find(key);
      if (it == index.end())
        throw std::invalid_argument(
            fmt::format("{}: state_dict key '{}' is not in {} (average checkpoints of one model)",
                        paths[i], key, paths[0]));
      const torch::Tensor& ref = first.state_dict[it->second].second;
      if (t.sizes() != ref.sizes() || t.scalar_type() != ref.scalar_type())
        throw std::invalid_argument(fmt::format(
            "{}: '{}' is {} {}, but {} {} in {}", paths[i], key, c10::toString(t.scalar_type()),
            shape_of(t), c10::toString(ref.scalar_type()), shape_of(ref), paths[0]));
      seen[it->second] = true;
      if (sums[it->second].defined()) sums[it->second] += t.to(torch::kFloat64) * w[i];
    }
    for (size_t k = 0; k < seen.size(); ++k)
      if (!seen[k])
        throw std::invalid_argument(fmt::format("{}: state_dict key '{}' of {} is missing",
                                                paths[i], first.state_dict[k].first, paths[0]));
  }
  for (size_t k = 0; k < first.state_dict.size(); ++k) {
    const auto& [key, t] = first.state_dict[k];
    out.state_dict.emplace_back(key, sums[k].defined() ? sums[k].to(t.scalar_type()) : t.clone());
  }
  auto from = pickle::list();
  auto ws = pickle::list();
  for (size_t i = 0; i < paths.size(); ++i) {
    from->push_back(pickle::str(paths[i]));
    ws->push_back(pickle::real(w[i]));
  }
  out.extra = pickle::dict();
  out.extra->set("averaged_from", from);
  out.extra->set("average_weights", ws);
  return out;
}

}  // namespace premamba
