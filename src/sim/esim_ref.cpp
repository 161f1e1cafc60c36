// The definition of EventSimulator::add_frame in plain loops (one pixel after the other, one
// candidate list per pixel, one stable sort at the end). esim.cpp computes the same numbers with
// the same floating-point operations in parallel; the Esim tests compare the two bit for bit.
#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "premamba/sim.hpp"
#include "sim/esim_noise.hpp"

namespace premamba::sim {

namespace {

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
      if (o.leak_hz > 0)
        s.ref[i] = L - esim_noise::unit(esim_noise::draw(esim_noise::noise_key(s.seed, 0, i), 0)) *
                           s.cp[i];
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
  const esim_noise::ShotNoise shot(o.shot_noise_hz, dt);
  const int64_t chunks = shot.chunks;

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
      if (chunks > 0)
        shot.events(esim_noise::noise_key(s.seed, s.frame, i), s.t_prev, dt,
                    [&](int64_t t, uint8_t p) {
                      pix.push_back({t, uint16_t(x), uint16_t(y), p});
                    });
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
