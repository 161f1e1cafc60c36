// OneCycleSchedule: torch.optim.lr_scheduler.OneCycleLR (PyTorch 1.13 lr_scheduler.py) as
// pointcept's OneCycleLR wrapper configures it.
#include <cmath>
#include <stdexcept>

#include "premamba/train.hpp"

namespace premamba {

namespace {
// _annealing_cos: from start (pct 0) to end (pct 1).
double anneal_cos(double start, double end, double pct) {
  return end + (start - end) / 2.0 * (std::cos(M_PI * pct) + 1.0);
}
}  // namespace

OneCycleSchedule::OneCycleSchedule(std::vector<double> max_lr, int64_t total_steps,
                                   double pct_start, double div_factor, double final_div_factor,
                                   double base_momentum, double max_momentum, bool cycle_momentum)
    : max_lr_(std::move(max_lr)),
      total_(total_steps),
      pct_(pct_start),
      div_(div_factor),
      final_div_(final_div_factor),
      base_m_(base_momentum),
      max_m_(max_momentum),
      cycle_(cycle_momentum) {
  if (total_steps <= 0)
    throw std::invalid_argument("OneCycle: total_steps must be positive, got " +
                                std::to_string(total_steps));
  if (!(pct_start >= 0 && pct_start <= 1))
    throw std::invalid_argument("OneCycle: pct_start must be in [0, 1], got " +
                                std::to_string(pct_start));
  if (max_lr_.empty()) throw std::invalid_argument("OneCycle: no parameter groups");
}

// The two-phase rule of get_lr(): warm-up [0, w_end] from w0 to w1, then annealing to a1.
double OneCycleSchedule::phase_value(int64_t step, double w0, double w1, double a1) const {
  const double s = double(step);
  const double w_end = warmup_end(), a_end = anneal_end();
  // torch divides by the phase length; a zero-length phase (tiny total_steps) would raise there,
  // here it is taken as complete.
  const auto pct = [](double num, double den) { return den > 0 ? num / den : 1.0; };
  if (s <= w_end) return anneal_cos(w0, w1, pct(s, w_end));
  return anneal_cos(w1, a1, pct(s - w_end, a_end - w_end));
}

double OneCycleSchedule::lr(int64_t step, size_t g) const {
  return phase_value(step, initial_lr(g), max_lr_.at(g), min_lr(g));
}

double OneCycleSchedule::beta1(int64_t step) const {
  if (!cycle_) return max_m_;
  return phase_value(step, max_m_, base_m_, max_m_);
}

}  // namespace premamba
