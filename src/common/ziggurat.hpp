// Standard normal draws by the ziggurat method (Marsaglia and Tsang, "The Ziggurat Method for
// Generating Random Variables", J. Stat. Softw. 5(8), 2000), in double precision with 128 layers
// and one 64-bit draw per candidate (layer: bits 0-6, sign: bit 7, the uniform: bits 11-63).
// About 99 % of draws take the fast path (a table lookup, a multiply and a compare: no log, no
// division), where std::normal_distribution's polar method needs ~1.27 draws, a log and a sqrt per
// value; the training augmentation draws 3 per event (RandomJitter). Exact: the rejection steps
// sample the wedges and the tail (x > r, Marsaglia's method) exactly. Tested by its moments, tail
// mass and a Kolmogorov-Smirnov statistic (tests/train/test_ziggurat.cpp).
#pragma once

#include <array>
#include <cmath>
#include <cstdint>

namespace premamba {

class ZigguratNormal {
 public:
  static constexpr int kLayers = 128;
  static constexpr double kR = 3.442619855899;       // start of the tail
  static constexpr double kV = 9.91256303526217e-3;  // area of each layer

  ZigguratNormal() {
    // x_[i]: right edge of layer i (x_[0] the base strip's width as a rectangle of area v);
    // f_[i] = f(x_[i]), f(x) = exp(-x^2 / 2).
    const auto f = [](double x) { return std::exp(-0.5 * x * x); };
    x_[0] = kV / f(kR);
    x_[1] = kR;
    for (int i = 1; i < kLayers - 1; ++i)
      x_[i + 1] = std::sqrt(-2.0 * std::log(kV / x_[i] + f(x_[i])));
    x_[kLayers] = 0.0;
    for (int i = 0; i <= kLayers; ++i) f_[i] = f(x_[i]);  // f_[0] is never read
  }

  template <class Engine>
  double operator()(Engine& rng) const {
    static_assert(Engine::max() - Engine::min() == ~uint64_t(0), "needs a 64-bit engine");
    for (;;) {
      const uint64_t u = uint64_t(rng() - Engine::min());
      const int i = int(u & (kLayers - 1));
      const bool negative = (u >> 7) & 1;
      const double U = double(u >> 11) * 0x1.0p-53;  // [0, 1)
      const double x = U * x_[i];
      if (x < x_[i + 1]) return negative ? -x : x;  // inside the layer's rectangle
      if (i == 0) {                                 // the tail beyond r
        double a, b;
        do {
          a = -std::log(uniform_open(rng)) / kR;
          b = -std::log(uniform_open(rng));
        } while (2.0 * b < a * a);
        return negative ? -(kR + a) : kR + a;
      }
      // The wedge between the rectangles of layers i and i + 1: accept under the curve.
      const double y = f_[i] + uniform_open(rng) * (f_[i + 1] - f_[i]);
      if (y < std::exp(-0.5 * x * x)) return negative ? -x : x;
    }
  }

 private:
  template <class Engine>
  static double uniform_open(Engine& rng) {  // (0, 1)
    return (double(uint64_t(rng() - Engine::min()) >> 11) + 0.5) * 0x1.0p-53;
  }
  std::array<double, kLayers + 1> x_{}, f_{};
};

}  // namespace premamba
