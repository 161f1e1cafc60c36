// How the rain probabilities of a window's events become labels: a fixed threshold, or one that
// adapts to the window's rain share (its mean rain probability) without going below the fixed
// one. `premamba calibrate` chooses the rule on validation data and stores it in the checkpoint.
#pragma once

#include <cstddef>
#include <string>

namespace premamba {

enum class ThresholdRule {
  /// Rain when the probability exceeds the threshold T.
  Fixed,
  /// Rain when the probability exceeds max(T, min(mean probability of the window, 0.9)). The
  /// decision that maximises the expected DA (the mean of the two classes' recalls) of a
  /// calibrated model cuts at the window's rain share, which the mean probability estimates;
  /// T below it keeps a dry scene's SR where the fixed threshold has it (the rule only raises),
  /// and the cap keeps a window that is all rain removable.
  Adaptive,
};

/// The cap of the adaptive term (ThresholdRule::Adaptive).
constexpr double kAdaptiveThresholdCap = 0.9;

/// "fixed" | "adaptive"; else OptionError naming the value.
ThresholdRule parse_threshold_rule(const std::string& name);
std::string to_string(ThresholdRule rule);

/// The threshold of one window whose events' rain probabilities are prob [n]: `threshold` for
/// the fixed rule, else the adaptive one (T itself for an empty window).
double window_threshold(ThresholdRule rule, double threshold, const float* prob, size_t n);

/// Whether t can be a rain threshold (rain when the rain probability exceeds t): in [0, 1), so
/// that a probability of 1 is always rain. NaN is not.
inline bool is_rain_threshold(double t) {
  return t >= 0 && t < 1;
}

}  // namespace premamba
