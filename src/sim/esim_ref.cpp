// The definition of EventSimulator::add_frame in plain loops (one pixel after the other, one
// candidate list per pixel, one stable sort at the end). esim.cpp computes the same numbers with
// the same floating-point operations in parallel; the Esim tests compare the two bit for bit.
#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "premamba/sim.hpp"

namespace premamba::sim {

namespace {

// Counter-based noise randomness: value k of the stream of (seed, frame, pixel). Same in
// esim.cpp (copied on purpose: this file is the definition, the tests tie the two).
uint64_t mix64(uint64_t z) {  // splitmix64 output function
  z += 0x9E3779B97F4A7C15ull;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}
uint64_t noise_key(uint64_t seed, uint64_t frame, uint64_t pixel) {
  return mix64(mix64(mix64(seed) ^ frame) ^ pixel);
}
uint64_t draw(uint64_t key, uint64_t k) {
  return mix64(key + k * 0x9E3779B97F4A7C15ull);
}
double unit(uint64_t r) {  // [0, 1) from the top 53 bits
  return double(r >> 11) * 0x1.0p-53;
}

struct Ev {
  int64_t t;
  uint16_t x, y;
  uint8_t p;
};

}  // namespace

void esim_add_frame_ref(EsimState& s, int64_t t_us, const float* intensity, EventBuffer& out) {
  const int w = s.width, h = s.height;
  const EsimOptions& o = s.opt;
  if (!s.started) {
    for (size_t i = 0; i < size_t(w) * size_t(h); ++i) {
      const double L = std::log(double(intensity[i]) + o.log_eps);
      s.last_log[i] = L;
      s.ref[i] = L;
      if (o.leak_hz > 0) s.ref[i] = L - unit(draw(noise_key(s.seed, 0, i), 0)) * s.cp[i];
      s.last_event[i] = kEsimNoEvent;
    }
    s.started = true;
    s.t_prev = t_us;
    s.frame = 1;
    if (!out.geometry.known()) out.geometry = {w, h};
    return;
  }
  if (t_us <= s.t_prev)
    throw std::invalid_argument("esim_add_frame_ref: t_us " + std::to_string(t_us) +
                                " is not after the previous frame's " + std::to_string(s.t_prev));
  const int64_t dt = t_us - s.t_prev;
  const double leak = o.leak_hz * 1e-6 * double(dt);  // reference drift in units of C+
  // Shot noise: Poisson(lambda) as the sum of `chunks` Poisson(mu <= 8) draws by inversion.
  const double lambda = o.shot_noise_hz * 1e-6 * double(dt);
  const int64_t chunks = lambda > 0 ? std::max<int64_t>(1, int64_t(std::ceil(lambda / 8))) : 0;
  const double mu = chunks > 0 ? lambda / double(chunks) : 0.0;
  const double p0 = std::exp(-mu);

  std::vector<Ev> all;
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      const size_t i = size_t(y) * size_t(w) + size_t(x);
      const double L1 = std::log(double(intensity[i]) + o.log_eps);
      const double L0 = s.last_log[i];
      const double cp = s.cp[i], cn = s.cn[i];
      const double D = leak * cp;
      const double Lv = L1 + D;  // L against the reference that drifts down by D
      const double den = Lv - L0;
      std::vector<Ev> pix;  // candidates: signal first, then noise
      auto crossing_time = [&](double level) {
        const double frac = den != 0 ? (level - L0) / den : 1.0;
        const double off = std::min(std::max(std::floor(frac * double(dt)), 1.0), double(dt));
        return s.t_prev + int64_t(off);
      };
      double r = s.ref[i];
      if (Lv >= r + cp) {
        for (double level = r + cp; level <= Lv; level += cp) {
          pix.push_back({crossing_time(level), uint16_t(x), uint16_t(y), 1});
          r = level;
        }
      } else if (Lv <= r - cn) {
        for (double level = r - cn; level >= Lv; level -= cn) {
          pix.push_back({crossing_time(level), uint16_t(x), uint16_t(y), 0});
          r = level;
        }
      }
      s.ref[i] = r - D;
      s.last_log[i] = L1;
      if (chunks > 0) {
        const uint64_t key = noise_key(s.seed, s.frame, i);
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
          pix.push_back({s.t_prev + 1 + off, uint16_t(x), uint16_t(y), uint8_t(v & 1)});
        }
      }
      std::stable_sort(pix.begin(), pix.end(), [](const Ev& a, const Ev& b) { return a.t < b.t; });
      for (const Ev& e : pix) {
        const int64_t last = s.last_event[i];
        if (last != kEsimNoEvent && double(e.t - last) < o.refractory_us) continue;
        s.last_event[i] = e.t;
        all.push_back(e);
      }
    }
  }
  // Pixels were visited in (y, x) order, so a stable sort by t orders by (t, y, x).
  std::stable_sort(all.begin(), all.end(), [](const Ev& a, const Ev& b) { return a.t < b.t; });
  if (!out.geometry.known()) out.geometry = {w, h};
  for (const Ev& e : all) out.push_back(e.x, e.y, e.t, e.p);
  // Optional columns stay [N] (unlabelled events: unknown), as EventBuffer::append does.
  if (out.has_labels()) out.label.resize(out.size(), kLabelUnknown);
  if (out.has_probability()) out.prob.resize(out.size(), 0.0f);
  s.t_prev = t_us;
  ++s.frame;
}

}  // namespace premamba::sim
