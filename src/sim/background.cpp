// Rain over real recordings (sim.hpp, SimulateOptions::backgrounds; `simulate --background`):
// the recording's events are the clean events, the rain layer is rendered for its sensor and
// merged in by the official membership rule. Every file is streamed window by window (a pass
// to measure it, one for raw_data, one per intensity), so a recording larger than memory works.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <limits>
#include <stdexcept>

#include "premamba/eventrain.hpp"
#include "premamba/io.hpp"
#include "premamba/sim.hpp"
#include "sim/simulate_internal.hpp"

namespace premamba::sim::detail {

namespace {

constexpr size_t kChunk = size_t(1) << 18;  // events per read

/// What the first pass learns of a recording, and the part of it that is used.
struct Segment {
  std::string path;
  Geometry geometry;
  int64_t t_begin = 0, t_end = 0;  // used times [t_begin, t_end), the file's clock
  int64_t first_window = 0;        // global index of the segment's first window
  int64_t windows = 0;
  double speed = 1, keep = 1;  // SimulateOptions::background_speed, background_keep
  uint64_t seed = 0;           // of the thinning
  /// Segment time of a file time in [t_begin, t_end).
  int64_t played(int64_t t) const {
    return speed == 1 ? t - t_begin : int64_t(std::floor(double(t - t_begin) / speed));
  }
  /// Whether the segment keeps the `ordinal`-th event of the file (0-based, in file order).
  bool kept(uint64_t ordinal) const {
    return keep >= 1 || double(mix(seed, ordinal) >> 11) * 0x1.0p-53 < keep;
  }
};

Segment measure(const std::string& path, const SimulateOptions& opt) {
  auto reader = open_reader(path);
  Segment s;
  s.path = path;
  s.geometry = reader->info().geometry;
  int64_t t_min = std::numeric_limits<int64_t>::max(), t_max = std::numeric_limits<int64_t>::min();
  int max_x = -1, max_y = -1;
  uint64_t events = 0, rain = 0;
  EventBuffer chunk;
  while (reader->read_chunk(chunk, kChunk)) {
    events += chunk.size();
    for (size_t i = 0; i < chunk.size(); ++i) {
      t_min = std::min(t_min, chunk.t[i]);
      t_max = std::max(t_max, chunk.t[i]);
      max_x = std::max(max_x, int(chunk.x[i]));
      max_y = std::max(max_y, int(chunk.y[i]));
    }
    for (int8_t l : chunk.label) rain += l == kLabelRain;
  }
  if (events == 0) throw std::invalid_argument("--background " + path + ": holds no events");
  if (rain > 0)
    throw std::invalid_argument("--background " + path + ": " + std::to_string(rain) + " of its " +
                                std::to_string(events) +
                                " events are labelled rain; a background must be a dry recording");
  if (!s.geometry.known()) s.geometry = {max_x + 1, max_y + 1};
  const double start_us = std::round(opt.background_start_s * 1e6);
  const double span_us = double(t_max) - double(t_min) + 1;
  if (start_us >= span_us)
    throw std::invalid_argument("--background " + path + ": the start " +
                                std::to_string(opt.background_start_s) +
                                " s lies beyond the recording's end (its events span " +
                                std::to_string(span_us * 1e-6) + " s)");
  // The file's time that fills duration_s when played background_speed times as fast.
  const double length_us =
      std::min(span_us - start_us, std::round(opt.duration_s * 1e6 * opt.background_speed));
  s.t_begin = t_min + int64_t(start_us);
  s.t_end = s.t_begin + std::max<int64_t>(1, int64_t(length_us));
  s.speed = opt.background_speed;
  s.keep = opt.background_keep;
  s.seed = mix(opt.seed, std::hash<std::string>{}(path));
  s.windows = (s.played(s.t_end - 1) + opt.window_us) / opt.window_us;
  return s;
}

/// A segment's events window by window, times shifted so that the segment starts at 0.
class SegmentWindows {
 public:
  SegmentWindows(const Segment& s, int64_t window_us)
      : seg_(s), window_us_(window_us), reader_(open_reader(s.path)) {
    held_.geometry = s.geometry;
  }
  /// The events of the next window, [w * window, (w + 1) * window) in segment time, sorted by
  /// time (stable). Counts into `late` the events whose time fell in a window already returned.
  EventBuffer next(uint64_t& late) {
    const int64_t a = next_ * window_us_, b = a + window_us_;
    ++next_;
    EventBuffer out;
    out.geometry = seg_.geometry;
    for (;;) {
      // Take what is held: events before b go out (those before a are late), the rest wait.
      size_t keep = 0;
      for (size_t i = 0; i < held_.size(); ++i) {
        const int64_t t = held_.t[i];
        if (t >= b) {
          held_.x[keep] = held_.x[i], held_.y[keep] = held_.y[i], held_.t[keep] = t,
          held_.p[keep] = held_.p[i];
          ++keep;
        } else if (t < a) {
          ++late;
        } else {
          out.push_back(held_.x[i], held_.y[i], t, held_.p[i]);
        }
      }
      held_.resize_events(keep);
      // A file is read past b only as far as one chunk that ends at or after b: events are
      // nearly time-ordered, so the rest belongs to later windows.
      if (done_ || (keep > 0 && held_.t[keep - 1] >= b)) break;
      if (!read()) break;
    }
    out.sort_by_time();
    return out;
  }

