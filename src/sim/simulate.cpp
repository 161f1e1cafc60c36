// The whole simulation (sim.hpp, "premamba simulate"): one clean pass, then one pass per rain
// intensity, each streamed window by window into the sink.
#include <ATen/Parallel.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <stdexcept>

#include "premamba/eventrain.hpp"
#include "premamba/sim.hpp"
#include "sim/simulate_internal.hpp"

namespace premamba::sim {

namespace detail {

EventBuffer merge_by_time(const EventBuffer& a, const EventBuffer& b) {
  EventBuffer out;
  out.geometry = a.geometry;
  out.reserve(a.size() + b.size());
  size_t i = 0, j = 0;
  while (i < a.size() || j < b.size()) {
    const bool take_a = j == b.size() || (i < a.size() && a.t[i] <= b.t[j]);
    const EventBuffer& s = take_a ? a : b;
    const size_t k = take_a ? i++ : j++;
    out.push_back(s.x[k], s.y[k], s.t[k], s.p[k]);
  }
  return out;
}

EventBuffer membership_window(const EventBuffer& clean, const EventBuffer& rain,
                              SimulatedRun& run) {
  EventBuffer labelled = merge_by_time(clean, rain);
  labelled.label = label_by_membership(labelled, clean);
  uint64_t rain_labelled = 0;
  for (int8_t l : labelled.label) rain_labelled += l == kLabelRain;
  run.collisions += rain.size() - rain_labelled;
  run.rain += rain_labelled;
  run.background += labelled.size() - rain_labelled;
  run.events += labelled.size();
  return labelled;
}

ParticleOptions run_particles(const SimulateOptions& opt, double rate_mm_h, double p90,
                              ParticleOptions po) {
  po.kind = opt.particle;
  po.rate_mm_h = rate_mm_h;
  po.environment = std::max(po.environment, p90);
  return po;
}

}  // namespace detail

using detail::lower_bound_time;
using detail::mix;

RainGenerator parse_rain_generator(const std::string& name) {
  if (name == "physics") return RainGenerator::Physics;
  if (name == "streak") return RainGenerator::Streak;
  throw std::invalid_argument("generator '" + name + "' (expected physics or streak)");
}
std::string rain_generator_name(RainGenerator g) {
  return g == RainGenerator::Streak ? "streak" : "physics";
}
LabelRule parse_label_rule(const std::string& name) {
  if (name == "membership") return LabelRule::Membership;
  if (name == "composite") return LabelRule::Composite;
  throw std::invalid_argument("labels '" + name + "' (expected membership or composite)");
}

namespace {

/// The clean frame at t, rows rendered in parallel (sources are immutable).
void render_clean(const VideoSource& src, double t, float* out) {
  at::parallel_for(0, src.height(), 16,
                   [&](int64_t y0, int64_t y1) { src.render(t, out, int(y0), int(y1)); });
}

/// The clean events by pixel (times sorted per pixel and polarity), for the composite rule's
/// error estimate: is there a clean event of polarity p at pixel (x, y) within tol of t?
class PixelIndex {
 public:
  PixelIndex(const EventBuffer& ev, int width, int height)
      : width_(width), start_(size_t(width) * size_t(height) * 2 + 1, 0) {
    for (size_t i = 0; i < ev.size(); ++i) ++start_[key(ev.x[i], ev.y[i], ev.p[i]) + 1];
    for (size_t k = 1; k < start_.size(); ++k) start_[k] += start_[k - 1];
    t_.resize(ev.size());
    std::vector<size_t> next(start_.begin(), start_.end() - 1);
    for (size_t i = 0; i < ev.size(); ++i) t_[next[key(ev.x[i], ev.y[i], ev.p[i])]++] = ev.t[i];
  }
  bool has_near(uint16_t x, uint16_t y, uint8_t p, int64_t t, int64_t tol) const {
    const size_t k = key(x, y, p);
    const auto b = t_.begin() + long(start_[k]), e = t_.begin() + long(start_[k + 1]);
    const auto it = std::lower_bound(b, e, t - tol);
    return it != e && *it <= t + tol;
  }

