// The simulation written in the EventRain-27K synthetic layout (sim.hpp: simulate_layout). The
// layout is the official one (pointcept/datasets/event_rain.py reads sythetic/merge_data/<R>mm and
// labels by membership in sythetic/raw_data); the summary and preview are ours.
#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>

#include "premamba/atomic_file.hpp"
#include "premamba/error.hpp"
#include "premamba/io.hpp"
#include "premamba/sim.hpp"
#include "premamba/viz.hpp"

namespace premamba::sim {

namespace fs = std::filesystem;

namespace {

/// Linear intensity -> 8-bit sRGB grey.
Image grey_image(const std::vector<float>& v, int w, int h) {  // v: [h, w]
  Image img(w, h, Rgb{0, 0, 0});
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const double l = std::clamp(double(v[size_t(y) * size_t(w) + size_t(x)]), 0.0, 1.0);
      const double s = l <= 0.0031308 ? 12.92 * l : 1.055 * std::pow(l, 1 / 2.4) - 0.055;
      const auto g = uint8_t(std::lround(255 * s));
      img.set(x, y, Rgb{g, g, g});
    }
  return img;
}

void write_summary(const SimulateOptions& o, const std::vector<SimulatedRun>& runs,
                   const fs::path& out) {
  nlohmann::json js;
  std::string source = o.images.empty() ? scene_name(o.scene) : "images:" + o.images;
  if (!o.backgrounds.empty()) {
    source = "background:";
    for (size_t i = 0; i < o.backgrounds.size(); ++i) source += (i ? "," : "") + o.backgrounds[i];
  }
  js["scene"] = source;
  js["particle"] = o.particle == ParticleKind::Snow ? "snow" : "rain";
  js["generator"] = rain_generator_name(o.generator);
  js["labels"] = label_rule_name(o.labels);
  if (o.backgrounds.empty())  // else each recording's own size
    js["sensor"] = {{"width", o.camera.width}, {"height", o.camera.height}};
  js["duration_s"] = o.duration_s;
  js["seed"] = o.seed;
  js["shake_px"] = o.shake_px;
  js["speed"] = o.speed;
  js["drop_size_mm"] = {o.particles.d_min_mm, o.particles.d_max_mm};
  js["wind_mps"] = o.particles.wind_x_mps;
  js["window_us"] = o.window_us;
  if (!o.backgrounds.empty())
    js["background_augment"] = {{"speed", o.background_speed}, {"keep", o.background_keep}};
  for (const auto& r : runs) {
    const double secs = std::max(r.simulated_s, 1e-9);
    nlohmann::json jr = {{"rate_mm_h", r.rate_mm_h},
                         {"events", r.events},
                         {"rain", r.rain},
                         {"background", r.background},
                         {"events_per_s", double(r.events) / secs},
                         {"rain_events_per_s", double(r.rain) / secs},
                         {"rain_share", r.events ? double(r.rain) / double(r.events) : 0.0},
                         {"particles", r.particles},
                         {"late_background_events", r.late},
                         {"seconds", r.seconds},
                         {"simulated_s", r.simulated_s}};
    if (o.generator == RainGenerator::Streak) {
      jr["noise_events"] = r.noise;
      for (const auto& d : r.draws) jr["draws"].push_back(nlohmann::json::parse(d));
    }
    if (o.labels == LabelRule::Membership)
      jr["collisions"] = r.collisions;
    else
      jr["suspect_background"] = r.suspect_bg, jr["suspect_rain"] = r.suspect_rain;
    js["runs"].push_back(jr);
  }
  write_file_atomically((out / "summary.json").string(), js.dump(2) + "\n");
}

}  // namespace

std::string label_rule_name(LabelRule r) {
  return r == LabelRule::Membership ? "membership" : "composite";
}

std::string rate_folder(double rate_mm_h) {
  return fmt::format("{}mm", int64_t(rate_mm_h));
}

