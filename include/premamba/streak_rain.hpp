// The second rain generator (issue 33): rain synthesised in event space from drop trajectories,
// with every property a real capture varies drawn per sequence (domain randomisation). It shares
// no code path with the physics renderer of sim.hpp (ParticleField + EventSimulator over
// frames): no frames, no particle volume, no ESIM. Each drop (or snowflake, splash, drop on the
// lens) is a blob moving along a straight line in the image; at every pixel it passes, its
// log-intensity bump is a Gaussian in time, widened and lowered by the pixel's low-pass
// (bandwidth), and its events are the exact crossings of the pixel's ON / OFF thresholds
// (mismatched per pixel), thinned by the refractory period and moved by timestamp jitter.
// Sensor noise (shot noise, leak events, hot pixels) comes as a separate, background stream.
#pragma once

#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include "premamba/events.hpp"

namespace premamba::sim {

/// A closed interval that a per-sequence value is drawn from (uniformly, or log-uniformly where
/// StreakRanges says so).
struct Range {
  double lo = 0, hi = 0;
};

/// The ranges of the per-sequence draws. Defaults and their sources: docs/generators.md.
struct StreakRanges {
  bool snow = false;  // snowflakes: slow, large, bright, any angle
  // Drops.
  Range density_scale{0.3, 3.0};         // log-uniform: drops per second relative to the rate's
  Range diameter_median_mm{0.5, 2.5};    // log-normal drop sizes: median
  Range diameter_sigma{0.25, 0.6};       // and log standard deviation
  Range near_m{0.1, 1.0}, far_m{4, 25};  // depths, log-uniform between them
  Range fov_deg{40, 100};                // horizontal field of view of the lens
  Range speed_scale{0.6, 1.4};           // times the terminal speed (updrafts, camera motion)
  Range wind_deg{-35, 35};               // mean angle of the streaks from vertical
  Range gust_deg{0, 15};                 // amplitude of the gusts' angle swing
  Range gust_period_s{0.3, 3.0};
  // Appearance.
  Range contrast{0.3, 2.0};        // log-uniform: median log brightness ratio drop / scene
  Range bright_share{0.1, 0.95};   // share of drops brighter than the scene behind them
  Range focus_m{0.5, 20};          // focus distance; the defocus blur grows with |1/z - 1/focus|
  Range blur_px_dioptre{0, 1};     // blur sigma (px) per dioptre of defocus (the aperture)
  Range splash_share{0, 0.3};      // splashes per drop, on the lower half of the image
  Range lens_drops_per_s{0, 0.5};  // large slow blobs of drops on the lens
  // Sensor.
  Range threshold_on{0.1, 0.4}, threshold_off{0.1, 0.4};  // log-intensity contrast
  Range mismatch{0.0, 0.06};                              // per-pixel threshold sigma / mean
  Range refractory_us{0, 1500};
  Range cutoff_hz{300, 5000};        // log-uniform: the pixels' bandwidth (first-order low-pass)
  Range jitter_us{0, 150};           // timestamp jitter sigma
  Range shot_noise_hz{0.005, 0.5};   // log-uniform, per pixel (background activity)
  Range leak_hz{0.0, 0.1};           // ON leak events per pixel
  Range hot_pixel_share{0.0, 2e-4};  // share of pixels that fire on their own
  Range hot_rate_hz{20, 1000};       // log-uniform
};

/// One sequence's draw from StreakRanges: what a particular camera in a particular rain is.
struct StreakDraw {
  bool snow = false;
  double density_scale = 1, diameter_median_mm = 1, diameter_sigma = 0.4;
  double near_m = 0.5, far_m = 10, fov_deg = 60, speed_scale = 1;
  double wind_deg = 0, gust_deg = 0, gust_period_s = 1, gust_phase = 0;
  double contrast = 0.5, bright_share = 0.7, focus_m = 5, blur_px_dioptre = 1;
  double splash_share = 0, lens_drops_per_s = 0;
  double threshold_on = 0.25, threshold_off = 0.25, mismatch = 0.03;
  double refractory_us = 100, cutoff_hz = 1000, jitter_us = 0;
  double shot_noise_hz = 0.05, leak_hz = 0, hot_pixel_share = 0, hot_rate_hz = 100;

