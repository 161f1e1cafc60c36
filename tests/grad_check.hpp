// Central finite differences against analytical gradients, in double (the fused training ops'
// tests): a few random entries of each target tensor are moved by +-h in place and the scalar
// loss re-evaluated.
#pragma once

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>
#include <functional>
#include <random>
#include <string>
#include <vector>

namespace premamba::testing {

/// For each targets[t] (float64, modified in place and restored), `per_tensor` random entries:
/// |grads[t][i] - (loss(+h) - loss(-h)) / 2h| <= tol (1 + |fd|). names[t] labels failures.
inline void expect_finite_differences(const std::vector<torch::Tensor>& targets,
                                      const std::vector<torch::Tensor>& grads,
                                      const std::function<double()>& loss,
                                      const std::vector<std::string>& names, uint64_t seed,
                                      int per_tensor = 4, double h = 1e-5, double tol = 1e-6) {
  ASSERT_EQ(targets.size(), grads.size());
  std::mt19937_64 rng(seed);
  torch::NoGradGuard no_grad;
  for (size_t t = 0; t < targets.size(); ++t) {
    torch::Tensor flat = targets[t].view({-1});
    const torch::Tensor gflat = grads[t].reshape({-1});
    for (int k = 0; k < per_tensor; ++k) {
      const int64_t i = int64_t(rng() % uint64_t(flat.numel()));
      const double v = flat[i].item<double>();
      flat[i] = v + h;
      const double up = loss();
      flat[i] = v - h;
      const double dn = loss();
      flat[i] = v;
      const double fd = (up - dn) / (2 * h);
      EXPECT_NEAR(gflat[i].item<double>(), fd, tol * (1 + std::abs(fd)))
          << (t < names.size() ? names[t] : std::to_string(t)) << "[" << i << "]";
    }
  }
}

}  // namespace premamba::testing
