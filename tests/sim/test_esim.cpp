// EventSimulator (ESIM): no events without contrast, exact counts and times for a moving edge and
// a log-intensity ramp, threshold mismatch statistics, refractory semantics, shot / leak noise
// rates, the parallel version against the plain definition (bit for bit, any thread count), and
// input validation.
#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "premamba/sim.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::sim;
using namespace premamba::testing;

namespace {

// No mismatch, no refractory, no noise: the deterministic core.
EsimOptions exact_options(double c) {
  EsimOptions o;
  o.c_pos = o.c_neg = c;
  o.sigma = 0;
  o.refractory_us = 0;
  o.log_eps = 0;  // L = log(I) exactly, so frames can be written in log intensity
  return o;
}

std::vector<float> from_log(const std::vector<double>& L) {
  std::vector<float> I(L.size());
  for (size_t i = 0; i < L.size(); ++i) I[i] = float(std::exp(L[i]));
  return I;
}

// An event time is the analytic crossing time rounded down (up to the float rounding of the
// frames' intensities, a few ns here).
void expect_floor_of(int64_t t, double analytic, const std::string& what) {
  EXPECT_GT(double(t), analytic - 1.01) << what;
  EXPECT_LE(double(t), analytic + 0.01) << what;
}

bool sorted_tyx(const EventBuffer& e) {
  for (size_t i = 1; i < e.size(); ++i) {
    if (e.t[i] != e.t[i - 1]) {
      if (e.t[i] < e.t[i - 1]) return false;
      continue;
    }
    if (e.y[i] != e.y[i - 1]) {
      if (e.y[i] < e.y[i - 1]) return false;
      continue;
    }
    if (e.x[i] < e.x[i - 1]) return false;
  }
  return true;
}

// Events of each pixel (y * width + x), in output order.
std::map<int, std::vector<size_t>> by_pixel(const EventBuffer& e, int width) {
  std::map<int, std::vector<size_t>> m;
  for (size_t i = 0; i < e.size(); ++i) m[e.y[i] * width + e.x[i]].push_back(i);
  return m;
}

double mean(const std::vector<float>& v) {
  double s = 0;
  for (float f : v) s += f;
  return s / double(v.size());
}
double stddev(const std::vector<float>& v) {
  const double m = mean(v);
  double s = 0;
  for (float f : v) s += (f - m) * (f - m);
  return std::sqrt(s / double(v.size() - 1));
}

// A busy random scene: a texture sliding sideways with global flicker, per-pixel noise and a
// bright blob jumping around, so pixels see single and multiple crossings of both signs.
std::vector<float> random_frame(int w, int h, int f, const std::vector<float>& texture,
                                std::mt19937_64& rng) {
  std::uniform_real_distribution<double> U(0.0, 1.0);
  std::vector<float> I(size_t(w) * h);
  const double gain = 1.0 + 0.3 * std::sin(0.4 * f);
  const int bx = int(U(rng) * w), by = int(U(rng) * h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      double v = texture[size_t(y) * w + size_t((x + f) % w)] * gain * (0.9 + 0.2 * U(rng));
      if (std::abs(x - bx) < 6 && std::abs(y - by) < 6) v = 1.0;
      I[size_t(y) * w + x] = float(std::min(1.0, v));
    }
  return I;
}

}  // namespace

TEST(EsimBasics, ConstantFramesGiveNoEvents) {
  const int w = 32, h = 24;
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<float> U(0.05f, 1.0f);
  std::vector<float> I(size_t(w) * h);
  for (float& v : I) v = U(rng);
  EventSimulator sim(w, h, EsimOptions{}, 1);  // defaults: mismatch and refractory on
  EventBuffer out;
  for (int f = 0; f < 200; ++f) sim.add_frame(1000 * f, I.data(), out);
  EXPECT_EQ(out.size(), 0u);
  EXPECT_EQ(out.geometry, (Geometry{w, h}));
}