 private:
  size_t key(uint16_t x, uint16_t y, uint8_t p) const {
    return (size_t(y) * size_t(width_) + x) * 2 + p;
  }
  int width_;
  std::vector<size_t> start_;  // [pixels * 2 + 1] CSR offsets
  std::vector<int64_t> t_;     // [events] times grouped by (pixel, polarity), ascending
};

void check_options(const SimulateOptions& o) {
  auto bad = [](const std::string& what) { throw std::invalid_argument("simulate: " + what); };
  if (!(o.duration_s > 0) || !std::isfinite(o.duration_s))
    bad("duration must be > 0 s, got " + std::to_string(o.duration_s));
  if (o.window_us <= 0) bad("window must be > 0 us, got " + std::to_string(o.window_us));
  if (o.rates_mm_h.empty()) bad("no rain rate given");
  for (double r : o.rates_mm_h)
    if (!(r > 0) || !std::isfinite(r)) bad("rain rate must be > 0 mm/h, got " + std::to_string(r));
  if (!(o.alpha_threshold >= 0 && o.alpha_threshold < 1))
    bad("alpha threshold must be in [0, 1), got " + std::to_string(o.alpha_threshold));
  if (o.frame_rate_hz < 0 || o.frame_rate_hz > 1e6)
    bad("frame rate must be in (0, 1e6] Hz or 0 (auto), got " + std::to_string(o.frame_rate_hz));
  if (o.camera.width < 1 || o.camera.height < 1 || o.camera.width > 65536 ||
      o.camera.height > 65536)
    bad("sensor size " + std::to_string(o.camera.width) + "x" + std::to_string(o.camera.height));
  if (!(o.speed > 0) || !std::isfinite(o.speed))
    bad("playback speed must be > 0 and finite, got " + std::to_string(o.speed));
  if (o.generator == RainGenerator::Streak && o.labels != LabelRule::Membership)
    bad("the streak generator takes membership labels only (it renders no frames)");
  if (!o.backgrounds.empty()) {
    if (o.speed != 1)
      bad("a recording background plays at its own speed (--speed is for scenes and images)");
    if (o.labels != LabelRule::Membership)
      bad("a recording background takes membership labels only (composite labels need the clean "
          "video's frames, which a recording does not have)");
    if (!o.images.empty()) bad("give either --images or a recording background, not both");
    if (!(o.background_start_s >= 0) || !std::isfinite(o.background_start_s))
      bad("background start must be >= 0 s, got " + std::to_string(o.background_start_s));
    if (!(o.background_level > 0 && o.background_level <= 1))
      bad("background level must be in (0, 1], got " + std::to_string(o.background_level));
    if (!(o.background_speed >= 0.01 && o.background_speed <= 100))
      bad("background speed must be in [0.01, 100], got " + std::to_string(o.background_speed));
    if (!(o.background_keep > 0 && o.background_keep <= 1))
      bad("background keep share must be in (0, 1], got " + std::to_string(o.background_keep));
  }
}

}  // namespace

std::vector<SimulatedRun> simulate(const SimulateOptions& opt, const SimulationSink& sink,
                                   const SimProgress& progress) {
  check_options(opt);
  if (!opt.backgrounds.empty()) return detail::simulate_over_recordings(opt, sink, progress);
  PinholeCamera cam = opt.camera;
  std::unique_ptr<VideoSource> src = opt.images.empty()
                                         ? make_scene(opt.scene, cam.width, cam.height, opt.seed)
                                         : image_sequence(opt.images, opt.images_fps);
  src = with_shake(with_speed(std::move(src), opt.speed), opt.shake_px, mix(opt.seed, 0x5A4Bu));
  const bool procedural = opt.images.empty();
  const bool driving =
      procedural && (opt.scene == SceneKind::Drive || opt.scene == SceneKind::Night);
  if (src->width() != cam.width || src->height() != cam.height) {
    // The images decide the sensor size; keep the 60 degree camera for the particles.
    const PinholeCamera sized = PinholeCamera::with_size(src->width(), src->height());
    cam.width = sized.width;
    cam.height = sized.height;
    cam.focal_px = sized.focal_px;
    cam.cx = sized.cx;
    cam.cy = sized.cy;
  }
  const int W = cam.width, H = cam.height;
  const size_t npix = size_t(W) * size_t(H);
  const double duration = std::min(opt.duration_s, src->duration_s());
  const double rate = opt.frame_rate_hz > 0
                          ? opt.frame_rate_hz
                          : std::clamp(std::ceil(src->max_motion_px_s()), 1000.0, 5000.0);
  cam.exposure_s = 1.0 / rate;
  // Frames k = 0 .. frames-1 at k / rate, all before the end of the duration.
  const int64_t frames = std::max<int64_t>(2, int64_t(std::ceil(duration * rate - 1e-9)));
  auto frame_us = [&](int64_t k) { return int64_t(std::llround(double(k) * 1e6 / rate)); };
  const int64_t end_us = frame_us(frames - 1) + 1;  // events lie in (0, end_us)
  const int64_t windows = (end_us + opt.window_us - 1) / opt.window_us;
  const int64_t preview_k = std::clamp<int64_t>(
      std::llround((opt.preview_s >= 0 ? opt.preview_s : duration / 2) * rate), 1, frames - 1);
  const int64_t preview_us = frame_us(preview_k), preview_half = 10000;
  const uint64_t esim_seed = detail::esim_seed(opt.seed);  // one sensor for every pass
  const double total_work = double(frames) * double(1 + opt.rates_mm_h.size());
  double work = 0;
  uint64_t events_so_far = 0;
  auto tick = [&] {
    work += 1;
    if (progress) progress(work / total_work, events_so_far);
  };

  // Clean pass: the clean video's events, kept for the runs (membership labels, error estimate).
  std::vector<float> frame(npix), rainy(npix), alpha(npix), alpha_prev(npix);  // [H, W]
  std::vector<float> clean_prev(npix, 1.f), rainy_prev(npix, 1.f);             // [H, W]
  EventBuffer clean;
  clean.geometry = {W, H};
  float mean0 = 0, p90 = 0;
  SimPreview preview_base;
  preview_base.width = W;
  preview_base.height = H;
  preview_base.t_us = preview_us;
  {
    EventSimulator esim(W, H, opt.esim, esim_seed);
    for (int64_t k = 0; k < frames; ++k) {
      render_clean(*src, double(k) / rate, frame.data());
      if (k == 0) {
        double sum = 0;
        for (float v : frame) sum += v;
        mean0 = float(sum / double(npix));
        std::vector<float> sorted = frame;
        std::nth_element(sorted.begin(), sorted.begin() + long(0.9 * double(npix)), sorted.end());
        p90 = sorted[size_t(0.9 * double(npix))];
      }
      if (k == preview_k) preview_base.clean = frame;
      const size_t before = clean.size();
      esim.add_frame(frame_us(k), frame.data(), clean);
      events_so_far += clean.size() - before;
      tick();
    }
  }
  if (opt.labels == LabelRule::Membership && sink.clean_window)
    for (int64_t w = 0; w < windows; ++w)
      sink.clean_window(w, clean.slice(lower_bound_time(clean, w * opt.window_us),
                                       lower_bound_time(clean, (w + 1) * opt.window_us)));
  std::unique_ptr<PixelIndex> clean_index;
  if (opt.labels == LabelRule::Composite) clean_index = std::make_unique<PixelIndex>(clean, W, H);
  const int64_t tol_us = int64_t(std::ceil(1e6 / rate));

  std::vector<SimulatedRun> runs;
  for (size_t ri = 0; ri < opt.rates_mm_h.size(); ++ri) {
    const auto t_run = std::chrono::steady_clock::now();
    SimulatedRun run;
    run.rate_mm_h = opt.rates_mm_h[ri];
    ParticleOptions po = opt.particles;
    // At night the drops refract a dark sky; the lamps still light them through p90.
    if (procedural && opt.scene == SceneKind::Night)
      po.environment = std::min(po.environment, 0.08);
    po = detail::run_particles(opt, run.rate_mm_h, double(p90), po);
    // The camera drives forward (at about 10 m/s, times the playback speed).
    if (driving && po.wind_z_mps == 0) po.wind_z_mps = -10 * opt.speed;
    ParticleField field(cam, po, detail::particle_seed(opt.seed, ri));
    std::unique_ptr<StreakRain> streak;
    if (opt.generator == RainGenerator::Streak) {
      const StreakDraw draw = detail::streak_draw(opt, 0);
      streak = std::make_unique<StreakRain>(W, H, run.rate_mm_h, draw,
                                            detail::streak_seed(opt.seed, 0, ri));
      run.draws.push_back(draw.json());
    }
    EsimOptions eo = opt.esim;
    if (opt.labels == LabelRule::Membership)
      eo.shot_noise_hz = eo.leak_hz = 0;  // noise is
                                          // background
    EventSimulator esim(W, H, eo, esim_seed);
    const std::vector<float> uniform(npix, mean0);
    EventBuffer pending;  // events of this run not yet flushed (membership: the rain layer's)
    pending.geometry = {W, H};
    std::vector<int8_t> pending_label;  // composite: labels of `pending`
    SimPreview pv = preview_base;
    pv.rate_mm_h = run.rate_mm_h;
    pv.events.geometry = {W, H};
    int64_t next_window = 0;
    std::fill(alpha_prev.begin(), alpha_prev.end(), 0.f);

    auto flush = [&](int64_t upto_us) {  // every window ending at or before upto_us
      while (next_window < windows && (next_window + 1) * opt.window_us <= upto_us) {
        const int64_t a = next_window * opt.window_us, b = a + opt.window_us;
        const size_t end = lower_bound_time(pending, b);
        EventBuffer labelled;
        if (opt.labels == LabelRule::Membership) {
          const EventBuffer clean_w =
              clean.slice(lower_bound_time(clean, a), lower_bound_time(clean, b));
          labelled = detail::membership_window(clean_w, pending.slice(0, end), run);
        } else {
          labelled = pending.slice(0, end);
          labelled.label.assign(pending_label.begin(), pending_label.begin() + long(end));
          for (size_t i = 0; i < labelled.size(); ++i) {
            const bool near = clean_index->has_near(labelled.x[i], labelled.y[i], labelled.p[i],
                                                    labelled.t[i], tol_us);
            if (labelled.label[i] == kLabelRain)
              run.suspect_rain += near;
            else
              run.suspect_bg += !near;
          }
          pending_label.erase(pending_label.begin(), pending_label.begin() + long(end));
          for (int8_t l : labelled.label) (l == kLabelRain ? run.rain : run.background)++;
          run.events += labelled.size();
        }
        pending = pending.slice(end, pending.size());
        const size_t p0 = lower_bound_time(labelled, preview_us - preview_half),
                     p1 = lower_bound_time(labelled, preview_us + preview_half);
        pv.events.append(labelled, p0, p1);
        if (sink.window) sink.window(run.rate_mm_h, next_window, labelled);
        ++next_window;
      }
    };

    for (int64_t k = 0; k < frames; ++k) {
      const double t = double(k) / rate;
      if (!streak) field.advance_to(t);
      const size_t before = pending.size();
      if (streak) {
        // Up to the last window boundary that flush() below reaches: its result does not
        // depend on the cuts, and each call scans every pending event.
        streak->emit_until((frame_us(k) + 1) / opt.window_us * opt.window_us, pending);
        if (k == preview_k) pv.rainy = preview_base.clean;  // no frames: the clean one
      } else if (opt.labels == LabelRule::Membership) {
        field.render(uniform.data(), rainy.data(), alpha.data());
        esim.add_frame(frame_us(k), rainy.data(), pending);
        if (k == preview_k) {  // what a camera would see, for the picture only
          field.render(preview_base.clean.data(), rainy.data(), alpha.data());
          pv.rainy = rainy;
        }
      } else {
        render_clean(*src, t, frame.data());
        field.render(frame.data(), rainy.data(), alpha.data());
        esim.add_frame(frame_us(k), rainy.data(), pending);
        // The event's cause: the rain layer when the particles were seen at the pixel (opacity
        // above the threshold in either frame) and their share of the log-intensity change over
        // the interval is larger than the clean video's own change.
        const double eps = opt.esim.log_eps;
        for (size_t i = before; i < pending.size(); ++i) {
          const size_t px = size_t(pending.y[i]) * size_t(W) + pending.x[i];
          const double d_clean = std::log(frame[px] + eps) - std::log(clean_prev[px] + eps);
          const double d_all = std::log(rainy[px] + eps) - std::log(rainy_prev[px] + eps);
          const bool seen = std::max(alpha[px], alpha_prev[px]) > opt.alpha_threshold;
          pending_label.push_back(seen && std::fabs(d_all - d_clean) > std::fabs(d_clean)
                                      ? kLabelRain
                                      : kLabelBackground);
        }
        if (k == preview_k) pv.rainy = rainy;
        std::swap(alpha, alpha_prev);
        std::swap(frame, clean_prev);
        std::swap(rainy, rainy_prev);
      }
      events_so_far += pending.size() - before;
      flush(frame_us(k) + 1);
      tick();
    }
    if (streak) streak->emit_until(windows * opt.window_us, pending);
    flush(windows * opt.window_us);
    run.particles = streak ? streak->drops() : field.particles().size();
    run.simulated_s = double(end_us) * 1e-6;
    run.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_run).count();
    if (sink.preview) sink.preview(pv);
    runs.push_back(run);
  }
  return runs;
}

}  // namespace premamba::sim