 private:
  /// Appends the next chunk's events inside the segment (shifted) to held_.
  bool read() {
    if (!reader_->read_chunk(chunk_, kChunk) || chunk_.t.front() >= seg_.t_end) {
      done_ = true;  // the file, or the segment, ends (events come nearly time-ordered)
      return false;
    }
    for (size_t i = 0; i < chunk_.size(); ++i) {
      const int64_t t = chunk_.t[i];
      const uint64_t ordinal = ordinal_++;
      if (t < seg_.t_begin || t >= seg_.t_end || !seg_.kept(ordinal)) continue;
      held_.push_back(chunk_.x[i], chunk_.y[i], seg_.played(t), chunk_.p[i]);
    }
    return true;
  }

  Segment seg_;
  int64_t window_us_;
  std::unique_ptr<EventReader> reader_;
  EventBuffer chunk_, held_;
  int64_t next_ = 0;
  uint64_t ordinal_ = 0;  // events of the file read so far
  bool done_ = false;
};

void shift_times(EventBuffer& ev, int64_t by) {
  for (auto& t : ev.t) t += by;
}

/// A picture of events as an intensity (the preview's "clean frame" of a recording): grey with
/// ON events brighter and OFF darker, so that the rain can be composited over it.
std::vector<float> event_picture(const EventBuffer& ev, const Geometry& g) {
  std::vector<float> img(size_t(g.width) * size_t(g.height), 0.25f);
  for (size_t i = 0; i < ev.size(); ++i) {
    float& v = img[size_t(ev.y[i]) * size_t(g.width) + ev.x[i]];
    v = std::clamp(v + (ev.p[i] ? 0.12f : -0.12f), 0.02f, 1.f);
  }
  return img;
}

}  // namespace

std::vector<SimulatedRun> simulate_over_recordings(const SimulateOptions& opt,
                                                   const SimulationSink& sink,
                                                   const SimProgress& progress) {
  std::vector<Segment> segments;
  int64_t windows = 0;
  for (const auto& path : opt.backgrounds) {
    segments.push_back(measure(path, opt));
    segments.back().first_window = windows;
    windows += segments.back().windows;
  }
  // No video to bound the motion: the internal frame rate of the procedural scenes' floor.
  const double rate = opt.frame_rate_hz > 0 ? opt.frame_rate_hz : 1000.0;
  auto frame_us = [&](int64_t k) { return int64_t(std::llround(double(k) * 1e6 / rate)); };
  auto frames_of = [&](const Segment& s) {
    return std::max<int64_t>(2,
                             int64_t(std::ceil(double(s.played(s.t_end - 1) + 1) * 1e-6 * rate)));
  };
  double total_work = 0, work = 0;
  for (const auto& s : segments)
    total_work += double(s.windows + frames_of(s) * int64_t(opt.rates_mm_h.size()));
  uint64_t events_so_far = 0;
  auto tick = [&](double n) {
    work += n;
    if (progress) progress(std::min(1.0, work / total_work), events_so_far);
  };

  const bool streak = opt.generator == RainGenerator::Streak;
  std::vector<StreakDraw> draws;  // streak: one per segment, for every intensity
  for (size_t si = 0; streak && si < segments.size(); ++si) draws.push_back(streak_draw(opt, si));
  // The streak draw's sensor noise over segment si, regenerated identically on every pass.
  const auto noise_source = [&](size_t si) {
    const Segment& s = segments[si];
    return std::make_unique<StreakRain>(s.geometry.width, s.geometry.height, 1.0, draws[si],
                                        streak_noise_seed(opt.seed, si));
  };
  // The recording's next window, with the draw's noise merged in (streak).
  const auto next_clean = [&](SegmentWindows& bg, StreakRain* noise, int64_t w, uint64_t& late,
                              uint64_t* noise_count) {
    EventBuffer clean = bg.next(late);
    if (!noise) return clean;
    EventBuffer extra;
    extra.geometry = clean.geometry;
    noise->emit_noise(w * opt.window_us, (w + 1) * opt.window_us, extra);
    if (noise_count) *noise_count += extra.size();
    EventBuffer merged = merge_by_time(clean, extra);
    merged.geometry = clean.geometry;
    return merged;
  };

  // raw_data: the recordings' windows, once.
  for (size_t si = 0; si < segments.size(); ++si) {
    const Segment& s = segments[si];
    SegmentWindows bg(s, opt.window_us);
    std::unique_ptr<StreakRain> noise = streak ? noise_source(si) : nullptr;
    uint64_t late = 0;
    for (int64_t w = 0; w < s.windows; ++w) {
      EventBuffer clean = next_clean(bg, noise.get(), w, late, nullptr);
      events_so_far += clean.size();
      shift_times(clean, s.first_window * opt.window_us);
      if (sink.clean_window) sink.clean_window(s.first_window + w, clean);
      tick(1);
    }
  }

  EsimOptions eo = opt.esim;
  eo.shot_noise_hz = eo.leak_hz = 0;  // the recording brings its own noise, labelled background
  std::vector<SimulatedRun> runs;
  for (size_t ri = 0; ri < opt.rates_mm_h.size(); ++ri) {
    const auto t_run = std::chrono::steady_clock::now();
    SimulatedRun run;
    run.rate_mm_h = opt.rates_mm_h[ri];
    SimPreview pv;
    pv.rate_mm_h = run.rate_mm_h;
    for (size_t si = 0; si < segments.size(); ++si) {
      const Segment& s = segments[si];
      const int W = s.geometry.width, H = s.geometry.height;
      PinholeCamera cam = PinholeCamera::with_size(W, H);
      cam.exposure_s = 1.0 / rate;
      cam.aperture_f = opt.camera.aperture_f;
      cam.focus_m = opt.camera.focus_m;
      const ParticleOptions po = run_particles(opt, run.rate_mm_h, 0.0, opt.particles);
      ParticleField field(cam, po, mix(particle_seed(opt.seed, ri), si));
      std::unique_ptr<StreakRain> rain_streaks, noise;
      if (streak) {
        rain_streaks = std::make_unique<StreakRain>(W, H, run.rate_mm_h, draws[si],
                                                    streak_seed(opt.seed, si, ri));
        noise = noise_source(si);
        run.draws.push_back(draws[si].json());
      }
      EventSimulator esim(W, H, eo, mix(esim_seed(opt.seed), si));
      const std::vector<float> grey(size_t(W) * size_t(H), float(opt.background_level));
      std::vector<float> rainy(grey.size()), alpha(grey.size());
      SegmentWindows bg(s, opt.window_us);
      EventBuffer pending;  // the rain layer's events not yet merged, segment time
      pending.geometry = s.geometry;
      const int64_t frames = frames_of(s);
      const int64_t preview_k =
          si == 0
              ? std::clamp<int64_t>(
                    std::llround((opt.preview_s >= 0 ? opt.preview_s
                                                     : double(s.played(s.t_end - 1) + 1) * 5e-7) *
                                 rate),
                    1, frames - 1)
              : -1;
      const int64_t preview_us = preview_k >= 0 ? frame_us(preview_k) : -1, half = 10000;
      std::vector<float> preview_alpha;  // the rain layer's opacity at preview_k
      int64_t next_window = 0;
      auto flush = [&](int64_t upto_us) {  // every window ending at or before upto_us
        while (next_window < s.windows && (next_window + 1) * opt.window_us <= upto_us) {
          const int64_t b = (next_window + 1) * opt.window_us;
          const size_t end = lower_bound_time(pending, b);
          const EventBuffer clean = next_clean(bg, noise.get(), next_window, run.late, &run.noise);
          EventBuffer labelled = membership_window(clean, pending.slice(0, end), run);
          pending = pending.slice(end, pending.size());
          if (preview_us >= 0) {
            if (pv.events.empty()) pv.events.geometry = s.geometry;
            pv.events.append(labelled, lower_bound_time(labelled, preview_us - half),
                             lower_bound_time(labelled, preview_us + half));
          }
          shift_times(labelled, s.first_window * opt.window_us);
          if (sink.window) sink.window(run.rate_mm_h, s.first_window + next_window, labelled);
          ++next_window;
        }
      };
      for (int64_t k = 0; k < frames; ++k) {
        const size_t before = pending.size();
        if (rain_streaks) {
          // Up to the last window boundary that flush() below reaches (as in simulate.cpp).
          rain_streaks->emit_until((frame_us(k) + 1) / opt.window_us * opt.window_us, pending);
          if (k == preview_k) preview_alpha.assign(grey.size(), 0.f);  // no frames to show
        } else {
          field.advance_to(double(k) / rate);
          field.render(grey.data(), rainy.data(), alpha.data());
          esim.add_frame(frame_us(k), rainy.data(), pending);
          if (k == preview_k) preview_alpha = alpha;
        }
        events_so_far += pending.size() - before;
        flush(frame_us(k) + 1);
        tick(1);
      }
      if (rain_streaks) rain_streaks->emit_until(s.windows * opt.window_us, pending);
      flush(s.windows * opt.window_us);
      run.particles += rain_streaks ? rain_streaks->drops() : field.particles().size();
      run.simulated_s += double(s.played(s.t_end - 1) + 1) * 1e-6;
      if (preview_us >= 0) {
        // The recording's events around the preview time as a picture, the rain composited
        // over it with the opacity of the preview frame (radiance as over the grey).
        std::vector<uint8_t> is_bg(pv.events.size());
        for (size_t i = 0; i < is_bg.size(); ++i) is_bg[i] = pv.events.label[i] == kLabelBackground;
        pv.width = W;
        pv.height = H;
        pv.t_us = preview_us + s.first_window * opt.window_us;
        pv.clean = event_picture(pv.events.select(is_bg), s.geometry);
        pv.rainy = pv.clean;
        const float radiance = field.radiance(grey.data()).over(float(opt.background_level));
        for (size_t i = 0; i < pv.rainy.size(); ++i)
          pv.rainy[i] = (1 - preview_alpha[i]) * pv.clean[i] + preview_alpha[i] * radiance;
        shift_times(pv.events, s.first_window * opt.window_us);
      }
    }
    run.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t_run).count();
    if (sink.preview) sink.preview(pv);
    runs.push_back(run);
  }
  return runs;
}

}  // namespace premamba::sim::detail