TEST(EsimBasics, GlobalChangeBelowThresholdGivesNoEvents) {
  // Brightness up by 0.15 in log, then down to -0.15 and back: never 0.2 from the reference,
  // which does not move without an event.
  const int w = 16, h = 8;
  std::vector<double> L0(size_t(w) * h);
  for (size_t i = 0; i < L0.size(); ++i) L0[i] = -2.0 + 0.01 * double(i);
  EventSimulator sim(w, h, exact_options(0.2), 1);
  EventBuffer out;
  for (int f = 0; f <= 400; ++f) {
    const double d = 0.15 * std::sin(2 * M_PI * f / 200.0);
    std::vector<double> L = L0;
    for (double& v : L) v += d;
    sim.add_frame(500 * f, from_log(L).data(), out);
  }
  EXPECT_EQ(out.size(), 0u);
  // The same sweep with 0.25 does cross: one ON and one OFF event per pixel per period at most.
  EventSimulator sim2(w, h, exact_options(0.2), 1);
  for (int f = 0; f <= 400; ++f) {
    const double d = 0.25 * std::sin(2 * M_PI * f / 200.0);
    std::vector<double> L = L0;
    for (double& v : L) v += d;
    sim2.add_frame(500 * f, from_log(L).data(), out);
  }
  // Per pixel: ON at +0.2, OFF at 0.0 on the way down, OFF at -0.2, ON at 0 on the way up,
  // twice over the two periods (the last ON of the second period at f = 400 exactly: 0.2 - 0.25
  // sin(...) reaches 0 only at f = 400 +- rounding, so count 7 or 8).
  const auto m = by_pixel(out, w);
  EXPECT_EQ(m.size(), size_t(w) * h);
  for (const auto& [pix, idx] : m) {
    ASSERT_GE(idx.size(), 7u) << pix;
    ASSERT_LE(idx.size(), 8u) << pix;
    const uint8_t want[] = {1, 0, 0, 1, 1, 0, 0, 1};
    for (size_t k = 0; k < idx.size(); ++k) EXPECT_EQ(out.p[idx[k]], want[k]) << pix << " " << k;
  }
}

