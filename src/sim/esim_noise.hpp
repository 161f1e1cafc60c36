// The noise randomness of the event simulator, shared by esim.cpp (fast) and esim_ref.cpp (the
// definition): counter-based (value k of the stream of seed, frame, pixel), so that results do
// not depend on the thread count or the order pixels are visited in.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>

namespace premamba::sim::esim_noise {

inline uint64_t mix64(uint64_t z) {  // splitmix64 output function
  z += 0x9E3779B97F4A7C15ull;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}
inline uint64_t noise_key(uint64_t seed, uint64_t frame, uint64_t pixel) {
  return mix64(mix64(mix64(seed) ^ frame) ^ pixel);
}
inline uint64_t draw(uint64_t key, uint64_t k) {
  return mix64(key + k * 0x9E3779B97F4A7C15ull);
}
inline double unit(uint64_t r) {
  return double(r >> 11) * 0x1.0p-53;
}  // [0, 1), top 53 bits

/// Shot noise of one frame interval: Poisson(rate * dt) events per pixel, drawn as the sum of
/// `chunks` Poisson(mu <= 8) draws by inversion, at uniform integer times in (t_prev, t_prev+dt].
struct ShotNoise {
  int64_t chunks = 0;
  double mu = 0, p0 = 1;
  ShotNoise(double rate_hz, int64_t dt_us) {
    const double lambda = rate_hz * 1e-6 * double(dt_us);
    chunks = lambda > 0 ? std::max<int64_t>(1, int64_t(std::ceil(lambda / 8))) : 0;
    mu = chunks > 0 ? lambda / double(chunks) : 0.0;
    p0 = std::exp(-mu);
  }
  /// Calls emit(t, polarity) for each shot event of the pixel with this key.
  template <class Emit>
  void events(uint64_t key, int64_t t_prev, int64_t dt, Emit&& emit) const {
    uint64_t k = 0;
    int64_t n = 0;
    for (int64_t c = 0; c < chunks; ++c) {
      const double u = unit(draw(key, k++));
      double p = p0, F = p0;
      int j = 0;
      while (u > F && j < 64) {
        ++j;
        p *= mu / j;
        F += p;
      }
      n += j;
    }
    for (int64_t e = 0; e < n; ++e) {
      const uint64_t v = draw(key, k++);
      const int64_t off = std::min<int64_t>(int64_t(unit(v) * double(dt)), dt - 1);
      emit(t_prev + 1 + off, uint8_t(v & 1));
    }
  }
};

}  // namespace premamba::sim::esim_noise
