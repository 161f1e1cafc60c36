// The event-space rain generator (streak_rain.hpp; docs/generators.md for the ranges).
//
// A blob of spatial sigma s (px) moving at speed v (px/s) gives a pixel at lateral distance l
// from its path a log-intensity bump A exp(-l^2 / 2 s^2) exp(-(t - t_p)^2 / 2 s_t^2), s_t = s / v
// (a static blob: its own temporal sigma). The pixel's first-order low-pass (time constant tau)
// widens the bump to s' = sqrt(s_t^2 + tau^2) and lowers its peak to A / sqrt(1 + tau^2 / (2 pi
// s_t^2)) (the area over tau for a short bump, the bump for a long one). A pixel that last fired at
// reference r0 (drawn in
// (-theta, 0]: the pixel's state before the drop is unknown) fires ON at each level r0 + k theta_on
// the bump rises through and OFF at each level it falls back through, at the exact times
// t_p -/+ s' sqrt(2 ln(A' / level)) (mirrored for a dark drop).
#include "premamba/streak_rain.hpp"

#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>
#include <numeric>
#include <stdexcept>
#include <tuple>

#include "sim/simulate_internal.hpp"

namespace premamba::sim {

using detail::mix;

namespace {

constexpr double kPi = 3.14159265358979323846;

[[noreturn]] void bad(const std::string& field, const std::string& what) {
  throw std::invalid_argument("streak rain: " + field + " " + what);
}

double uniform01(uint64_t h) {  // a hash to [0, 1)
  return double(h >> 11) * (1.0 / 9007199254740992.0);
}

/// Terminal fall speed of a rain drop of diameter d mm, m/s: the polynomial fit of Brandes,
/// Zhang and Vivekanandan (2002, J. Appl. Meteor. 41) to measured speeds, not the physics
/// renderer's law (Atlas et al. 1973). Held at its maximum past 6 mm, at least 0.3 m/s.
double brandes_fall_speed(double d_mm) {
  const double d = std::min(d_mm, 6.0);
  return std::max(0.3, -0.1021 + d * (4.932 + d * (-0.9551 + d * (0.07934 - 0.002362 * d))));
}

}  // namespace

double streak_drops_per_s(double rate_mm_h) {
  return 3000.0 * std::pow(std::max(rate_mm_h, 0.0) / 50.0, 0.6);
}

// ---------------------------------------------------------------------------------------------
// The per-sequence draw

StreakDraw StreakDraw::draw(const StreakRanges& r, uint64_t seed) {
  std::mt19937_64 rng(mix(seed, 0x57EAu));
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  const auto uni = [&](const Range& x, const char* name) {
    if (!(x.lo <= x.hi) || !std::isfinite(x.lo) || !std::isfinite(x.hi))
      bad(name, "range [" + std::to_string(x.lo) + ", " + std::to_string(x.hi) + "] is empty");
    return x.lo + (x.hi - x.lo) * u01(rng);
  };
  const auto logu = [&](const Range& x, const char* name) {
    if (x.lo == x.hi) return uni(x, name);  // a constant (0 included)
    if (!(x.lo > 0))
      bad(name, "range must start above 0 (log-uniform), got " + std::to_string(x.lo));
    const Range l{std::log(x.lo), std::log(x.hi)};
    return std::exp(uni(l, name));
  };
  StreakDraw d;
  d.snow = r.snow;
  d.density_scale = logu(r.density_scale, "density_scale");
  d.diameter_median_mm = uni(r.diameter_median_mm, "diameter_median_mm");
  d.diameter_sigma = uni(r.diameter_sigma, "diameter_sigma");
  d.near_m = uni(r.near_m, "near_m");
  d.far_m = uni(r.far_m, "far_m");
  d.fov_deg = uni(r.fov_deg, "fov_deg");
  d.speed_scale = uni(r.speed_scale, "speed_scale");
  d.wind_deg = uni(r.wind_deg, "wind_deg");
  d.gust_deg = uni(r.gust_deg, "gust_deg");
  d.gust_period_s = uni(r.gust_period_s, "gust_period_s");
  d.gust_phase = 2 * kPi * u01(rng);
  d.contrast = logu(r.contrast, "contrast");
  d.bright_share = uni(r.bright_share, "bright_share");
  d.focus_m = uni(r.focus_m, "focus_m");
  d.blur_px_dioptre = uni(r.blur_px_dioptre, "blur_px_dioptre");
  d.splash_share = uni(r.splash_share, "splash_share");
  d.lens_drops_per_s = uni(r.lens_drops_per_s, "lens_drops_per_s");
  d.threshold_on = uni(r.threshold_on, "threshold_on");
  d.threshold_off = uni(r.threshold_off, "threshold_off");
  d.mismatch = uni(r.mismatch, "mismatch");
  d.refractory_us = uni(r.refractory_us, "refractory_us");
  d.cutoff_hz = logu(r.cutoff_hz, "cutoff_hz");
  d.jitter_us = uni(r.jitter_us, "jitter_us");
  d.shot_noise_hz = logu(r.shot_noise_hz, "shot_noise_hz");
  d.leak_hz = uni(r.leak_hz, "leak_hz");
  d.hot_pixel_share = uni(r.hot_pixel_share, "hot_pixel_share");
  d.hot_rate_hz = logu(r.hot_rate_hz, "hot_rate_hz");
  d.validate();
  return d;
}

void StreakDraw::validate() const {
  const auto positive = [](double v, const char* name) {
    if (!(v > 0) || !std::isfinite(v)) bad(name, "must be > 0, got " + std::to_string(v));
  };
  const auto non_negative = [](double v, const char* name) {
    if (!(v >= 0) || !std::isfinite(v)) bad(name, "must be >= 0, got " + std::to_string(v));
  };
  const auto share = [](double v, const char* name) {
    if (!(v >= 0 && v <= 1)) bad(name, "must be in [0, 1], got " + std::to_string(v));
  };
  positive(density_scale, "density_scale");
  positive(diameter_median_mm, "diameter_median_mm");
  non_negative(diameter_sigma, "diameter_sigma");
  positive(near_m, "near_m");
  if (!(far_m > near_m) || !std::isfinite(far_m))
    bad("far_m", "must be > near_m (" + std::to_string(near_m) + "), got " + std::to_string(far_m));
  if (!(fov_deg > 0 && fov_deg < 180))
    bad("fov_deg", "must be in (0, 180), got " + std::to_string(fov_deg));
  positive(speed_scale, "speed_scale");
  if (!(std::fabs(wind_deg) < 90))
    bad("wind_deg", "must be in (-90, 90), got " + std::to_string(wind_deg));
  non_negative(gust_deg, "gust_deg");
  positive(gust_period_s, "gust_period_s");
  positive(contrast, "contrast");
  share(bright_share, "bright_share");
  positive(focus_m, "focus_m");
  non_negative(blur_px_dioptre, "blur_px_dioptre");
  non_negative(splash_share, "splash_share");
  non_negative(lens_drops_per_s, "lens_drops_per_s");
  positive(threshold_on, "threshold_on");
  positive(threshold_off, "threshold_off");
  non_negative(mismatch, "mismatch");
  non_negative(refractory_us, "refractory_us");
  positive(cutoff_hz, "cutoff_hz");
  non_negative(jitter_us, "jitter_us");
  non_negative(shot_noise_hz, "shot_noise_hz");
  non_negative(leak_hz, "leak_hz");
  share(hot_pixel_share, "hot_pixel_share");
  non_negative(hot_rate_hz, "hot_rate_hz");
}

std::string StreakDraw::json() const {
  const nlohmann::json j = {{"snow", snow},
                            {"density_scale", density_scale},
                            {"diameter_median_mm", diameter_median_mm},
                            {"diameter_sigma", diameter_sigma},
                            {"near_m", near_m},
                            {"far_m", far_m},
                            {"fov_deg", fov_deg},
                            {"speed_scale", speed_scale},
                            {"wind_deg", wind_deg},
                            {"gust_deg", gust_deg},
                            {"gust_period_s", gust_period_s},
                            {"contrast", contrast},
                            {"bright_share", bright_share},
                            {"focus_m", focus_m},
                            {"blur_px_dioptre", blur_px_dioptre},
                            {"splash_share", splash_share},
                            {"lens_drops_per_s", lens_drops_per_s},
                            {"threshold_on", threshold_on},
                            {"threshold_off", threshold_off},
                            {"mismatch", mismatch},
                            {"refractory_us", refractory_us},
                            {"cutoff_hz", cutoff_hz},
                            {"jitter_us", jitter_us},
                            {"shot_noise_hz", shot_noise_hz},
                            {"leak_hz", leak_hz},
                            {"hot_pixel_share", hot_pixel_share},
                            {"hot_rate_hz", hot_rate_hz}};
  return j.dump();
}

// ---------------------------------------------------------------------------------------------
// The generator

StreakRain::StreakRain(int width, int height, double rate_mm_h, const StreakDraw& draw,
                       uint64_t seed)
    : width_(width), height_(height), d_(draw), seed_(seed) {
  if (width < 1 || height < 1 || width > 65536 || height > 65536)
    bad("sensor size",
        std::to_string(width) + "x" + std::to_string(height) + " (expected 1..65536 each)");
  if (!(rate_mm_h > 0) || !std::isfinite(rate_mm_h))
    bad("rate", "must be > 0 mm/h, got " + std::to_string(rate_mm_h));
  d_.validate();
  focal_px_ = 0.5 * double(width) / std::tan(0.5 * d_.fov_deg * kPi / 180.0);
  drops_per_s_ = streak_drops_per_s(rate_mm_h) * d_.density_scale;
  tau_s_ = 1.0 / (2 * kPi * d_.cutoff_hz);
  const size_t npix = size_t(width) * size_t(height);
  mismatch_.resize(2 * npix);
  std::mt19937_64 rng(mix(seed, 1));
  std::normal_distribution<double> normal(0.0, 1.0);
  for (float& m : mismatch_) m = float(std::exp(d_.mismatch * normal(rng)));
  last_event_.assign(npix, std::numeric_limits<int64_t>::min() / 2);
  const size_t hot = size_t(std::llround(d_.hot_pixel_share * double(npix)));
  if (hot > 0) {
    std::vector<uint32_t> all(npix);
    std::iota(all.begin(), all.end(), 0u);
    for (size_t i = 0; i < hot; ++i)  // partial Fisher-Yates
      std::swap(all[i], all[i + size_t(rng() % (npix - i))]);
    hot_.assign(all.begin(), all.begin() + long(hot));
    std::sort(hot_.begin(), hot_.end());
  }
  spawn_rng_.seed(mix(seed, 2));
  lens_rng_.seed(mix(seed, 3));
  noise_rng_.seed(mix(seed, 4));
  std::exponential_distribution<double> gap(1.0);
  next_drop_us_ = gap(spawn_rng_) * 1e6 / drops_per_s_;
  next_lens_us_ = d_.lens_drops_per_s > 0 ? gap(lens_rng_) * 1e6 / d_.lens_drops_per_s : HUGE_VAL;
  const double noise_rate =
      (d_.shot_noise_hz + d_.leak_hz) * double(npix) + double(hot_.size()) * d_.hot_rate_hz;
  next_noise_us_ = noise_rate > 0 ? gap(noise_rng_) * 1e6 / noise_rate : HUGE_VAL;
}

double StreakRain::threshold(int x, int y, bool on) const {
  const size_t px = size_t(y) * size_t(width_) + size_t(x);
  return (on ? d_.threshold_on : d_.threshold_off) *
         double(mismatch_[(on ? size_t(width_) * size_t(height_) : 0) + px]);
}

void StreakRain::blob_events(const Blob& b, EventBuffer& out) const {
  // A pixel whose reference was just under its next level fires at any bump; bumps under a
  // tenth of the threshold are left out (at most a 10 % chance to fire), which bounds a blob's
  // reach. theta_min is under every pixel's threshold (3 sigma of mismatch).
  const double theta_min =
      0.1 * std::min(d_.threshold_on, d_.threshold_off) * std::exp(-3.0 * d_.mismatch);
  const double amp = std::fabs(b.amplitude);
  if (!(amp > theta_min) || !(b.sigma_px > 0)) return;
  const double speed = std::hypot(b.vx, b.vy);
  // Beyond this lateral distance the bump stays under every threshold (the low-pass only
  // lowers it further).
  const double reach = b.sigma_px * std::sqrt(2.0 * std::log(amp / theta_min));
  const double ux = speed > 0 ? b.vx / speed : 0, uy = speed > 0 ? b.vy / speed : 1;
  const double s_t0 =
      std::sqrt((speed > 0 ? std::pow(b.sigma_px / speed, 2) : 0.0) + b.life_s * b.life_s);
  const double s_t = std::sqrt(s_t0 * s_t0 + tau_s_ * tau_s_);  // after the low-pass
  // The low-pass' peak: the bump's area over tau for a short bump (s_t0 sqrt(2 pi) / tau), the
  // bump itself for a long one.
  const double keep = 1 / std::sqrt(1 + tau_s_ * tau_s_ / (2 * kPi * s_t0 * s_t0));
  const auto pixel = [&](int x, int y) {
    const double px = x + 0.5 - b.x0, py = y + 0.5 - b.y0;
    const double along = px * ux + py * uy, lateral = px * uy - py * ux;
    const double a = amp * keep * std::exp(-lateral * lateral / (2 * b.sigma_px * b.sigma_px));
    if (speed == 0 && std::hypot(px, py) > reach) return;
    const double tp = b.t0_us * 1e-6 + (speed > 0 ? along / speed : 0.0);  // s
    const size_t pi = size_t(y) * size_t(width_) + size_t(x);
    const bool bright = b.amplitude > 0;
    // The first edge's polarity is the drop's sign; its threshold and the way back's.
    const double th_up = threshold(x, y, bright), th_down = threshold(x, y, !bright);
    if (a < 0.1 * th_up) return;
    const double r0 = -th_up * uniform01(mix(b.key, pi));
    const uint8_t p_up = bright ? 1 : 0, p_down = bright ? 0 : 1;
    double level = r0 + th_up;
    int n_up = 0;
    for (; level <= a && n_up < 64; level += th_up, ++n_up) {
      const double dt = s_t * std::sqrt(2.0 * std::log(a / level));
      out.push_back(uint16_t(x), uint16_t(y), int64_t(std::llround((tp - dt) * 1e6)), p_up);
    }
    for (double down = r0 + n_up * th_up - th_down; down > 0 && n_up > 0; down -= th_down) {
      const double dt = s_t * std::sqrt(2.0 * std::log(a / down));
      out.push_back(uint16_t(x), uint16_t(y), int64_t(std::llround((tp + dt) * 1e6)), p_down);
    }
  };
  if (speed == 0) {
    const int x0 = std::max(0, int(std::floor(b.x0 - reach))),
              x1 = std::min(width_ - 1, int(std::ceil(b.x0 + reach)));
    const int y0 = std::max(0, int(std::floor(b.y0 - reach))),
              y1 = std::min(height_ - 1, int(std::ceil(b.y0 + reach)));
    for (int y = y0; y <= y1; ++y)
      for (int x = x0; x <= x1; ++x) pixel(x, y);
  } else {
    // Along the path's major axis (rows when it falls more than it drifts): on each line of that
    // axis, the path's position on the other one and the pixels within reach of it.
    const bool by_rows = std::fabs(uy) >= std::fabs(ux);
    const double um = by_rows ? uy : ux, un = by_rows ? ux : uy;
    const double cm = by_rows ? b.y0 : b.x0, cn = by_rows ? b.x0 : b.y0;
    const int lines = by_rows ? height_ : width_, across = by_rows ? width_ : height_;
    const double half = reach / std::fabs(um);
    for (int m = 0; m < lines; ++m) {
      const double c = cn + (m + 0.5 - cm) * un / um - 0.5;
      const int n0 = std::max(0, int(std::floor(c - half))),
                n1 = std::min(across - 1, int(std::ceil(c + half)));
      for (int n = n0; n <= n1; ++n) by_rows ? pixel(n, m) : pixel(m, n);
    }
  }
}

void StreakRain::add_blob(const Blob& b, double start_us) {
  const size_t before = pending_.size();
  blob_events(b, pending_);
  std::mt19937_64 rng(mix(b.key, 7));
  std::normal_distribution<double> jitter(0.0, 1.0);
  const int64_t floor_us = int64_t(std::ceil(start_us));
  for (size_t i = before; i < pending_.size(); ++i) {
    int64_t t = pending_.t[i];
    if (d_.jitter_us > 0)
      t += int64_t(std::llround(d_.jitter_us * std::clamp(jitter(rng), -3.0, 3.0)));
    pending_.t[i] = std::max(t, floor_us);
  }
}

void StreakRain::add_drop(double start_us, uint64_t key) {
  std::mt19937_64 rng(key);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  std::normal_distribution<double> normal(0.0, 1.0);
  const bool snow = d_.snow;
  // Size, depth (uniform in the view volume), fall speed.
  double d_mm = d_.diameter_median_mm * std::exp(d_.diameter_sigma * normal(rng));
  d_mm = snow ? std::clamp(3 * d_mm, 1.0, 15.0) : std::clamp(d_mm, 0.1, 6.0);
  // Depth log-uniform: the drops that make events are the near ones (uniform in volume, all
  // but about (near / far)^3 of them would be sub-pixel and invisible); the drop count is a
  // count of drops that can be seen (streak_drops_per_s).
  const double z = d_.near_m * std::pow(d_.far_m / d_.near_m, u01(rng));
  const double fall = (snow ? 0.5 + u01(rng) : brandes_fall_speed(d_mm)) * d_.speed_scale;
  const double v = focal_px_ * fall / z;  // px/s
  double angle = d_.wind_deg + d_.gust_deg * std::sin(2 * kPi * start_us * 1e-6 / d_.gust_period_s +
                                                      d_.gust_phase);
  if (snow) angle += 30 * (2 * u01(rng) - 1);  // flakes drift every way
  angle *= kPi / 180;
  // Apparent size (a disk of radius r is about a Gaussian of sigma r / 2), defocus, the pixel's
  // own footprint (0.3 px). At the centre of its blurred image the drop covers a share
  // r^2 / (2 sigma^2) of the pixel (at most all of it), which mixes its brightness with the
  // scene's: log(1 + share (e^C - 1)) for a drop e^C times as bright, log(1 - share (1 - e^-C))
  // for a darker one.
  const double radius = 0.5 * focal_px_ * d_mm * 1e-3 / z;
  const double blur = d_.blur_px_dioptre * std::fabs(1 / z - 1 / d_.focus_m);
  const double sigma = std::sqrt(0.25 * radius * radius + blur * blur + 0.09);
  const double share = std::min(1.0, radius * radius / (2 * sigma * sigma));
  const double c = d_.contrast * std::exp(0.5 * normal(rng));
  const double amplitude = u01(rng) < d_.bright_share ? std::log1p(share * std::expm1(c))
                                                      : std::log1p(-share * -std::expm1(-c));
  // The path: through a random point of the image; the blob enters the (widened) image at
  // start_us + 4 temporal sigmas.
  Blob b;
  b.vx = v * std::sin(angle);
  b.vy = v * std::cos(angle);
  b.sigma_px = sigma;
  b.amplitude = amplitude;
  b.key = mix(key, 1);
  const double xc = u01(rng) * width_, yc = u01(rng) * height_;
  const double ux = b.vx / v, uy = b.vy / v, margin = 3 * sigma;
  // Entry: the smallest s >= -inf where (xc, yc) + s u is inside the widened image.
  double s_in = -1e30;
  if (std::fabs(ux) > 1e-12)
    s_in = std::max(s_in, std::min((-margin - xc) / ux, (width_ + margin - xc) / ux));
  if (std::fabs(uy) > 1e-12)
    s_in = std::max(s_in, std::min((-margin - yc) / uy, (height_ + margin - yc) / uy));
  const double lead_s = 4 * std::sqrt(std::pow(sigma / v, 2) + tau_s_ * tau_s_);
  b.x0 = xc;
  b.y0 = yc;
  b.t0_us = start_us + (lead_s - s_in / v) * 1e6;
  add_blob(b, start_us);
  ++drops_;
  // A splash where it lands (on the lower half of the image), some of the time.
  if (u01(rng) < std::min(1.0, d_.splash_share) && !snow) {
    const double t_land = start_us + (lead_s + (height_ * u01(rng)) / v) * 1e6;
    add_splash(rng, t_land, mix(key, 2));
  }
}

void StreakRain::add_splash(std::mt19937_64& rng, double t_us, uint64_t key) {
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  const double x = u01(rng) * width_, y = (0.5 + 0.5 * u01(rng)) * height_;
  const int parts = 3 + int(u01(rng) * 6);
  for (int i = 0; i < parts; ++i) {
    Blob b;
    b.x0 = x + 8 * (u01(rng) - 0.5);
    b.y0 = y + 4 * (u01(rng) - 0.5);
    b.sigma_px = 0.5 + u01(rng);
    b.amplitude = (u01(rng) < d_.bright_share ? 1 : -1) * d_.contrast * (0.3 + 0.7 * u01(rng));
    b.life_s = (1 + 4 * u01(rng)) * 1e-3;
    b.t0_us = t_us + 4 * (b.life_s + tau_s_) * 1e6 + 3000 * u01(rng);
    b.key = mix(key, uint64_t(i));
    add_blob(b, t_us);
  }
}

void StreakRain::add_lens_drop(double start_us, uint64_t key) {
  std::mt19937_64 rng(key);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  Blob b;
  b.x0 = u01(rng) * width_;
  b.y0 = u01(rng) * height_;
  b.sigma_px = (0.03 + 0.1 * u01(rng)) * std::max(width_, height_);
  b.amplitude = (u01(rng) < 0.5 ? 1 : -1) * (0.3 + 0.7 * u01(rng));
  b.life_s = (10 + 60 * u01(rng)) * 1e-3;
  b.t0_us = start_us + 4 * (b.life_s + tau_s_) * 1e6;
  b.key = mix(key, 1);
  add_blob(b, start_us);
  ++lens_drops_;
}

void StreakRain::spawn_until(double t_us) {
  std::exponential_distribution<double> gap(1.0);
  while (next_drop_us_ < t_us) {
    add_drop(next_drop_us_, mix(seed_, 1000 + drops_));
    next_drop_us_ += gap(spawn_rng_) * 1e6 / drops_per_s_;
  }
  while (next_lens_us_ < t_us) {
    add_lens_drop(next_lens_us_, mix(seed_, (uint64_t(1) << 40) + lens_drops_));
    next_lens_us_ += gap(lens_rng_) * 1e6 / d_.lens_drops_per_s;
  }
}

void StreakRain::emit(int64_t t0, int64_t t1, EventBuffer& rain) {
  if (t0 != emitted_until_ || t1 < t0)
    bad("emit", "windows must follow each other: expected [" + std::to_string(emitted_until_) +
                    ", ...), got [" + std::to_string(t0) + ", " + std::to_string(t1) + ")");
  // A blob's events never come before its start, jitter included (add_blob), so every blob
  // that can put an event before t1 has started before t1.
  spawn_until(double(t1));
  // The pending events before t1 in (t, y, x, p) order, then the refractory period per pixel
  // over everything emitted so far. The order is the events' own, not the order they were
  // generated in (which depends on where time was cut: drops and lens drops are spawned in
  // separate loops), so events at the same time come out the same whatever the cuts.
  EventBuffer& p = pending_;
  std::vector<size_t> now;
  for (size_t i = 0; i < p.size(); ++i)
    if (p.t[i] < t1) now.push_back(i);
  std::sort(now.begin(), now.end(), [&](size_t a, size_t b) {
    return std::tie(p.t[a], p.y[a], p.x[a], p.p[a]) < std::tie(p.t[b], p.y[b], p.x[b], p.p[b]);
  });
  rain.reserve(rain.size() + now.size());
  const auto refractory = int64_t(std::llround(d_.refractory_us));
  for (size_t i : now) {
    int64_t& last = last_event_[size_t(p.y[i]) * size_t(width_) + p.x[i]];
    if (p.t[i] - last < refractory) {
      ++refractory_dropped_;
      continue;
    }
    last = p.t[i];
    rain.push_back(p.x[i], p.y[i], p.t[i], p.p[i]);
  }
  size_t keep = 0;
  for (size_t i = 0; i < p.size(); ++i)
    if (p.t[i] >= t1) {
      p.x[keep] = p.x[i], p.y[keep] = p.y[i], p.t[keep] = p.t[i], p.p[keep] = p.p[i];
      ++keep;
    }
  p.resize_events(keep);
  emitted_until_ = t1;
}

void StreakRain::emit_noise(int64_t t0, int64_t t1, EventBuffer& noise) {
  if (t0 != noise_until_ || t1 < t0)
    bad("emit_noise", "windows must follow each other: expected [" + std::to_string(noise_until_) +
                          ", ...), got [" + std::to_string(t0) + ", " + std::to_string(t1) + ")");
  const size_t npix = size_t(width_) * size_t(height_);
  const double shot = d_.shot_noise_hz * double(npix), leak = d_.leak_hz * double(npix),
               hot = double(hot_.size()) * d_.hot_rate_hz, total = shot + leak + hot;
  std::exponential_distribution<double> gap(1.0);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  while (next_noise_us_ < double(t1)) {
    const int64_t t = std::max(t0, int64_t(std::floor(next_noise_us_)));
    const double pick = u01(noise_rng_) * total;
    uint32_t px;
    uint8_t pol;
    if (pick < shot) {
      px = uint32_t(noise_rng_() % npix);
      pol = uint8_t(noise_rng_() & 1);
    } else if (pick < shot + leak) {
      px = uint32_t(noise_rng_() % npix);
      pol = 1;  // leakage moves the reference down: ON events
    } else {
      px = hot_[size_t(noise_rng_() % hot_.size())];
      pol = uint8_t(noise_rng_() & 1);
    }
    noise.push_back(uint16_t(px % uint32_t(width_)), uint16_t(px / uint32_t(width_)), t, pol);
    next_noise_us_ += gap(noise_rng_) * 1e6 / total;
  }
  noise_until_ = t1;
}

}  // namespace premamba::sim