TEST(EsimEdge, MovingEdgeGivesOffEventsAtTheRightTimes) {
  // Dark left, bright right, a linear ramp of 2 px between, moving right at 100 px/s, frames
  // every 1 ms. Pixels turn darker as the edge passes: OFF only. Contrast 1.0, C = 0.15: six
  // events per pixel fully passed, at the times the ramp's level crosses L(0) - k C.
  const int w = 40, h = 3;
  const double v = 100e-6;  // px/us
  // The edge starts left of the sensor (every pixel bright) and ends at 28.53 px, where no pixel
  // sits on a crossing level; crossings are at least 1 ms from the ramp's kinks, so linear
  // interpolation between frames is exact, and 300 us away from frame times.
  const double e0 = -1.47, ramp = 2.0, contrast = 1.0, Lb = std::log(0.8), Ld = Lb - contrast;
  auto level_at = [&](double xc, double t) {
    const double s = std::clamp((xc - (e0 + v * t)) / ramp + 0.5, 0.0, 1.0);
    return Ld + s * contrast;
  };
  EventSimulator sim(w, h, exact_options(0.15), 7);
  const double C = sim.neg_threshold()[0];  // 0.15 as float
  EventBuffer out;
  const int frames = 300;
  for (int f = 0; f <= frames; ++f) {
    std::vector<double> L(size_t(w) * h);
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) L[size_t(y) * w + x] = level_at(x + 0.5, 1000.0 * f);
    sim.add_frame(1000 * f, from_log(L).data(), out);
  }
  ASSERT_TRUE(sorted_tyx(out));
  for (size_t i = 0; i < out.size(); ++i) ASSERT_EQ(out.p[i], 0) << "event " << i;
  const auto m = by_pixel(out, w);
  size_t expected_total = 0;
  const double T = 1000.0 * frames;
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const double xc = x + 0.5, L0 = level_at(xc, 0), L1 = level_at(xc, T);
      // Analytic crossings: L(t) = L0 - k C on the ramp, t = (xc - e0 - ramp (s - 0.5)) / v.
      std::vector<double> want;
      for (int k = 1; L0 - k * C >= std::max(L1, Ld); ++k) {
        const double s = (L0 - k * C - Ld) / contrast;
        want.push_back((xc - e0 - ramp * (s - 0.5)) / v);
      }
      if (x + 0.5 + ramp / 2 <= e0 + v * T) {
        ASSERT_EQ(want.size(), 6u) << x;  // fully passed: floor(contrast / C)
      }
      expected_total += want.size();
      const auto it = m.find(y * w + x);
      const std::vector<size_t> got = it == m.end() ? std::vector<size_t>{} : it->second;
      ASSERT_EQ(got.size(), want.size()) << "pixel x " << x << " y " << y;
      for (size_t k = 0; k < got.size(); ++k) {
        expect_floor_of(out.t[got[k]], want[k],
                        "x " + std::to_string(x) + " k " + std::to_string(k));
        if (k > 0) {  // consecutive crossings C * ramp / v = 3 ms apart
          EXPECT_NEAR(double(out.t[got[k]] - out.t[got[k - 1]]), C * ramp / v, 1.01);
        }
      }
      if (x > 0 && !got.empty()) {  // the neighbour to the left saw the same, 1 / v = 10 ms earlier
        const auto& left = m.at(y * w + x - 1);
        ASSERT_GE(left.size(), got.size());
        EXPECT_NEAR(double(out.t[got[0]] - out.t[left[0]]), 1.0 / v, 1.01) << x;
      }
    }
  EXPECT_EQ(out.size(), expected_total);
  EXPECT_GT(expected_total, size_t(h) * 6 * 25);
}

TEST(EsimRamp, EventEveryCOverSlope) {
  // L(t) = L0 + slope t (exactly linear in log): crossings at t_k = k C / slope = k 8695.65 us,
  // frames every 700 us, so crossings fall anywhere inside intervals (never on a frame time,
  // where float rounding could move them to either side).
  for (const double slope : {23e-6, -23e-6}) {  // log units per us
    const double C = 0.2, L0 = slope > 0 ? std::log(0.005) : 0.0;
    EventSimulator sim(3, 2, exact_options(C), 1);
    const double c = slope > 0 ? sim.pos_threshold()[0] : sim.neg_threshold()[0];
    EventBuffer out;
    const int64_t dt = 700, T = 199500;
    for (int64_t t = 0; t <= T; t += dt) {
      std::vector<double> L(6, L0 + slope * double(t));
      sim.add_frame(t, from_log(L).data(), out);
    }
    const auto m = by_pixel(out, 3);
    ASSERT_EQ(m.size(), 6u);
    for (const auto& [pix, idx] : m) {
      const int n = int(std::floor(std::abs(slope) * double(T) / c + 1e-9));
      ASSERT_EQ(n, 22);  // 4.59 / 0.2
      ASSERT_EQ(int(idx.size()), n) << pix;
      for (int k = 0; k < n; ++k) {
        const double tk = (k + 1) * c / std::abs(slope);
        expect_floor_of(out.t[idx[size_t(k)]], tk, "k " + std::to_string(k));
        EXPECT_EQ(out.p[idx[size_t(k)]], slope > 0 ? 1 : 0);
      }
    }
  }
}

