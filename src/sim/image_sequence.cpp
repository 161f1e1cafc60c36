// A folder of PNG frames as a VideoSource: sRGB -> linear, Rec. 709 luma, linear in time.
#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <vector>

#include "premamba/sim.hpp"
#include "premamba/viz.hpp"

namespace premamba::sim {

namespace {

class ImageSequence final : public VideoSource {
 public:
  // Frames are kept as 16-bit linear intensity (v / 65535): half the memory of float, far
  // finer than the 8-bit input.
  ImageSequence(int w, int h, double fps, std::vector<std::vector<uint16_t>> frames)
      : w_(w), h_(h), fps_(fps), frames_(std::move(frames)) {
    max_motion_ = estimate_motion();
  }
  int width() const override { return w_; }
  int height() const override { return h_; }
  double duration_s() const override { return double(frames_.size()) / fps_; }
  double max_motion_px_s() const override { return max_motion_; }

  void render(double t, float* out, int y0, int y1) const override {
    if (y0 < 0 || y1 > h_ || y0 > y1)
      throw std::invalid_argument("render rows [" + std::to_string(y0) + ", " + std::to_string(y1) +
                                  ") outside [0, " + std::to_string(h_) + ")");
    const double pos = t * fps_;
    const size_t last = frames_.size() - 1;
    size_t i = 0;
    float a = 0;
    if (pos >= double(last)) {
      i = last;
    } else if (pos > 0) {
      i = size_t(std::floor(pos));
      a = float(pos - double(i));
    }
    const size_t b = size_t(y0) * size_t(w_), e = size_t(y1) * size_t(w_);
    constexpr float kScale = 1.0f / 65535;
    const uint16_t* f0 = frames_[i].data();
    if (a == 0) {
      for (size_t k = b; k < e; ++k) out[k] = float(f0[k]) * kScale;
      return;
    }
    const uint16_t* f1 = frames_[i + 1].data();
    for (size_t k = b; k < e; ++k) {
      const float v0 = float(f0[k]), v1 = float(f1[k]);
      out[k] = (v0 + a * (v1 - v0)) * kScale;
    }
  }

 private:
  // Normal flow |dI/dt| / |grad I| (pixels per frame) at pixels with a clear gradient, over up
  // to 32 frame pairs; the 99th percentile, doubled (the normal flow underestimates the motion),
  // at least one pixel per frame.
  double estimate_motion() const {
    std::vector<float> flow;
    const size_t pairs = frames_.size() - 1;
    const size_t step = std::max<size_t>(1, pairs / 32);
    std::vector<float> p(size_t(w_) * size_t(h_)), q(p.size());
    for (size_t k = 0; k + 1 < frames_.size(); k += step) {
      for (size_t i = 0; i < p.size(); ++i) {
        p[i] = frames_[k][i] / 65535.0f;
        q[i] = frames_[k + 1][i] / 65535.0f;
      }
      for (int y = 1; y + 1 < h_; y += 2)
        for (int x = 1; x + 1 < w_; x += 2) {
          const size_t i = size_t(y) * size_t(w_) + size_t(x);
          const float gx = 0.25f * (p[i + 1] - p[i - 1] + q[i + 1] - q[i - 1]);
          const float gy = 0.25f * (p[i + w_] - p[i - w_] + q[i + w_] - q[i - w_]);
          const float g = std::sqrt(gx * gx + gy * gy);
          if (g > 0.02f) flow.push_back(std::fabs(q[i] - p[i]) / g);
        }
    }
    double px_per_frame = 1;
    if (!flow.empty()) {
      const size_t at = std::min(flow.size() - 1, size_t(0.99 * double(flow.size())));
      std::nth_element(flow.begin(), flow.begin() + std::ptrdiff_t(at), flow.end());
      px_per_frame = std::max(1.0, 2.0 * flow[at]);
    }
    return px_per_frame * fps_;
  }

  int w_, h_;
  double fps_;
  std::vector<std::vector<uint16_t>> frames_;
  double max_motion_ = 0;
};

}  // namespace

std::unique_ptr<VideoSource> image_sequence(const std::string& folder, double fps) {
  namespace fs = std::filesystem;
  if (!(fps > 0) || !std::isfinite(fps))
    throw std::invalid_argument("image sequence " + folder + ": fps must be > 0, got " +
                                std::to_string(fps));
  std::error_code ec;
  if (!fs::is_directory(folder, ec))
    throw std::invalid_argument("image sequence " + folder + ": not a folder");
  std::vector<fs::path> files;
  for (const auto& entry : fs::directory_iterator(folder)) {
    if (!entry.is_regular_file()) continue;
    std::string ext = entry.path().extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(),
                   [](unsigned char c) { return char(std::tolower(c)); });
    if (ext == ".png") files.push_back(entry.path());
  }
  if (files.empty()) throw std::invalid_argument("image sequence " + folder + ": no PNG files");
  std::sort(files.begin(), files.end(), [](const fs::path& a, const fs::path& b) {
    return a.filename().string() < b.filename().string();
  });

  float lut[256];  // sRGB decoding
  for (int i = 0; i < 256; ++i) {
    const double c = i / 255.0;
    lut[i] = float(c <= 0.04045 ? c / 12.92 : std::pow((c + 0.055) / 1.055, 2.4));
  }
  int w = 0, h = 0;
  std::vector<std::vector<uint16_t>> frames;
  for (const fs::path& file : files) {
    const Image im = read_png(file.string());
    if (frames.empty()) {
      w = im.width;
      h = im.height;
      if (w <= 0 || h <= 0)
        throw std::invalid_argument("image sequence " + folder + ": empty image " +
                                    file.filename().string());
    } else if (im.width != w || im.height != h) {
      throw std::invalid_argument("image sequence " + folder + ": frames differ in size (" +
                                  files[0].filename().string() + " is " + std::to_string(w) + "x" +
                                  std::to_string(h) + ", " + file.filename().string() + " is " +
                                  std::to_string(im.width) + "x" + std::to_string(im.height) + ")");
    }
    std::vector<uint16_t> v(size_t(w) * size_t(h));
    for (size_t i = 0; i < v.size(); ++i) {
      const float y = 0.2126f * lut[im.rgb[3 * i]] + 0.7152f * lut[im.rgb[3 * i + 1]] +
                      0.0722f * lut[im.rgb[3 * i + 2]];
      v[i] = uint16_t(std::lround(65535 * std::min(1.0f, std::max(1.0f / 255.0f, y))));
    }
    frames.push_back(std::move(v));
  }
  return std::make_unique<ImageSequence>(w, h, fps, std::move(frames));
}

}  // namespace premamba::sim
