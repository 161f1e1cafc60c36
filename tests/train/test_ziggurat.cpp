// ZigguratNormal (src/common/ziggurat.hpp), the training jitter's normal draws: the layer
// table of the construction, and the distribution of 10^6 draws (moments, tail mass beyond the
// ziggurat's r, symmetry, and the Kolmogorov-Smirnov distance to the normal CDF).
// Breaks they catch: a wrong layer edge or wedge test (the KS distance and the moments), a
// lost tail (the mass beyond r), a sign bit shared with the layer index (symmetry).
// Xoshiro256pp (src/common/xoshiro.hpp), the jitter's bit source: the reference outputs of the
// algorithm's definition from the state {1, 2, 3, 4} and of splitmix64 from 0 (a wrong rotation
// or shift fails them), and the ziggurat's distribution over its draws.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "common/xoshiro.hpp"
#include "common/ziggurat.hpp"

namespace {

template <class Engine>
void expect_standard_normal(Engine rng) {
  const premamba::ZigguratNormal normal;
  constexpr int kDraws = 1000000;
  std::vector<double> v(kDraws);
  double m1 = 0, m2 = 0, m4 = 0;
  int64_t beyond_r = 0, negative = 0;
  for (double& x : v) {
    x = normal(rng);
    m1 += x;
    m2 += x * x;
    m4 += x * x * x * x;
    beyond_r += std::abs(x) > premamba::ZigguratNormal::kR;
    negative += x < 0;
  }
  m1 /= kDraws;
  m2 /= kDraws;
  m4 /= kDraws;
  // Standard errors at 10^6 draws: mean 1e-3, variance 1.4e-3, 4th moment 1e-2.
  EXPECT_NEAR(m1, 0.0, 5e-3);
  EXPECT_NEAR(m2, 1.0, 7e-3);
  EXPECT_NEAR(m4, 3.0, 5e-2);
  // P(|X| > r) = erfc(r / sqrt 2) = 5.76e-4: 576 expected, sd 24.
  const double tail = std::erfc(premamba::ZigguratNormal::kR / std::sqrt(2.0)) * kDraws;
  EXPECT_NEAR(double(beyond_r), tail, 5 * std::sqrt(tail));
  EXPECT_NEAR(double(negative) / kDraws, 0.5, 3e-3);
  // Kolmogorov-Smirnov: sup |F_n - Phi|; the 0.1 % critical value is 1.95 / sqrt(n).
  std::sort(v.begin(), v.end());
  double d = 0;
  for (int i = 0; i < kDraws; ++i) {
    const double phi = 0.5 * std::erfc(-v[size_t(i)] / std::sqrt(2.0));
    d = std::max({d, std::abs(phi - double(i) / kDraws), std::abs(phi - double(i + 1) / kDraws)});
  }
  EXPECT_LT(d, 1.95 / std::sqrt(double(kDraws)));
}

TEST(ZigguratNormal, DrawsFollowTheStandardNormal) {
  expect_standard_normal(std::mt19937_64(12345));
  expect_standard_normal(premamba::Xoshiro256pp(12345));
}

TEST(Xoshiro256pp, ReferenceOutputs) {
  auto g = premamba::Xoshiro256pp::from_state(1, 2, 3, 4);
  const uint64_t want[] = {41943041ull,
                           58720359ull,
                           3588806011781223ull,
                           3591011842654386ull,
                           9228616714210784205ull,
                           9973669472204895162ull};
  for (uint64_t w : want) EXPECT_EQ(g(), w);
  uint64_t state = 0;
  EXPECT_EQ(premamba::Xoshiro256pp::splitmix64(state), 0xE220A8397B1DCDAFull);
  // Seeds that differ in one bit give unrelated streams.
  premamba::Xoshiro256pp a(7), b(6);
  int equal_bits = 0;
  for (int i = 0; i < 64; ++i) equal_bits += __builtin_popcountll(~(a() ^ b()));
  EXPECT_NEAR(equal_bits, 64 * 32, 200);
}

TEST(ZigguratNormal, SameSeedSameDraws) {
  const premamba::ZigguratNormal normal;
  std::mt19937_64 a(7), b(7);
  for (int i = 0; i < 1000; ++i) ASSERT_EQ(normal(a), normal(b));
}

}  // namespace
