// Rain and snow: Marshall-Palmer drop sizes, fall speeds, a particle field in the view frustum
// and its motion-blurred streaks composited over a clean frame.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <stdexcept>
#include <string>

#include "premamba/sim.hpp"

namespace premamba::sim {

namespace {

std::string num(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%g", v);
  return b;
}

void require(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument(what);
}

/// Uniform in [0, 1) from 53 random bits (the same on every standard library).
double uniform01(std::mt19937_64& rng) {
  return double(rng() >> 11) * 0x1.0p-53;
}

void check_diameters(double d_min, double d_max) {
  require(d_min >= 0 && d_max > d_min && std::isfinite(d_min),
          "drop diameters must satisfy 0 <= d_min < d_max, got [" + num(d_min) + ", " + num(d_max) +
              "] mm");
}

/// Mean of the exponential distribution with rate lam (1/mm) truncated to [a, b].
double truncated_exp_mean(double lam, double a, double b) {
  const double w = b - a;
  const double e = std::exp(-lam * w);  // 0 for an unbounded range
  if (e == 0) return a + 1 / lam;
  return a + 1 / lam - w * e / -std::expm1(-lam * w);
}

/// Inverse CDF of the exponential distribution with rate lam truncated to [a, b].
double truncated_exp_sample(double lam, double a, double b, double u) {
  const double mass = -std::expm1(-lam * (b - a));  // 1 - exp(-lam (b - a))
  const double d = a - std::log1p(-u * mass) / lam;
  return std::min(b, std::max(a, d));
}

/// floor() as an int, without the libm call.
inline int ifloor(double x) {
  const int t = int(x);
  return t > x ? t - 1 : t;
}

constexpr double kSquare = 0.886226925452758;  // sqrt(pi) / 2: square with a disc's area
constexpr double kSampleStep = 0.4;            // px between swept footprint samples

}  // namespace

// ------------------------------------------------------------------------------------------------
// Drop sizes and fall speeds

double marshall_palmer_lambda(double rate_mm_h) {
  require(rate_mm_h > 0 && std::isfinite(rate_mm_h),
          "rain rate must be > 0 mm/h, got " + num(rate_mm_h));
  return 4.1 * std::pow(rate_mm_h, -0.21);
}

double marshall_palmer_density(double rate_mm_h, double d_min_mm, double d_max_mm) {
  const double lam = marshall_palmer_lambda(rate_mm_h);
  check_diameters(d_min_mm, d_max_mm);
  return kMarshallPalmerN0 / lam * (std::exp(-lam * d_min_mm) - std::exp(-lam * d_max_mm));
}

double marshall_palmer_mean_diameter(double rate_mm_h, double d_min_mm, double d_max_mm) {
  const double lam = marshall_palmer_lambda(rate_mm_h);
  check_diameters(d_min_mm, d_max_mm);
  return truncated_exp_mean(lam, d_min_mm, d_max_mm);
}

double sample_drop_diameter(double rate_mm_h, double d_min_mm, double d_max_mm,
                            std::mt19937_64& rng) {
  const double lam = marshall_palmer_lambda(rate_mm_h);
  check_diameters(d_min_mm, d_max_mm);
  return truncated_exp_sample(lam, d_min_mm, d_max_mm, uniform01(rng));
}

double terminal_velocity(double diameter_mm) {
  require(diameter_mm >= 0, "drop diameter must be >= 0, got " + num(diameter_mm));
  return std::max(0.0, 9.65 - 10.3 * std::exp(-0.6 * diameter_mm));
}

double snow_fall_velocity(double diameter_mm) {
  require(diameter_mm >= 0, "flake diameter must be >= 0, got " + num(diameter_mm));
  return 0.8 * std::pow(diameter_mm, 0.16);
}

// ------------------------------------------------------------------------------------------------
// Particle field

ParticleField::ParticleField(const PinholeCamera& cam, const ParticleOptions& opt, uint64_t seed)
    : cam_(cam), opt_(opt), rng_(seed) {
  require(cam.width > 0 && cam.height > 0, "camera size must be > 0, got " +
                                               std::to_string(cam.width) + "x" +
                                               std::to_string(cam.height));
  require(cam.focal_px > 0, "camera focal_px must be > 0, got " + num(cam.focal_px));
  require(cam.exposure_s > 0, "camera exposure_s must be > 0, got " + num(cam.exposure_s));
  require(
      cam.aperture_f > 0 && cam.pixel_pitch_m > 0 && cam.focus_m > cam.focal_px * cam.pixel_pitch_m,
      "camera needs aperture_f > 0, pixel_pitch_m > 0 and focus_m beyond the focal length, "
      "got f/" +
          num(cam.aperture_f) + ", pitch " + num(cam.pixel_pitch_m) + " m, focus " +
          num(cam.focus_m) + " m");
  require(opt.rate_mm_h > 0 && std::isfinite(opt.rate_mm_h),
          "rain rate must be > 0 mm/h, got " + num(opt.rate_mm_h));
  require(opt.near_m > 0, "near_m must be > 0, got " + num(opt.near_m));
  require(opt.far_m > opt.near_m && std::isfinite(opt.far_m),
          "near_m must be < far_m, got near " + num(opt.near_m) + ", far " + num(opt.far_m));
  require(opt.attenuation_m > 0, "attenuation_m must be > 0, got " + num(opt.attenuation_m));
  require(opt.min_alpha >= 0 && opt.min_alpha < 1,
          "min_alpha must be in [0, 1), got " + num(opt.min_alpha));
  require(opt.brightness >= 0, "brightness must be >= 0, got " + num(opt.brightness));
  check_diameters(opt.d_min_mm, opt.d_max_mm);
  if (opt.kind == ParticleKind::Snow) {
    check_diameters(opt.snow_d_min_mm, opt.snow_d_max_mm);
    require(opt.snow_scale_mm > 0, "snow_scale_mm must be > 0, got " + num(opt.snow_scale_mm));
    d_lo_ = opt.snow_d_min_mm;
    d_hi_ = opt.snow_d_max_mm;
    lambda_ = 1 / opt.snow_scale_mm;
  } else {
    d_lo_ = opt.d_min_mm;
    d_hi_ = opt.d_max_mm;
    lambda_ = marshall_palmer_lambda(opt.rate_mm_h);
  }

  // The slab is the frustum widened by a margin that holds every streak reaching the frame.
  const double f = cam.focal_px;
  const double speed = fall_speed(d_hi_) + std::fabs(opt.wind_x_mps) + std::fabs(opt.wind_z_mps) +
                       (opt.kind == ParticleKind::Snow ? opt.snow_drift_mps : 0.0);
  double margin = f * speed * cam.exposure_s / opt.near_m + f * d_hi_ * 1e-3 / opt.near_m +
                  cam.blur_px(opt.near_m) + 2;
  margin = std::min(margin, double(std::max(cam.width, cam.height)));
  a0_ = -(cam.cx + margin) / f;
  a1_ = (cam.width - cam.cx + margin) / f;
  b0_ = -(cam.cy + margin) / f;
  b1_ = (cam.height - cam.cy + margin) / f;

  {
    const double fm = cam.focal_px * cam.pixel_pitch_m;  // as PinholeCamera::blur_px
    blur_k_ = fm * fm / (cam.aperture_f * (cam.focus_m - fm)) / cam.pixel_pitch_m;
  }
  min_alpha_ = opt.min_alpha;
  build_far_table(min_alpha_);
  double n = expected_count();
  if (n > double(opt.max_particles)) {
    // Raise the threshold (bisection in log) until the culled slab fits the cap.
    double lo = std::log(std::max(min_alpha_, 1e-5)), hi = 0;
    for (int it = 0; it < 40; ++it) {
      const double mid = 0.5 * (lo + hi);
      build_far_table(std::exp(mid));
      if (expected_count() > double(opt.max_particles))
        lo = mid;
      else
        hi = mid;
    }
    min_alpha_ = std::exp(hi);
    build_far_table(min_alpha_);
    n = expected_count();
  }
  const size_t count = std::min<size_t>(opt.max_particles, size_t(std::llround(n)));
  particles_.resize(count);
  far_.resize(count);
  for (size_t i = 0; i < count; ++i) {
    Particle& p = particles_[i];
    p.diameter_mm = sample_diameter(rng_);
    if (opt_.kind == ParticleKind::Snow) {
      p.phase = 2 * M_PI * uniform01(rng_);
      p.flutter_hz = 0.3 + 0.9 * uniform01(rng_);
    } else {
      p.phase = 0;
      p.flutter_hz = 0;
    }
    spawn_in_volume(p, rng_);
    set_velocity(p, 0);
    far_[i] = far_limit(p.diameter_mm);
  }
}

double ParticleField::fall_speed(double d_mm) const {
  return opt_.kind == ParticleKind::Snow ? snow_fall_velocity(d_mm) : terminal_velocity(d_mm);
}

double ParticleField::peak_alpha(double d_mm, double z_m) const {
  if (!(z_m > 0) || !(d_mm > 0)) return 0;
  const double f = cam_.focal_px;
  const double side_d = kSquare * d_mm * 1e-3 * f / z_m;
  const double side = std::max(side_d, blur_k_ * std::fabs(z_m - cam_.focus_m) / z_m);
  const double opacity = (side_d / side) * (side_d / side) * std::exp(-z_m / opt_.attenuation_m);
  const double v = std::hypot(fall_speed(d_mm), opt_.wind_x_mps);
  const double len = f * v * cam_.exposure_s / z_m;  // streak length, px
  const double across = std::min(1.0, side);
  const double along = len > 0 ? std::min(across, side / len) : across;
  return opacity * across * along;
}

void ParticleField::build_far_table(double min_alpha) {
  constexpr int kGrid = 65, kSteps = 256;
  far_table_.assign(kGrid, opt_.far_m);
  const double nz = opt_.near_m, fz = opt_.far_m;
  if (min_alpha > 0) {
    for (int g = 0; g < kGrid; ++g) {
      const double d = d_lo_ + (d_hi_ - d_lo_) * g / (kGrid - 1);
      auto z_at = [&](int k) { return nz * std::pow(fz / nz, double(k) / kSteps); };
      int k = kSteps;
      while (k >= 0 && peak_alpha(d, z_at(k)) < min_alpha) --k;
      if (k < 0) {
        far_table_[g] = nz;  // never visible: no volume
      } else if (k < kSteps) {
        double lo = z_at(k), hi = z_at(k + 1);  // visible at lo, not at hi
        for (int it = 0; it < 40; ++it) {
          const double mid = 0.5 * (lo + hi);
          (peak_alpha(d, mid) >= min_alpha ? lo : hi) = mid;
        }
        far_table_[g] = lo;
      }
    }
  }
  build_count_table();
}

double ParticleField::far_limit(double d_mm) const {
  const int n = int(far_table_.size());
  double u = (d_mm - d_lo_) / (d_hi_ - d_lo_) * (n - 1);
  u = std::min(double(n - 1), std::max(0.0, u));
  const int i = std::min(n - 2, int(u));
  const double a = u - i;
  return far_table_[i] * (1 - a) + far_table_[i + 1] * a;
}

void ParticleField::build_count_table() {
  // Number density: Marshall-Palmer over [d_min, d_max] for the rate (snow: the same number of
  // flakes as rain drops at the water-equivalent rate), spread over [d_lo, d_hi] by the size
  // distribution; each diameter fills the frustum slab [near, far_limit(D)]. count_cdf_[i] is
  // the expected number of particles with a diameter below bin edge i.
  constexpr int kBins = 2048;
  const double n_total = marshall_palmer_density(opt_.rate_mm_h, opt_.d_min_mm, opt_.d_max_mm);
  const double mass = -std::expm1(-lambda_ * (d_hi_ - d_lo_));
  const double area = (a1_ - a0_) * (b1_ - b0_);
  const double n3 = opt_.near_m * opt_.near_m * opt_.near_m;
  const double h = (d_hi_ - d_lo_) / kBins;
  count_cdf_.assign(kBins + 1, 0.0);
  for (int i = 0; i < kBins; ++i) {
    const double a = i * h, b = (i + 1) * h;  // offsets from d_lo
    const double share = (std::exp(-lambda_ * a) - std::exp(-lambda_ * b)) / mass;
    const double z = far_limit(d_lo_ + a + 0.5 * h);
    count_cdf_[size_t(i) + 1] =
        count_cdf_[size_t(i)] + n_total * share * area * (z * z * z - n3) / 3;
  }
}

double ParticleField::sample_diameter(std::mt19937_64& rng) const {
  // The bin by its share of the count, then the size distribution within the bin.
  const double total = count_cdf_.back();
  const int bins = int(count_cdf_.size()) - 1;
  const double h = (d_hi_ - d_lo_) / bins;
  const double u = uniform01(rng), v = uniform01(rng);
  if (!(total > 0)) return truncated_exp_sample(lambda_, d_lo_, d_hi_, v);
  const auto it = std::upper_bound(count_cdf_.begin(), count_cdf_.end(), u * total);
  const int bin = std::min(bins - 1, std::max(0, int(it - count_cdf_.begin()) - 1));
  const double a = d_lo_ + bin * h;
  return truncated_exp_sample(lambda_, a, a + h, v);
}

void ParticleField::spawn_in_volume(Particle& p, std::mt19937_64& rng) const {
  const double nz = opt_.near_m, fz = far_limit(p.diameter_mm);
  const double n3 = nz * nz * nz;
  p.Z = std::cbrt(n3 + uniform01(rng) * (fz * fz * fz - n3));  // density ~ Z^2 in a frustum
  p.X = (a0_ + uniform01(rng) * (a1_ - a0_)) * p.Z;
  p.Y = (b0_ + uniform01(rng) * (b1_ - b0_)) * p.Z;
}

void ParticleField::set_velocity(Particle& p, double t) const {
  p.vx = opt_.wind_x_mps;
  p.vy = fall_speed(p.diameter_mm);
  p.vz = opt_.wind_z_mps;
  if (opt_.kind == ParticleKind::Snow) {
    const double w = 2 * M_PI * p.flutter_hz;
    p.vx += opt_.snow_drift_mps * std::sin(w * t + p.phase);
    p.vz += 0.5 * opt_.snow_drift_mps * std::cos(w * t + p.phase);
  }
}

void ParticleField::set_particles(std::vector<Particle> p) {
  for (const Particle& q : p)
    require(q.Z > 0 && q.diameter_mm > 0,
            "set_particles: particles need Z > 0 and a diameter > 0, got Z " + num(q.Z) + ", D " +
                num(q.diameter_mm));
  particles_ = std::move(p);
  far_.resize(particles_.size());
  // A particle placed beyond its culling depth keeps a slab that reaches it.
  for (size_t i = 0; i < particles_.size(); ++i)
    far_[i] = std::max(far_limit(particles_[i].diameter_mm), std::min(particles_[i].Z, opt_.far_m));
}

void ParticleField::respawn(Particle& p, double dt) {
  // Inflow through each face of the slab: max(0, -u.n) times the face area (the side faces
  // pass through the camera centre: X = a Z, Y = b Z).
  const double ux = opt_.wind_x_mps, uy = fall_speed(p.diameter_mm), uz = opt_.wind_z_mps;
  const double nz = opt_.near_m, fz = far_limit(p.diameter_mm);
  const double sa = (a1_ - a0_), sb = (b1_ - b0_);
  const double side = 0.5 * (fz * fz - nz * nz);
  const double flux[6] = {
      std::max(0.0, uz) * sa * sb * nz * nz,     // near face
      std::max(0.0, -uz) * sa * sb * fz * fz,    // far face
      std::max(0.0, ux - a0_ * uz) * sb * side,  // left (X = a0 Z)
      std::max(0.0, a1_ * uz - ux) * sb * side,  // right
      std::max(0.0, uy - b0_ * uz) * sa * side,  // top (Y = b0 Z)
      std::max(0.0, b1_ * uz - uy) * sa * side,  // bottom
  };
  double total = 0;
  for (double f : flux) total += f;
  if (!(total > 0) || fz <= nz) {
    spawn_in_volume(p, rng_);
    return;
  }
  double pick = uniform01(rng_) * total;
  int face = 0;
  while (face < 5 && pick >= flux[face]) pick -= flux[face++];
  const double u1 = uniform01(rng_), u2 = uniform01(rng_);
  auto side_z = [&] { return std::sqrt(nz * nz + u1 * (fz * fz - nz * nz)); };  // pdf ~ Z
  switch (face) {
    case 0:
    case 1:
      p.Z = face == 0 ? nz : fz;
      p.X = (a0_ + u1 * sa) * p.Z;
      p.Y = (b0_ + u2 * sb) * p.Z;
      break;
    case 2:
    case 3:
      p.Z = side_z();
      p.X = (face == 2 ? a0_ : a1_) * p.Z;
      p.Y = (b0_ + u2 * sb) * p.Z;
      break;
    default:
      p.Z = side_z();
      p.X = (a0_ + u2 * sa) * p.Z;
      p.Y = (face == 4 ? b0_ : b1_) * p.Z;
      break;
  }
  // Entered at a uniformly random moment of the step: move it inwards for the rest.
  const double s = uniform01(rng_) * dt;
  p.X += ux * s;
  p.Y += uy * s;
  p.Z += uz * s;
  const bool inside = p.Z >= nz && p.Z <= fz && p.X >= a0_ * p.Z && p.X <= a1_ * p.Z &&
                      p.Y >= b0_ * p.Z && p.Y <= b1_ * p.Z;
  if (!inside) spawn_in_volume(p, rng_);
}

void ParticleField::advance_to(double t_s) {
  require(t_s >= t_, "advance_to: time must not decrease (at " + num(t_) + " s, asked for " +
                         num(t_s) + " s)");
  const double dt = t_s - t_;
  if (dt == 0) return;
  const bool snow = opt_.kind == ParticleKind::Snow;
  const double nz = opt_.near_m;
  for (size_t i = 0; i < particles_.size(); ++i) {
    Particle& p = particles_[i];
    if (snow) {
      // The flutter velocity integrated exactly over the step.
      const double w = 2 * M_PI * p.flutter_hz, a = opt_.snow_drift_mps;
      const double ph0 = w * t_ + p.phase, ph1 = w * t_s + p.phase;
      p.X += opt_.wind_x_mps * dt + (w > 0 ? a / w * (std::cos(ph0) - std::cos(ph1)) : 0);
      p.Z += opt_.wind_z_mps * dt + (w > 0 ? 0.5 * a / w * (std::sin(ph1) - std::sin(ph0)) : 0);
      p.Y += fall_speed(p.diameter_mm) * dt;
    } else {
      p.X += p.vx * dt;
      p.Y += p.vy * dt;
      p.Z += p.vz * dt;
    }
    const double fz = far_[i];
    const bool inside = p.Z >= nz && p.Z <= fz && p.X >= a0_ * p.Z && p.X <= a1_ * p.Z &&
                        p.Y >= b0_ * p.Z && p.Y <= b1_ * p.Z;
    if (!inside) respawn(p, dt);
    if (snow) set_velocity(p, t_s);
  }
  // Every 20 ms of simulated time, order the particles by where they are seen (bands of 4 rows,
  // then columns): render() then walks the frame almost in memory order.
  if (std::floor(t_s / 0.02) != std::floor(t_ / 0.02)) sort_by_image_position();
  t_ = t_s;
}

void ParticleField::sort_by_image_position() {
  const double f = cam_.focal_px;
  std::vector<std::pair<int64_t, uint32_t>> key(particles_.size());
  for (size_t i = 0; i < particles_.size(); ++i) {
    const Particle& p = particles_[i];
    const double y = std::min(1e6, std::max(-1e6, cam_.cy + f * p.Y / p.Z));
    const double x = std::min(1e6, std::max(-1e6, cam_.cx + f * p.X / p.Z));
    key[i] = {int64_t(std::floor(y / 4)) * 4000000 + int64_t(std::floor(x)), uint32_t(i)};
  }
  std::sort(key.begin(), key.end());  // (key, index) pairs: a total order
  std::vector<Particle> sorted(particles_.size());
  std::vector<double> far(particles_.size());
  for (size_t i = 0; i < key.size(); ++i) {
    sorted[i] = particles_[key[i].second];
    far[i] = far_[key[i].second];
  }
  particles_.swap(sorted);
  far_.swap(far);
}

// ------------------------------------------------------------------------------------------------
// Rendering

namespace {

/// The q-quantile of the frame (histogram of 1024 bins over [0, 1], interpolated in the bin).
double frame_quantile(const float* v, size_t n, double q) {
  constexpr int kBins = 1024;
  std::vector<uint32_t> hist(kBins, 0);
  for (size_t i = 0; i < n; ++i) {
    const float x = std::min(1.0f, std::max(0.0f, v[i]));
    hist[std::min(kBins - 1, int(x * kBins))]++;
  }
  const double target = q * double(n);
  double cum = 0;
  for (int b = 0; b < kBins; ++b) {
    if (cum + hist[b] >= target && hist[b] > 0) return (b + (target - cum) / hist[b]) / kBins;
    cum += hist[b];
  }
  return 1.0;
}

}  // namespace

void ParticleField::render(const float* clean, float* composite, float* alpha) const {
  const int W = cam_.width, H = cam_.height;
  const size_t npx = size_t(W) * size_t(H);
  const double f = cam_.focal_px, cx = cam_.cx, cy = cam_.cy, T = cam_.exposure_s;
  float* trans = alpha;  // transmittance prod(1 - alpha_i) first, alpha at the end
  std::fill(trans, trans + npx, 1.0f);

  const double inv_att = 1 / opt_.attenuation_m, focus = cam_.focus_m;
  const double dscale = kSquare * 1e-3 * f;  // side of the drop's square per mm at 1 m, px
  constexpr int kLocal = 256;
  float local[kLocal], ox[64];
  std::vector<float> big, big_ox;
  for (const Particle& p : particles_) {
    const double z2 = p.Z, z1 = p.Z - p.vz * T;
    if (!(z2 > 1e-3) || !(z1 > 1e-3)) continue;
    const double iz2 = 1 / z2, iz1 = 1 / z1;
    const double x2 = cx + f * p.X * iz2, y2 = cy + f * p.Y * iz2;
    const double x1 = cx + f * (p.X - p.vx * T) * iz1, y1 = cy + f * (p.Y - p.vy * T) * iz1;
    const double side_d = dscale * p.diameter_mm * iz2;
    const double side = std::max(side_d, blur_k_ * std::fabs(z2 - focus) * iz2);
    const double ddx = x2 - x1, ddy = y2 - y1;
    const double len = std::sqrt(ddx * ddx + ddy * ddy);
    // Samples every kSampleStep px along the streak; each sample's box is stretched to the step
    // (opacity scaled to keep its energy) so that consecutive boxes tile the streak without gaps
    // even for drops smaller than the step.
    const double steps = len / kSampleStep;
    int k_samples = int(steps);
    k_samples = std::max(1, k_samples + (k_samples < steps ? 1 : 0));
    const double h = 0.5 * side;
    const double hx = std::max(h, 0.5 * std::fabs(ddx) / k_samples);
    const double hy = std::max(h, 0.5 * std::fabs(ddy) / k_samples);
    const double bx0 = std::min(x1, x2) - hx, bx1 = std::max(x1, x2) + hx;
    const double by0 = std::min(y1, y2) - hy, by1 = std::max(y1, y2) + hy;
    if (bx1 <= 0 || by1 <= 0 || bx0 >= W || by0 >= H) continue;
    const double across = std::min(1.0, side);
    const double along = len > 0 ? std::min(across, side / len) : across;
    const double r = side_d / side;
    double opacity = r * r;
    if (!(opacity * across * along >= min_alpha_)) continue;  // before the attenuation: cheap
    opacity *= std::exp(-z2 * inv_att);
    if (!(opacity > 0) || opacity * across * along < min_alpha_) continue;  // see peak_alpha

    const int ix0 = std::max(0, ifloor(std::max(-1.0, bx0)));
    const int ix1 = std::min(W - 1, ifloor(std::min(double(W), bx1)));
    const int iy0 = std::max(0, ifloor(std::max(-1.0, by0)));
    const int iy1 = std::min(H - 1, ifloor(std::min(double(H), by1)));
    const int bw = ix1 - ix0 + 1, bh = iy1 - iy0 + 1;
    const size_t cells = size_t(bw) * size_t(bh);
    float* acc = local;
    if (cells > size_t(kLocal)) {
      big.assign(cells, 0.0f);
      acc = big.data();
    } else {
      std::fill_n(acc, cells, 0.0f);
    }
    float* oxp = ox;
    if (bw > 64) {
      big_ox.resize(size_t(bw));
      oxp = big_ox.data();
    }

    const double wk = opacity * (side * side) / (4 * hx * hy) / k_samples;
    for (int k = 0; k < k_samples; ++k) {
      const double s = (k + 0.5) / k_samples;
      const double qx = x1 + s * ddx, qy = y1 + s * ddy;
      const double sx0 = qx - hx, sx1 = qx + hx, sy0 = qy - hy, sy1 = qy + hy;
      const int cx0 = std::max(ix0, ifloor(std::max(-1.0, sx0)));
      const int cx1 = std::min(ix1, ifloor(std::min(double(W), sx1)));
      const int cy0 = std::max(iy0, ifloor(std::max(-1.0, sy0)));
      const int cy1 = std::min(iy1, ifloor(std::min(double(H), sy1)));
      if (cx0 > cx1 || cy0 > cy1) continue;
      for (int x = cx0; x <= cx1; ++x)
        oxp[x - ix0] = float(std::min(x + 1.0, sx1) - std::max(double(x), sx0));
      for (int y = cy0; y <= cy1; ++y) {
        const float wy = float(wk * (std::min(y + 1.0, sy1) - std::max(double(y), sy0)));
        float* row = acc + size_t(y - iy0) * size_t(bw);
        for (int x = cx0; x <= cx1; ++x) row[x - ix0] += wy * oxp[x - ix0];
      }
    }
    for (int y = iy0; y <= iy1; ++y) {
      const float* a = acc + size_t(y - iy0) * size_t(bw);
      float* t = trans + size_t(y) * size_t(W);
      for (int x = ix0; x <= ix1; ++x) {
        const float ai = a[x - ix0];
        if (ai > 0) t[x] *= 1.0f - std::min(1.0f, ai);
      }
    }
  }

  const Radiance rad = radiance(clean);
  for (size_t i = 0; i < npx; ++i) {
    const float a = std::min(1.0f, std::max(0.0f, 1.0f - trans[i]));
    alpha[i] = a;
    const float b = clean[i];
    const float drop = rad.over(b);
    composite[i] = std::max(1e-4f, b + a * (drop - b));
  }
}

ParticleField::Radiance ParticleField::radiance(const float* clean) const {
  // 0.94 of the environment plus 0.06 of the background (see render).
  const size_t npx = size_t(cam_.width) * size_t(cam_.height);
  const double env = std::max(opt_.environment, frame_quantile(clean, npx, 0.9));
  return {float(opt_.brightness * 0.94 * env), float(opt_.brightness * 0.06)};
}

}  // namespace premamba::sim