TEST(EsimMismatch, ThresholdStatisticsAndDeterminism) {
  EsimOptions o;
  o.c_pos = 0.2;
  o.c_neg = 0.3;
  o.sigma = 0.03;
  const EventSimulator a(200, 150, o, 42), b(200, 150, o, 42), c(200, 150, o, 43);
  ASSERT_EQ(a.pos_threshold().size(), 30000u);
  // Standard errors: mean 0.03 / sqrt(30000) = 1.7e-4, std about 1.2e-4.
  EXPECT_NEAR(mean(a.pos_threshold()), 0.2, 1e-3);
  EXPECT_NEAR(mean(a.neg_threshold()), 0.3, 1e-3);
  EXPECT_NEAR(stddev(a.pos_threshold()), 0.03, 1e-3);
  EXPECT_NEAR(stddev(a.neg_threshold()), 0.03, 1e-3);
  EXPECT_EQ(a.pos_threshold(), b.pos_threshold());
  EXPECT_EQ(a.neg_threshold(), b.neg_threshold());
  size_t differ = 0;
  for (size_t i = 0; i < 30000; ++i) differ += a.pos_threshold()[i] != c.pos_threshold()[i];
  EXPECT_GT(differ, 29900u);
  // Clamped at 0.01: a wide spread around a small mean.
  o.c_pos = 0.02;
  o.sigma = 0.05;
  const EventSimulator d(100, 100, o, 1);
  const auto& cp = d.pos_threshold();
  EXPECT_EQ(*std::min_element(cp.begin(), cp.end()), 0.01f);
  EXPECT_GT(std::count(cp.begin(), cp.end(), 0.01f), 3000);
}

TEST(EsimRefractory, SuppressedCrossingsStillMoveTheReference) {
  // Crossings every 8.7 ms (slope 23 / s, C 0.2); refractory 20 ms: the events at crossings 1,
  // 4, 7, ... survive (every third), because the reference still moves at the suppressed ones.
  // (Were it frozen during the period, the next event would come at the first frame after it.)
  EsimOptions o = exact_options(0.2);
  o.refractory_us = 20000;
  EventSimulator sim(1, 1, o, 1);
  const double c = sim.pos_threshold()[0], slope = 23e-6;
  EventBuffer out;
  for (int64_t t = 0; t <= 198000; t += 1000) {
    const float I = float(std::exp(std::log(0.005) + slope * double(t)));
    sim.add_frame(t, &I, out);
  }
  ASSERT_EQ(out.size(), 8u);  // crossings 1, 4, ..., 22 of 22
  for (size_t i = 0; i < out.size(); ++i)
    expect_floor_of(out.t[i], double(3 * i + 1) * c / slope, std::to_string(i));
}

TEST(EsimRefractory, NoTwoEventsOfAPixelCloserThanThePeriod) {
  const int w = 32, h = 24;
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<float> U(0.05f, 1.0f);
  std::vector<float> texture(size_t(w) * h);
  for (float& v : texture) v = U(rng);
  EsimOptions o;
  o.shot_noise_hz = 20;
  EventBuffer free_run, limited;
  for (const double refr : {0.0, 3000.0}) {
    o.refractory_us = refr;
    EventSimulator sim(w, h, o, 9);
    std::mt19937_64 frng(1);
    for (int f = 0; f < 60; ++f)
      sim.add_frame(1000 * f, random_frame(w, h, f, texture, frng).data(),
                    refr > 0 ? limited : free_run);
  }
  EXPECT_LT(double(limited.size()), 0.8 * double(free_run.size()));
  EXPECT_GT(limited.size(), 1000u);
  for (const auto& [pix, idx] : by_pixel(limited, w))
    for (size_t k = 1; k < idx.size(); ++k)
      ASSERT_GE(limited.t[idx[k]] - limited.t[idx[k - 1]], 3000) << pix;
  // Without refractory some pixel does fire faster than that.
  bool faster = false;
  for (const auto& [pix, idx] : by_pixel(free_run, w))
    for (size_t k = 1; k < idx.size(); ++k)
      faster |= free_run.t[idx[k]] - free_run.t[idx[k - 1]] < 3000;
  EXPECT_TRUE(faster);
}