  /// Every field drawn from `ranges` with a generator seeded by `seed`. Throws
  /// std::invalid_argument naming the field of a range with lo > hi, a negative lower bound
  /// or (log-uniform fields) a lower bound <= 0.
  static StreakDraw draw(const StreakRanges& ranges, uint64_t seed);
  /// Throws std::invalid_argument naming the first field outside its physical domain.
  void validate() const;
  std::string json() const;  // one JSON object, the fields by name (summary.json)
};

/// Visible drops per second in the view at `rate_mm_h`, before density_scale: 3,000 at 50 mm/h,
/// proportional to the rate^0.6. The same for every sensor size: a sensor with more pixels sees
/// the same drops through the same field of view, each over more pixels.
double streak_drops_per_s(double rate_mm_h);

/// The rain of one sequence, emitted window after window. Deterministic for (draw, seed) and
/// independent of how the time axis is cut into emit() calls.
class StreakRain {
 public:
  StreakRain(int width, int height, double rate_mm_h, const StreakDraw& draw, uint64_t seed);

  /// Appends to `rain` the rain events with times in [t0, t1), sorted by time; t0 must be the
  /// previous call's t1 (0 for the first). The buffer's label column is not touched.
  void emit(int64_t t0, int64_t t1, EventBuffer& rain);
  /// emit() from where the last call ended up to t1; nothing when t1 is not later.
  void emit_until(int64_t t1, EventBuffer& rain) {
    if (t1 > emitted_until_) emit(emitted_until_, t1, rain);
  }
  /// Appends the sensor's own noise events of [t0, t1) (shot noise, leak, hot pixels), sorted
  /// by time: background, not rain. t0 must be the previous call's t1.
  void emit_noise(int64_t t0, int64_t t1, EventBuffer& noise);

  /// Counts so far, for the summary and the tests.
  uint64_t drops() const { return drops_; }
  uint64_t refractory_dropped() const { return refractory_dropped_; }
  const std::vector<uint32_t>& hot_pixels() const { return hot_; }  // y * width + x
  /// The pixel's ON and OFF thresholds (with its mismatch).
  double threshold(int x, int y, bool on) const;

  /// One blob's pass, the unit every drop, splash and lens drop is made of (public for the
  /// tests): centre (x0, y0) at time t0 (us), velocity (vx, vy) px/s, spatial sigma (px), peak
  /// log-intensity change (signed), intrinsic temporal sigma (s; 0 for a moving drop).
  struct Blob {
    double x0 = 0, y0 = 0, t0_us = 0, vx = 0, vy = 0, sigma_px = 1, amplitude = 0.5, life_s = 0;
    uint64_t key = 0;  // seeds the pixels' initial reference levels
  };
  /// The events of one blob, unsorted and before refractory and jitter: appended as
  /// (x, y, t, p) to `out`.
  void blob_events(const Blob& b, EventBuffer& out) const;

 private:
  void spawn_until(double t_us);
  /// Adds a blob's events to pending_, jittered (never before `start_us`).
  void add_blob(const Blob& b, double start_us);
  void add_drop(double start_us, uint64_t key);
  void add_splash(std::mt19937_64& rng, double t_us, uint64_t key);
  void add_lens_drop(double start_us, uint64_t key);

  int width_, height_;
  StreakDraw d_;
  uint64_t seed_;
  double focal_px_, drops_per_s_;
  double tau_s_;                     // the low-pass time constant, 1 / (2 pi cutoff)
  std::vector<float> mismatch_;      // [2, H * W] threshold factor per pixel: OFF, ON
  std::vector<int64_t> last_event_;  // [H * W] time of the pixel's last emitted rain event
  std::vector<uint32_t> hot_;        // hot pixels
  std::mt19937_64 spawn_rng_, lens_rng_, noise_rng_;
  double next_drop_us_ = 0, next_lens_us_ = 0, next_noise_us_ = 0;
  uint64_t drops_ = 0, lens_drops_ = 0, refractory_dropped_ = 0;
  int64_t emitted_until_ = 0, noise_until_ = 0;
  EventBuffer pending_;  // events generated but later than the last emitted window
};

}  // namespace premamba::sim
