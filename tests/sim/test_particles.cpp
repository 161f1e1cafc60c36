// Rain and snow physics: Marshall-Palmer sizes, fall speeds, the camera's blur, and the particle
// field (density, stationarity, streak geometry, opacity and compositing).
#include <algorithm>
#include <cmath>
#include <functional>
#include <numeric>

#include "premamba/sim.hpp"
#include "test_support.hpp"

using namespace premamba::sim;

namespace {

double simpson(const std::function<double(double)>& f, double a, double b, int n = 20000) {
  const double h = (b - a) / n;
  double s = f(a) + f(b);
  for (int i = 1; i < n; ++i) s += f(a + i * h) * (i % 2 ? 4 : 2);
  return s * h / 3;
}

std::string invalid_message(const std::function<void()>& f) {
  try {
    f();
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "";
}

/// Particles inside the exact view frustum (no margin) between near and far.
size_t in_frustum(const ParticleField& pf, double near, double far) {
  const PinholeCamera& c = pf.camera();
  size_t n = 0;
  for (const Particle& p : pf.particles()) {
    if (p.Z < near || p.Z > far) continue;
    const double x = c.cx + c.focal_px * p.X / p.Z, y = c.cy + c.focal_px * p.Y / p.Z;
    if (x >= 0 && x <= c.width && y >= 0 && y <= c.height) ++n;
  }
  return n;
}

double frustum_volume(const PinholeCamera& c, double near, double far) {
  return (c.width / c.focal_px) * (c.height / c.focal_px) * (far * far * far - near * near * near) /
         3;
}

Particle drop_at(double x, double y, double z, double d_mm) {
  Particle p{};
  p.X = x;
  p.Y = y;
  p.Z = z;
  p.diameter_mm = d_mm;
  p.vy = terminal_velocity(d_mm);
  return p;
}

struct Frame {
  std::vector<float> clean, composite, alpha;
  explicit Frame(const PinholeCamera& c, float background)
      : clean(size_t(c.width) * size_t(c.height), background),
        composite(clean.size()),
        alpha(clean.size()) {}
  void render(const ParticleField& pf) { pf.render(clean.data(), composite.data(), alpha.data()); }
  double alpha_sum() const { return std::accumulate(alpha.begin(), alpha.end(), 0.0); }
};

}  // namespace

// ------------------------------------------------------------------------------------------------

TEST(SimRainPhysics, MarshallPalmerLambda) {
  EXPECT_DOUBLE_EQ(marshall_palmer_lambda(1), 4.1);
  EXPECT_NEAR(marshall_palmer_lambda(25), 2.0855300644365835, 1e-12);
  EXPECT_NEAR(marshall_palmer_lambda(100), 1.5587765249143009, 1e-12);
  EXPECT_GT(marshall_palmer_lambda(5), marshall_palmer_lambda(50));  // more rain, bigger drops
  EXPECT_NE(invalid_message([] { marshall_palmer_lambda(0); }).find("0"), std::string::npos);
  EXPECT_THROW(marshall_palmer_lambda(-3), std::invalid_argument);
}

TEST(SimRainPhysics, DensityOverAllSizesIsN0OverLambda) {
  for (double r : {1.0, 25.0, 100.0}) {
    const double n = kMarshallPalmerN0 / marshall_palmer_lambda(r);
    EXPECT_NEAR(marshall_palmer_density(r), n, 1e-9 * n) << r;
    EXPECT_NEAR(marshall_palmer_density(r, 0, 1e9), n, 1e-9 * n) << r;
    EXPECT_NEAR(marshall_palmer_mean_diameter(r), 1 / marshall_palmer_lambda(r), 1e-12) << r;
  }
  EXPECT_THROW(marshall_palmer_density(10, 3, 2), std::invalid_argument);
  EXPECT_THROW(marshall_palmer_density(10, -1, 2), std::invalid_argument);
}

TEST(SimRainPhysics, TruncatedDensityAndMeanMatchIntegration) {
  for (double r : {5.0, 50.0, 150.0}) {
    const double lam = marshall_palmer_lambda(r);
    auto n = [&](double d) { return kMarshallPalmerN0 * std::exp(-lam * d); };
    const double a = 0.5, b = 6;
    const double num = simpson(n, a, b);
    const double mean = simpson([&](double d) { return d * n(d); }, a, b) / num;
    EXPECT_NEAR(marshall_palmer_density(r, a, b), num, 1e-8 * num) << r;
    EXPECT_NEAR(marshall_palmer_mean_diameter(r, a, b), mean, 1e-8) << r;
    EXPECT_GT(mean, a + 0.2);
    EXPECT_LT(mean, 1 / lam + a);  // truncation at b pulls the mean below a + 1 / lambda
  }
}

TEST(SimRainPhysics, SamplingMatchesTruncatedDistribution) {
  const double r = 20, a = 0.5, b = 6, lam = marshall_palmer_lambda(r);
  std::mt19937_64 rng(11);
  const int n = 200000;
  double sum = 0;
  int in12 = 0;
  for (int i = 0; i < n; ++i) {
    const double d = sample_drop_diameter(r, a, b, rng);
    ASSERT_GE(d, a);
    ASSERT_LE(d, b);
    sum += d;
    in12 += d >= 1 && d <= 2;
  }
  const double mean = marshall_palmer_mean_diameter(r, a, b);
  EXPECT_NEAR(sum / n, mean, 0.01 * mean);
  const double p12 =
      (std::exp(-lam * 1) - std::exp(-lam * 2)) / (std::exp(-lam * a) - std::exp(-lam * b));
  EXPECT_NEAR(double(in12) / n, p12, 0.01 * p12);
}

TEST(SimRainPhysics, TerminalVelocity) {
  EXPECT_NEAR(terminal_velocity(0.5), 2.019572326978306, 1e-12);
  EXPECT_NEAR(terminal_velocity(1), 3.997240148231528, 1e-12);
  EXPECT_NEAR(terminal_velocity(2), 6.547699617304318, 1e-12);
  EXPECT_NEAR(terminal_velocity(5), 9.137193195811001, 1e-12);
  EXPECT_EQ(terminal_velocity(0.05), 0.0);  // clamped for tiny drops
  double prev = -1;
  for (double d = 0.2; d <= 8; d += 0.1) {
    EXPECT_GT(terminal_velocity(d), prev) << d;
    prev = terminal_velocity(d);
  }
  EXPECT_NEAR(terminal_velocity(20), 9.65, 1e-3);
  EXPECT_LT(terminal_velocity(20), 9.65);
  EXPECT_THROW(terminal_velocity(-1), std::invalid_argument);
}

TEST(SimSnow, FallsSlowerThanRainAtEqualSize) {
  for (double d : {1.0, 2.0, 3.0, 5.0, 8.0})
    EXPECT_LT(snow_fall_velocity(d), terminal_velocity(d)) << d;
  EXPECT_NEAR(snow_fall_velocity(3), 0.8 * std::pow(3.0, 0.16), 1e-12);
  EXPECT_GT(snow_fall_velocity(3), 0.8);
  EXPECT_LT(snow_fall_velocity(10), 1.3);
  EXPECT_GT(snow_fall_velocity(6), snow_fall_velocity(2));
}

TEST(SimCamera, WithSizeAndThinLensBlur) {
  const PinholeCamera c = PinholeCamera::with_size(460, 352);
  EXPECT_EQ(c.width, 460);
  EXPECT_EQ(c.height, 352);
  EXPECT_DOUBLE_EQ(c.cx, 230);
  EXPECT_DOUBLE_EQ(c.cy, 176);
  EXPECT_NEAR(c.focal_px, 398.3716857408418, 1e-9);
  EXPECT_NEAR(2 * std::atan(c.cx / c.focal_px) * 180 / M_PI, 60, 1e-9);
  EXPECT_EQ(c.blur_px(c.focus_m), 0.0);
  EXPECT_NEAR(c.blur_px(0.5), 2.2333869714989025, 1e-9);
  EXPECT_GT(c.blur_px(0.5), c.blur_px(2));
  EXPECT_GT(c.blur_px(100), c.blur_px(20));  // behind the focus the blur grows to a limit
  EXPECT_LT(c.blur_px(1e6), 0.2);
  EXPECT_THROW(PinholeCamera::with_size(0, 10), std::invalid_argument);
  EXPECT_THROW(c.blur_px(0), std::invalid_argument);
}

// ------------------------------------------------------------------------------------------------

TEST(SimParticles, CountMatchesDensityTimesVolumeAndStaysStationary) {
  const PinholeCamera cam = PinholeCamera::with_size(160, 120);
  ParticleOptions o;
  o.rate_mm_h = 5;
  o.near_m = 1;
  o.far_m = 6;
  o.min_alpha = 0;  // no culling: every drop of the slab
  for (double wind_z : {0.0, -10.0}) {
    o.wind_z_mps = wind_z;
    o.wind_x_mps = wind_z == 0 ? 0 : 2;
    ParticleField pf(cam, o, 3);
    const double expected =
        marshall_palmer_density(5, o.d_min_mm, o.d_max_mm) * frustum_volume(cam, o.near_m, o.far_m);
    ASSERT_GT(expected, 20000);
    EXPECT_NEAR(double(in_frustum(pf, o.near_m, o.far_m)), expected, 0.03 * expected);
    const size_t total = pf.particles().size();
    for (double t : {0.25, 0.5, 1.0, 2.0}) {
      while (pf.time() < t - 1e-9) pf.advance_to(pf.time() + 0.005);
      EXPECT_EQ(pf.particles().size(), total);
      EXPECT_NEAR(double(in_frustum(pf, o.near_m, o.far_m)), expected, 0.03 * expected)
          << "wind_z " << wind_z << " t " << t;
    }
    // Still uniform: the near part holds its share of the volume, the top half of the image
    // as many as the bottom half.
    const double near_share = frustum_volume(cam, 1, 3.5) / frustum_volume(cam, 1, 6);
    EXPECT_NEAR(double(in_frustum(pf, 1, 3.5)), near_share * expected,
                0.05 * near_share * expected);
    size_t top = 0, bottom = 0;
    for (const Particle& p : pf.particles()) {
      const double y = cam.cy + cam.focal_px * p.Y / p.Z, x = cam.cx + cam.focal_px * p.X / p.Z;
      if (x < 0 || x > cam.width || p.Z < o.near_m) continue;
      if (y >= 0 && y < cam.cy) ++top;
      if (y >= cam.cy && y <= cam.height) ++bottom;
    }
    EXPECT_NEAR(double(top), double(bottom), 0.05 * double(bottom)) << wind_z;
  }
}

TEST(SimParticles, DropsFallDownInTheImage) {
  const PinholeCamera cam = PinholeCamera::with_size(160, 120);
  ParticleOptions o;
  o.rate_mm_h = 5;
  ParticleField pf(cam, o, 1);
  pf.set_particles({drop_at(0.1, -0.3, 4, 2), drop_at(-0.2, 0.1, 2, 1)});
  std::vector<double> y0;
  for (const Particle& p : pf.particles()) y0.push_back(cam.cy + cam.focal_px * p.Y / p.Z);
  pf.advance_to(0.01);
  ASSERT_EQ(pf.particles().size(), 2u);
  for (size_t i = 0; i < 2; ++i) {
    const Particle& p = pf.particles()[i];
    const double y = cam.cy + cam.focal_px * p.Y / p.Z;
    EXPECT_NEAR(y - y0[i], cam.focal_px * terminal_velocity(p.diameter_mm) * 0.01 / p.Z, 1e-9);
    EXPECT_GT(y, y0[i]);
  }
  // Every drop of a random field moves down (no wind).
  ParticleField field(cam, o, 2);
  std::vector<double> before;
  for (const Particle& p : field.particles()) before.push_back(p.Y / p.Z);
  field.advance_to(0.001);
  size_t down = 0;
  for (size_t i = 0; i < before.size(); ++i)
    down += field.particles()[i].Y / field.particles()[i].Z > before[i];
  EXPECT_GT(double(down), 0.99 * double(before.size()));  // the rest respawned at the top
}

TEST(SimParticles, StreakLengthWidthAndEnergyOfOneDrop) {
  PinholeCamera cam = PinholeCamera::with_size(460, 352);
  cam.exposure_s = 0.01;
  cam.focus_m = 4;  // in focus: the drop keeps its size
  ParticleOptions o;
  o.rate_mm_h = 5;
  o.min_alpha = 0;
  o.attenuation_m = 1e9;
  const double z = 4, d = 2;
  const double x_mid = 0.5 * z / cam.focal_px;  // image x = cx + 0.5: the middle of a pixel
  ParticleField pf(cam, o, 1);
  pf.set_particles({drop_at(x_mid, 0, z, d)});
  Frame fr(cam, 0.05f);
  fr.render(pf);
  const double len = cam.focal_px * terminal_velocity(d) * cam.exposure_s / z;
  ASSERT_GT(len, 5);
  // The profile along y is the swept square convolved with the pixel: its variance is
  // (L^2 + side^2 + 1) / 12.
  double m0 = 0, m1 = 0, m2 = 0;
  int x_lo = cam.width, x_hi = -1, y_lo = cam.height, y_hi = -1;
  for (int y = 0; y < cam.height; ++y)
    for (int x = 0; x < cam.width; ++x) {
      const double a = fr.alpha[size_t(y) * size_t(cam.width) + size_t(x)];
      ASSERT_GE(a, 0);
      ASSERT_LE(a, 1);
      if (a == 0) continue;
      m0 += a;
      m1 += a * (y + 0.5);
      m2 += a * (y + 0.5) * (y + 0.5);
      x_lo = std::min(x_lo, x), x_hi = std::max(x_hi, x);
      y_lo = std::min(y_lo, y), y_hi = std::max(y_hi, y);
    }
  const double side = 0.886226925452758 * d * 1e-3 * cam.focal_px / z;
  const double var = m2 / m0 - (m1 / m0) * (m1 / m0);
  EXPECT_NEAR(std::sqrt(12 * var - side * side - 1), len, 0.05 * len);
  EXPECT_NEAR(m1 / m0, cam.cy - 0.5 * len, 0.1);  // from the position at t - exposure to t
  // Energy: the summed opacity is the drop's projected area (it is opaque while it is there).
  EXPECT_NEAR(m0, side * side, 0.01 * side * side);
  // Nothing far from the streak.
  EXPECT_GE(x_lo, int(cam.cx) - 2);
  EXPECT_LE(x_hi, int(cam.cx) + 1);
  EXPECT_GE(y_lo, int(cam.cy - len) - 2);
  EXPECT_LE(y_hi, int(cam.cy) + 1);
  // Brighter than the dark background exactly where it is seen.
  for (size_t i = 0; i < fr.alpha.size(); ++i) {
    if (fr.alpha[i] > 0)
      ASSERT_GT(fr.composite[i], fr.clean[i]);
    else
      ASSERT_EQ(fr.composite[i], fr.clean[i]);
  }

  // Out of focus: wider and fainter, same energy.
  PinholeCamera blurred = cam;
  blurred.focus_m = 0.3;
  ASSERT_GT(blurred.blur_px(z), 3.5);
  ParticleField pb(blurred, o, 1);
  pb.set_particles({drop_at(x_mid, 0, z, d)});
  Frame fb(blurred, 0.05f);
  fb.render(pb);
  EXPECT_NEAR(fb.alpha_sum(), m0, 0.01 * m0);
  EXPECT_LT(*std::max_element(fb.alpha.begin(), fb.alpha.end()),
            0.4 * *std::max_element(fr.alpha.begin(), fr.alpha.end()));
  int cols = 0;
  for (int x = 0; x < cam.width; ++x)
    cols += fb.alpha[size_t(170) * size_t(cam.width) + size_t(x)] > 0;
  EXPECT_GE(cols, 4);
}

TEST(SimParticles, OpacityIsTheShareOfTheExposure) {
  // A large near drop on a long exposure: the pixel alpha inside the streak is tau / exposure.
  PinholeCamera cam = PinholeCamera::with_size(460, 352);
  cam.exposure_s = 0.02;
  cam.focus_m = 0.8;
  ParticleOptions o;
  o.rate_mm_h = 5;
  o.min_alpha = 0;
  o.attenuation_m = 1e9;
  const double z = 0.8, d = 6;
  ParticleField pf(cam, o, 1);
  pf.set_particles({drop_at(0.001, 0.2, z, d)});
  Frame fr(cam, 0.2f);
  fr.render(pf);
  const double tau = d * 1e-3 / terminal_velocity(d);
  const double side = 0.886226925452758 * d * 1e-3 * cam.focal_px / z;
  ASSERT_GT(side, 2.5);
  // Middle of the streak, middle column.
  const int x = int(cam.cx + cam.focal_px * 0.001 / z);
  const double y_mid =
      cam.cy + cam.focal_px * (0.2 - 0.5 * terminal_velocity(d) * cam.exposure_s) / z;
  const float a = fr.alpha[size_t(y_mid) * size_t(cam.width) + size_t(x)];
  // tau uses the diameter, the square the same area: side / L = 0.886 tau / exposure.
  EXPECT_NEAR(a, 0.886226925452758 * tau / cam.exposure_s, 0.03 * a);
}

TEST(SimParticles, FieldAlphaBoundedCompositeBrighterOnDarkBackground) {
  const PinholeCamera cam = PinholeCamera::with_size(160, 120);
  ParticleOptions o;
  o.rate_mm_h = 50;
  ParticleField pf(cam, o, 9);
  pf.advance_to(0.05);
  Frame fr(cam, 0.03f);
  fr.render(pf);
  size_t seen = 0;
  for (size_t i = 0; i < fr.alpha.size(); ++i) {
    ASSERT_GE(fr.alpha[i], 0);
    ASSERT_LE(fr.alpha[i], 1);
    ASSERT_GT(fr.composite[i], 0);
    ASSERT_LE(fr.composite[i], 1);
    if (fr.alpha[i] > 0) {
      ++seen;
      ASSERT_GT(fr.composite[i], fr.clean[i]);
    } else {
      ASSERT_EQ(fr.composite[i], fr.clean[i]);
    }
  }
  EXPECT_GT(seen, 100u);
  EXPECT_LT(seen, fr.alpha.size());
  // On a bright background (above the environment) drops are about as bright as it.
  Frame bright(cam, 0.9f);
  bright.render(pf);
  for (size_t i = 0; i < bright.alpha.size(); ++i) ASSERT_NEAR(bright.composite[i], 0.9f, 0.06f);
}

TEST(SimParticles, DeterministicForASeed) {
  const PinholeCamera cam = PinholeCamera::with_size(120, 90);
  ParticleOptions o;
  o.rate_mm_h = 30;
  o.wind_x_mps = 1.5;
  ParticleField a(cam, o, 5), b(cam, o, 5), c(cam, o, 6);
  for (double t = 0.01; t < 0.5; t += 0.01) {
    a.advance_to(t);
    b.advance_to(t);
    c.advance_to(t);
  }
  ASSERT_EQ(a.particles().size(), b.particles().size());
  for (size_t i = 0; i < a.particles().size(); ++i) {
    ASSERT_EQ(a.particles()[i].X, b.particles()[i].X);
    ASSERT_EQ(a.particles()[i].Y, b.particles()[i].Y);
    ASSERT_EQ(a.particles()[i].Z, b.particles()[i].Z);
    ASSERT_EQ(a.particles()[i].diameter_mm, b.particles()[i].diameter_mm);
  }
  Frame fa(cam, 0.2f), fb(cam, 0.2f), fc(cam, 0.2f);
  fa.render(a);
  fb.render(b);
  fc.render(c);
  EXPECT_EQ(fa.alpha, fb.alpha);
  EXPECT_EQ(fa.composite, fb.composite);
  EXPECT_NE(fa.alpha, fc.alpha);
}

TEST(SimParticles, MoreRainMoreParticlesMoreAlpha) {
  const PinholeCamera cam = PinholeCamera::with_size(160, 120);
  size_t prev_n = 0;
  double prev_alpha = 0;
  for (double r : {5.0, 20.0, 50.0, 150.0}) {
    ParticleOptions o;
    o.rate_mm_h = r;
    ParticleField pf(cam, o, 4);
    ASSERT_LT(pf.particles().size(), o.max_particles);  // not capped
    EXPECT_EQ(pf.min_alpha(), o.min_alpha);
    pf.advance_to(0.02);
    Frame fr(cam, 0.1f);
    fr.render(pf);
    EXPECT_GT(pf.particles().size(), prev_n) << r;
    EXPECT_GT(fr.alpha_sum(), prev_alpha) << r;
    prev_n = pf.particles().size();
    prev_alpha = fr.alpha_sum();
  }
}

TEST(SimParticles, CullingAndCap) {
  const PinholeCamera cam = PinholeCamera::with_size(160, 120);
  ParticleOptions o;
  o.rate_mm_h = 20;
  o.far_m = 6;
  ParticleField pf(cam, o, 2);
  // Bigger drops are seen farther; at the far limit the brightest pixel is at the threshold.
  double prev = 0;
  for (double d : {0.6, 1.0, 2.0, 4.0}) {
    const double z = pf.far_limit(d);
    EXPECT_GE(z, prev) << d;
    if (z > o.near_m && z < o.far_m) {
      EXPECT_NEAR(pf.peak_alpha(d, z), o.min_alpha, 1e-3 * o.min_alpha);
    }
    prev = z;
  }
  EXPECT_LT(pf.far_limit(0.6), o.far_m);
  o.min_alpha = 0;
  ParticleField all(cam, o, 2);
  EXPECT_GT(all.particles().size(), 2 * pf.particles().size());
  EXPECT_EQ(all.min_alpha(), 0);
  EXPECT_EQ(all.far_limit(0.6), o.far_m);
  // The cap raises the threshold.
  o.min_alpha = 0.01;
  o.max_particles = 1000;
  ParticleField capped(cam, o, 2);
  EXPECT_LE(capped.particles().size(), 1000u);
  EXPECT_GT(capped.particles().size(), 900u);
  EXPECT_GT(capped.min_alpha(), 0.01);
}

TEST(SimParticles, ValidatesArguments) {
  const PinholeCamera cam = PinholeCamera::with_size(64, 48);
  ParticleOptions o;
  o.rate_mm_h = 0;
  EXPECT_NE(invalid_message([&] { ParticleField(cam, o, 1); }).find("rain rate"),
            std::string::npos);
  o.rate_mm_h = 10;
  o.near_m = 5;
  o.far_m = 2;
  EXPECT_NE(invalid_message([&] { ParticleField(cam, o, 1); }).find("far 2"), std::string::npos);
  o.near_m = 0.5;
  o.far_m = 20;
  PinholeCamera bad = cam;
  bad.width = 0;
  EXPECT_NE(invalid_message([&] { ParticleField(bad, o, 1); }).find("0x48"), std::string::npos);
  o.d_min_mm = 3;
  o.d_max_mm = 1;
  EXPECT_THROW(ParticleField(cam, o, 1), std::invalid_argument);
  o.d_min_mm = 0.5;
  o.d_max_mm = 6;
  ParticleField pf(cam, o, 1);
  pf.advance_to(0.5);
  EXPECT_THROW(pf.advance_to(0.4), std::invalid_argument);
}

TEST(SimSnow, FlakesAreBigSlowFlutterAndShowMore) {
  const PinholeCamera cam = PinholeCamera::with_size(160, 120);
  ParticleOptions o;
  o.kind = ParticleKind::Snow;
  o.rate_mm_h = 2;
  ParticleField snow(cam, o, 3);
  ASSERT_GT(snow.particles().size(), 100u);
  {
    // Without culling the sizes follow the flake distribution: exponential, e-folding 2.5 mm,
    // on [2, 10] mm (mean 4.16 mm); culling keeps more of the big ones (seen farther).
    ParticleOptions all = o;
    all.min_alpha = 0;
    all.far_m = 3;
    ParticleField every(cam, all, 3);
    double mean = 0;
    for (const Particle& p : every.particles()) mean += p.diameter_mm;
    mean /= double(every.particles().size());
    const double e = std::exp(-8 / 2.5);
    EXPECT_NEAR(mean, 2 + 2.5 - 8 * e / (1 - e), 0.05);
  }
  double vy = 0, d = 0;
  for (const Particle& p : snow.particles()) {
    ASSERT_GE(p.diameter_mm, o.snow_d_min_mm);
    ASSERT_LE(p.diameter_mm, o.snow_d_max_mm);
    ASSERT_LT(p.vy, terminal_velocity(p.diameter_mm));
    ASSERT_LE(std::fabs(p.vx), o.snow_drift_mps + 1e-12);
    vy += p.vy;
    d += p.diameter_mm;
  }
  vy /= double(snow.particles().size());
  d /= double(snow.particles().size());
  EXPECT_GT(vy, 0.8);
  EXPECT_LT(vy, 1.3);
  EXPECT_GT(d, 4.2);
  EXPECT_LT(d, 8);
  // The flutter changes the sideways speed over time.
  const double vx0 = snow.particles()[0].vx;
  snow.advance_to(0.4);
  EXPECT_NE(snow.particles()[0].vx, vx0);
  // At equal size and depth a flake leaves a short, more opaque mark than a drop.
  const PinholeCamera big = PinholeCamera::with_size(460, 352);
  ParticleOptions ro;
  ro.rate_mm_h = 2;
  ParticleField rain_big(big, ro, 3);
  ParticleField snow_big(big, o, 3);
  EXPECT_GT(snow_big.peak_alpha(3, 1), 2 * rain_big.peak_alpha(3, 1));
  Frame fr(cam, 0.05f);
  fr.render(snow);
  EXPECT_GT(*std::max_element(fr.alpha.begin(), fr.alpha.end()), 0.3f);
}