TEST(EsimParallel, MatchesReferenceBitForBitAndThreadCount) {
  const int w = 64, h = 48;
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<float> U(0.02f, 1.0f);
  std::vector<float> texture(size_t(w) * h);
  for (float& v : texture) v = U(rng);
  EsimOptions o;  // mismatch and refractory on
  o.shot_noise_hz = 50;
  o.leak_hz = 5;
  // Frame times: irregular short intervals and one 0.5 s gap (the sorting fallback for a long
  // interval, and shot noise drawn in several Poisson chunks).
  std::vector<int64_t> times{100};
  std::mt19937_64 trng(2);
  for (int f = 1; f < 50; ++f)
    times.push_back(times.back() + (f == 30 ? 500000 : 200 + int64_t(trng() % 2800)));
  const int threads = at::get_num_threads();
  std::vector<EventBuffer> runs;
  for (const int nt : {1, 2}) {
    at::set_num_threads(nt);
    EventSimulator sim(w, h, o, 77);
    EsimState ref_state = sim.state();
    EventBuffer out, ref_out;
    std::mt19937_64 frng(4);
    for (size_t f = 0; f < times.size(); ++f) {
      const auto I = random_frame(w, h, int(f), texture, frng);
      const size_t n0 = out.size();
      sim.add_frame(times[f], I.data(), out);
      esim_add_frame_ref(ref_state, times[f], I.data(), ref_out);
      ASSERT_EQ(out.size(), ref_out.size()) << "frame " << f;
      ASSERT_TRUE(sorted_tyx(out.slice(n0, out.size()))) << "frame " << f;
      const EsimState& s = sim.state();
      ASSERT_EQ(s.ref, ref_state.ref) << "frame " << f;
      ASSERT_EQ(s.last_log, ref_state.last_log) << "frame " << f;
      ASSERT_EQ(s.last_event, ref_state.last_event) << "frame " << f;
      ASSERT_EQ(s.frame, ref_state.frame);
    }
    expect_same_events(out, ref_out);
    EXPECT_FALSE(out.has_labels());
    runs.push_back(out);
  }
  at::set_num_threads(threads);
  expect_same_events(runs[0], runs[1]);
  // A meaningful workload: many events of both signs, many pixels with several per frame.
  const EventBuffer& e = runs[0];
  EXPECT_GT(e.size(), 100000u);
  const size_t on = size_t(std::count(e.p.begin(), e.p.end(), uint8_t(1)));
  EXPECT_GT(on, e.size() / 5);
  EXPECT_LT(on, e.size() * 4 / 5);
}

TEST(EsimNoise, ShotNoiseRateAndBalance) {
  const int w = 100, h = 100;
  EsimOptions o;
  o.shot_noise_hz = 10;
  std::vector<float> I(size_t(w) * h, 0.5f);
  EventSimulator sim(w, h, o, 3);
  EventBuffer out;
  for (int f = 0; f <= 1000; ++f) sim.add_frame(1000 * f, I.data(), out);
  // 10 Hz x 1 s x 10^4 pixels = 10^5 (sd 316), minus about 0.1 % lost to the 100 us refractory.
  EXPECT_NEAR(double(out.size()), 1e5, 3000);
  const double on = double(std::count(out.p.begin(), out.p.end(), uint8_t(1))) / double(out.size());
  EXPECT_NEAR(on, 0.5, 0.01);
  EXPECT_TRUE(sorted_tyx(out));
  EXPECT_GT(out.t.front(), 0);
  EXPECT_LE(out.t.back(), 1000000);
  // Spread over the pixels: nearly all of them fire (P(none) = e^-10).
  EXPECT_GT(by_pixel(out, w).size(), size_t(w * h) - 10);
}

