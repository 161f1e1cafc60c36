// The threshold rules (threshold.hpp).
#include "premamba/threshold.hpp"

#include <algorithm>

#include "premamba/error.hpp"

namespace premamba {

ThresholdRule parse_threshold_rule(const std::string& name) {
  if (name == "fixed") return ThresholdRule::Fixed;
  if (name == "adaptive") return ThresholdRule::Adaptive;
  throw OptionError("threshold_rule", "'" + name + "' (expected fixed or adaptive)");
}

std::string to_string(ThresholdRule rule) {
  return rule == ThresholdRule::Fixed ? "fixed" : "adaptive";
}

double window_threshold(ThresholdRule rule, double threshold, const float* prob, size_t n) {
  if (rule == ThresholdRule::Fixed || n == 0) return threshold;
  double sum = 0;  // in double: a window holds up to millions of events
  for (size_t i = 0; i < n; ++i) sum += prob[i];
  return std::max(threshold, std::min(sum / double(n), kAdaptiveThresholdCap));
}

}  // namespace premamba
