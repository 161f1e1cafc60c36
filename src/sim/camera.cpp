// Pinhole camera with a thin-lens depth of field.
#include <cmath>
#include <stdexcept>
#include <string>

#include "premamba/sim.hpp"

namespace premamba::sim {

PinholeCamera PinholeCamera::with_size(int width, int height) {
  if (width <= 0 || height <= 0)
    throw std::invalid_argument("camera size must be > 0, got " + std::to_string(width) + "x" +
                                std::to_string(height));
  PinholeCamera c;
  c.width = width;
  c.height = height;
  const double half_fov = M_PI / 6;  // 60 degrees horizontally
  c.focal_px = 0.5 * width / std::tan(half_fov);
  c.cx = 0.5 * width;
  c.cy = 0.5 * height;
  return c;
}

double PinholeCamera::blur_px(double z_m) const {
  if (!(z_m > 0))
    throw std::invalid_argument("blur_px: depth must be > 0, got " + std::to_string(z_m));
  const double f = focal_px * pixel_pitch_m;  // focal length, metres
  const double s = focus_m;
  const double c = f * f / (aperture_f * (s - f)) * std::fabs(z_m - s) / z_m;
  return c / pixel_pitch_m;
}

}  // namespace premamba::sim