void SimulateOptions::validate() const {
  for (double r : rates_mm_h)
    if (!(r > 0) || r != std::floor(r) || r > 10000)
      throw OptionError("rain", fmt::format("{} mm/h: expected a whole number in 1..10000 (the "
                                            "layout's folders are <R>mm)",
                                            r));
  const double lo = particles.d_min_mm, hi = particles.d_max_mm;
  if (!(lo > 0) || !(hi > lo) || !(hi <= 20))
    throw OptionError("drop_size",
                      fmt::format("{},{} mm: expected MIN,MAX with 0 < MIN < MAX <= 20", lo, hi));
}

std::vector<SimulatedRun> simulate_layout(const SimulateOptions& o, const std::string& out_dir,
                                          const std::string& recordings_ext,
                                          const SimProgress& progress) {
  o.validate();
  if (!recordings_ext.empty()) (void)parse_format(recordings_ext);  // a clear error up front
  const fs::path out(out_dir);
  fs::create_directories(out);
  WriteOptions layout_opt;  // the official files: x, y, t, p (-1 / +1), no label column
  layout_opt.write_labels = false;
  layout_opt.signed_polarity = true;
  const bool membership = o.labels == LabelRule::Membership;
  // Membership: one raw_data for every intensity (the clean video is the same). Composite:
  // raw_data differs per intensity, so each gets its own root.
  auto root_of = [&](double rate) {
    return membership ? out : out / ("composite_" + rate_folder(rate));
  };
  auto file_name = [](int64_t idx) { return fmt::format("{:010d}.npz", idx); };
  std::unique_ptr<EventWriter> recording;
  double recording_rate = -1;
  Geometry recording_geometry;
  std::vector<Image> tiles;
  SimulationSink sink;
  sink.clean_window = [&](int64_t idx, const EventBuffer& clean) {
    const fs::path dir = out / "sythetic" / "raw_data";
    fs::create_directories(dir);
    write_events((dir / file_name(idx)).string(), clean, layout_opt);
  };
  sink.window = [&](double rate, int64_t idx, const EventBuffer& labelled) {
    const fs::path root = root_of(rate) / "sythetic";
    const fs::path merge = root / "merge_data" / rate_folder(rate);
    fs::create_directories(merge);
    write_events((merge / file_name(idx)).string(), labelled, layout_opt);
    if (!membership) {
      std::vector<uint8_t> bg(labelled.size());
      for (size_t i = 0; i < bg.size(); ++i) bg[i] = labelled.label[i] == kLabelBackground;
      fs::create_directories(root / "raw_data");
      write_events((root / "raw_data" / file_name(idx)).string(), labelled.select(bg), layout_opt);
    }
    if (recordings_ext.empty()) return;
    if (rate != recording_rate) {
      if (recording) recording->close();
      fs::create_directories(out / "recordings");
      recording =
          open_writer((out / "recordings" / (rate_folder(rate) + "." + recordings_ext)).string(),
                      labelled.geometry);
      recording_rate = rate;
      recording_geometry = labelled.geometry;
    } else if (labelled.geometry != recording_geometry) {
      throw std::invalid_argument(fmt::format(
          "recordings: the backgrounds have different sensor sizes ({}x{} and {}x{}); one "
          "recording per intensity needs one size",
          recording_geometry.width, recording_geometry.height, labelled.geometry.width,
          labelled.geometry.height));
    }
    recording->write(labelled);
  };
  sink.preview = [&](const SimPreview& pv) {
    RenderOptions ro;
    ro.palette = Palette::Label;
    tiles.push_back(grey_image(pv.clean, pv.width, pv.height));
    tiles.push_back(grey_image(pv.rainy, pv.width, pv.height));
    tiles.push_back(render_frame(pv.events, 0, pv.events.size(), {pv.width, pv.height}, ro));
  };
  const std::vector<SimulatedRun> runs = simulate(o, sink, progress);
  if (recording) recording->close();
  write_png((out / "preview.png").string(), tile_images(tiles, 3));
  write_summary(o, runs, out);
  return runs;
}

}  // namespace premamba::sim