TEST(EsimNoise, LeakGivesOnEventsAtTheRateWithRandomPhase) {
  // Leak 2 Hz for 2 s on a constant scene: the reference drifts by 4 C, so exactly 4 ON events
  // per pixel; the first at (1 - u) / 2 s with u uniform: mean 0.25 s.
  const int w = 50, h = 50;
  EsimOptions o;
  o.leak_hz = 2;
  std::vector<float> I(size_t(w) * h, 0.3f);
  EventSimulator sim(w, h, o, 5);
  EventBuffer out;
  for (int f = 0; f <= 2000; ++f) sim.add_frame(1000 * f, I.data(), out);
  EXPECT_EQ(std::count(out.p.begin(), out.p.end(), uint8_t(1)), int64_t(out.size()));
  const auto m = by_pixel(out, w);
  ASSERT_EQ(m.size(), size_t(w) * h);
  double first = 0;
  for (const auto& [pix, idx] : m) {
    ASSERT_EQ(idx.size(), 4u) << pix;
    first += double(out.t[idx[0]]);
    for (size_t k = 1; k < 4; ++k) EXPECT_NEAR(double(out.t[idx[k]] - out.t[idx[k - 1]]), 5e5, 2);
  }
  EXPECT_NEAR(first / double(m.size()) * 1e-6, 0.25, 0.015);  // sd 0.144 / 50 = 0.003
}

TEST(EsimValidation, BadInputThrows) {
  EXPECT_THROW(EventSimulator(0, 10, EsimOptions{}, 1), std::invalid_argument);
  EXPECT_THROW(EventSimulator(10, -1, EsimOptions{}, 1), std::invalid_argument);
  EsimOptions o;
  o.c_neg = 0;
  try {
    EventSimulator(4, 4, o, 1);
    FAIL() << "c_neg = 0 accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("c_neg"), std::string::npos) << e.what();
  }
  o = EsimOptions{};
  o.sigma = -0.1;
  EXPECT_THROW(EventSimulator(4, 4, o, 1), std::invalid_argument);

  EventSimulator sim(4, 4, exact_options(0.25), 1);
  std::vector<float> I(16, 0.5f), J(16, 0.9f);
  EventBuffer out;
  sim.add_frame(1000, I.data(), out);
  try {
    sim.add_frame(1000, J.data(), out);
    FAIL() << "equal time accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("1000"), std::string::npos) << e.what();
  }
  EXPECT_THROW(sim.add_frame(999, J.data(), out), std::invalid_argument);
  std::vector<float> bad = J;
  bad[6] = std::nanf("");
  try {
    sim.add_frame(2000, bad.data(), out);
    FAIL() << "NaN accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("x 2, y 1"), std::string::npos) << e.what();
  }
  bad[6] = -0.5f;
  EXPECT_THROW(sim.add_frame(2000, bad.data(), out), std::invalid_argument);
  EXPECT_EQ(out.size(), 0u);
  // The failed calls left the state alone: the next good frame counts from t = 1000.
  sim.add_frame(2000, J.data(), out);
  ASSERT_EQ(out.size(), 16u * 2);  // log(0.9 / 0.5) = 0.59: two crossings of 0.25
  // at 1000 + 1000 * 0.25 / 0.59 and 1000 + 1000 * 0.5 / 0.59 (rounded down).
  EXPECT_EQ(out.t.front(), 1000 + int64_t(1000 * 0.25 / std::log(0.9 / 0.5)));
  EXPECT_EQ(out.t.back(), 1000 + int64_t(1000 * 0.5 / std::log(0.9 / 0.5)));
}

TEST(EsimValidation, LabelledOutputIsPaddedWithUnknown) {
  EventSimulator sim(2, 1, exact_options(0.2), 1);
  EventBuffer out = random_events(5, 2, 1, 1, /*labels=*/true);
  const std::vector<float> I{0.5f, 0.5f}, J{0.5f, 0.7f};  // log 1.4 = 0.34: one ON at x 1
  sim.add_frame(100000, I.data(), out);
  sim.add_frame(101000, J.data(), out);
  ASSERT_EQ(out.size(), 6u);
  ASSERT_EQ(out.label.size(), 6u);
  EXPECT_EQ(out.label[5], kLabelUnknown);
  EXPECT_EQ(out.x[5], 1);
  EXPECT_EQ(out.p[5], 1);
  out.validate();
}
