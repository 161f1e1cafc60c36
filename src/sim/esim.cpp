// EventSimulator: ESIM frame-to-event conversion, parallel over fixed blocks of rows. Each block
// collects its events in (y, x, crossing) order into its own buffer; the buffers are then
// concatenated in block order and stably sorted by time (a counting sort over the interval's
// microseconds), which gives the (t, y, x) order of the definition (esim_ref.cpp) whatever the
// thread count. The floating-point operations per pixel are those of the definition, in the
// same order, so the two agree bit for bit.
#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "premamba/sim.hpp"
#include "sim/esim_noise.hpp"

namespace premamba::sim {

namespace {

// Rows per parallel task: fixed (not derived from the thread count) so that the block order,
// hence the event order before the time sort, never depends on it.
constexpr int kRowsPerBlock = 8;

void check_option(const char* name, double v, bool positive) {
  if (!std::isfinite(v) || (positive ? !(v > 0) : v < 0))
    throw std::invalid_argument(std::string("EventSimulator: ") + name + " = " + std::to_string(v) +
                                " must be " + (positive ? "> 0" : ">= 0") + " and finite");
}

}  // namespace

EventSimulator::EventSimulator(int width, int height, const EsimOptions& opt, uint64_t seed) {
  // Coordinates are uint16 in EventBuffer.
  if (width < 1 || width > 65536)
    throw std::invalid_argument("EventSimulator: width " + std::to_string(width) +
                                " not in [1, 65536]");
  if (height < 1 || height > 65536)
    throw std::invalid_argument("EventSimulator: height " + std::to_string(height) +
                                " not in [1, 65536]");
  check_option("c_pos", opt.c_pos, true);
  check_option("c_neg", opt.c_neg, true);
  check_option("sigma", opt.sigma, false);
  check_option("refractory_us", opt.refractory_us, false);
  check_option("log_eps", opt.log_eps, false);
  check_option("shot_noise_hz", opt.shot_noise_hz, false);
  check_option("leak_hz", opt.leak_hz, false);
  s_.width = width;
  s_.height = height;
  s_.opt = opt;
  s_.seed = seed;
  const size_t n = size_t(width) * size_t(height);
  s_.cp.resize(n);
  s_.cn.resize(n);
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  for (size_t i = 0; i < n; ++i) {  // pixel order, C+ then C-: reproducible for a seed
    s_.cp[i] = float(std::max(0.01, opt.c_pos + opt.sigma * normal(rng)));
    s_.cn[i] = float(std::max(0.01, opt.c_neg + opt.sigma * normal(rng)));
  }
  s_.ref.assign(n, 0.0);
  s_.last_log.assign(n, 0.0);
  s_.last_event.assign(n, kEsimNoEvent);
}

void EventSimulator::add_frame(int64_t t_us, const float* intensity, EventBuffer& out) {
  const int w = s_.width, h = s_.height;
  const EsimOptions& o = s_.opt;
  if (!intensity) throw std::invalid_argument("EventSimulator::add_frame: null intensity");
  if (s_.started && t_us <= s_.t_prev)
    throw std::invalid_argument("EventSimulator::add_frame: t_us " + std::to_string(t_us) +
                                " is not after the previous frame's " + std::to_string(s_.t_prev));
  // Checked up front (serially: cheap next to the log) so that a bad frame leaves the state as
  // it was and the parallel body has nothing to throw.
  for (size_t i = 0; i < size_t(w) * size_t(h); ++i) {
    const double v = double(intensity[i]) + o.log_eps;
    if (!(v > 0) || !std::isfinite(v))
      throw std::invalid_argument("EventSimulator::add_frame: intensity " +
                                  std::to_string(intensity[i]) + " at pixel (x " +
                                  std::to_string(i % size_t(w)) + ", y " +
                                  std::to_string(i / size_t(w)) + ") is not finite and > -log_eps");
  }
  if (!out.geometry.known()) out.geometry = {w, h};

  if (!s_.started) {
    at::parallel_for(0, int64_t(w) * h, 4096, [&](int64_t b, int64_t e) {
      for (int64_t j = b; j < e; ++j) {
        const size_t i = size_t(j);
        const double L = std::log(double(intensity[i]) + o.log_eps);
        s_.last_log[i] = L;
        s_.ref[i] = L;
        // Random leak phase (see the class comment).
        if (o.leak_hz > 0)
          s_.ref[i] =
              L - esim_noise::unit(esim_noise::draw(esim_noise::noise_key(s_.seed, 0, i), 0)) *
                      s_.cp[i];
        s_.last_event[i] = kEsimNoEvent;
      }
    });
    s_.started = true;
    s_.t_prev = t_us;
    s_.frame = 1;
    return;
  }

  const int64_t t_prev = s_.t_prev, dt = t_us - t_prev;
  const double leak = o.leak_hz * 1e-6 * double(dt);  // reference drift in units of C+
  const esim_noise::ShotNoise shot(o.shot_noise_hz, dt);
  const int64_t chunks = shot.chunks;
  const double refractory = o.refractory_us;
  const uint64_t seed = s_.seed, frame = s_.frame;

  const int nblocks = (h + kRowsPerBlock - 1) / kRowsPerBlock;
  blocks_.resize(size_t(nblocks));
  // No exceptions and no tensor ops inside: plain arithmetic on the state and the block buffers.
  at::parallel_for(0, nblocks, 1, [&](int64_t b0, int64_t b1) {
    std::vector<Candidate> pix;  // one pixel's candidates: signal, then shot noise
    for (int64_t b = b0; b < b1; ++b) {
      std::vector<Candidate>& ev = blocks_[size_t(b)];
      ev.clear();
      const int y1 = std::min(h, int(b + 1) * kRowsPerBlock);
      for (int y = int(b) * kRowsPerBlock; y < y1; ++y) {
        const size_t row = size_t(y) * size_t(w);
        for (int x = 0; x < w; ++x) {
          const size_t i = row + size_t(x);
          const double L1 = std::log(double(intensity[i]) + o.log_eps);
          const double L0 = s_.last_log[i];
          const double cp = s_.cp[i], cn = s_.cn[i];
          const double D = leak * cp;
          const double Lv = L1 + D;  // L against the reference that drifts down by D
          const double den = Lv - L0;
          double r = s_.ref[i];
          s_.last_log[i] = L1;
          const bool on = Lv >= r + cp, off = Lv <= r - cn;
          if (!on && !off && chunks == 0) {  // the common case: nothing happens at this pixel
            s_.ref[i] = r - D;
            continue;
          }
          pix.clear();
          const uint16_t xs = uint16_t(x), ys = uint16_t(y);
          auto crossing_time = [&](double level) {
            const double frac = den != 0 ? (level - L0) / den : 1.0;
            const double off = std::min(std::max(std::floor(frac * double(dt)), 1.0), double(dt));
            return t_prev + int64_t(off);
          };
          if (on) {
            for (double level = r + cp; level <= Lv; level += cp) {
              pix.push_back({crossing_time(level), xs, ys, 1});
              r = level;
            }
          } else if (off) {
            for (double level = r - cn; level >= Lv; level -= cn) {
              pix.push_back({crossing_time(level), xs, ys, 0});
              r = level;
            }
          }
          s_.ref[i] = r - D;
          const size_t nsignal = pix.size();
          if (chunks > 0)
            shot.events(esim_noise::noise_key(seed, frame, i), t_prev, dt,
                        [&](int64_t t, uint8_t p) {
                          pix.push_back({t, xs, ys, p});
                        });
          // Stable insertion sort by t: signal times already increase, so only the few noise
          // events move (and at equal times stay behind the signal ones).
          for (size_t a = std::max<size_t>(nsignal, 1); a < pix.size(); ++a) {
            const Candidate c = pix[a];
            size_t z = a;
            for (; z > 0 && pix[z - 1].t > c.t; --z) pix[z] = pix[z - 1];
            pix[z] = c;
          }
          int64_t last = s_.last_event[i];
          for (const Candidate& c : pix) {
            if (last != kEsimNoEvent && double(c.t - last) < refractory) continue;
            last = c.t;
            ev.push_back(c);
          }
          s_.last_event[i] = last;
        }
      }
    }
  });

  size_t total = 0;
  for (const auto& ev : blocks_) total += ev.size();
  const size_t base = out.size();
  out.resize_events(base + total);
  auto put = [&](size_t k, const Candidate& c) {
    out.x[k] = c.x;
    out.y[k] = c.y;
    out.t[k] = c.t;
    out.p[k] = c.p;
  };
  if (uint64_t(dt) <= 4 * uint64_t(total) + 65536) {
    // Counting sort by t - t_prev in [1, dt]: stable, so (y, x, crossing) order holds
    // within a microsecond.
    bins_.assign(size_t(dt) + 1, 0);
    for (const auto& ev : blocks_)
      for (const Candidate& c : ev) ++bins_[size_t(c.t - t_prev)];
    size_t pos = base;
    for (size_t& b : bins_) {
      const size_t n = b;
      b = pos;
      pos += n;
    }
    for (const auto& ev : blocks_)
      for (const Candidate& c : ev) put(bins_[size_t(c.t - t_prev)]++, c);
  } else {  // long interval with few events: sort instead of a huge bin array
    std::vector<Candidate> all;
    all.reserve(total);
    for (const auto& ev : blocks_) all.insert(all.end(), ev.begin(), ev.end());
    std::stable_sort(all.begin(), all.end(),
                     [](const Candidate& a, const Candidate& b) { return a.t < b.t; });
    for (size_t k = 0; k < total; ++k) put(base + k, all[k]);
  }
  // Optional columns stay [N] (unlabelled events: unknown), as EventBuffer::append does.
  if (out.has_labels()) out.label.resize(out.size(), kLabelUnknown);
  if (out.has_probability()) out.prob.resize(out.size(), 0.0f);
  s_.t_prev = t_us;
  ++s_.frame;
}

}  // namespace premamba::sim
