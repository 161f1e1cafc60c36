// premamba simulate --out DIR: labelled rain (or snow) events rendered into a clean video, in
// the EventRain-27K synthetic layout, with a preview picture and a summary per intensity.
#include <fmt/format.h>
#include <fmt/ranges.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>

#include "cli/common.hpp"
#include "premamba/sim.hpp"
#include "premamba/viz.hpp"

namespace premamba::cli {

namespace fs = std::filesystem;

namespace {

struct SimulateFlags {
  std::string out, rain = "5,20,50,80,125,150", scene = "drive", images, labels = "membership",
                   size = "460x352", window = "100ms", recordings;
  double duration = 10, fps = 30, frame_rate = 0, contrast = 0.2, sigma = 0.03, refractory_us = 100,
         shot_noise_hz = 0, leak_hz = 0, wind = 0, alpha_threshold = 0.02, shake = 0;
  std::string drop_size = "0.5,6";
  bool snow = false, quiet = false;
  uint64_t seed = 1;
  std::vector<std::string> backgrounds;
  double background_start = 0, background_level = 0.25;
};

std::vector<double> parse_rates(const std::string& s) {
  std::vector<double> out;
  for (const std::string& item : split_commas(s)) {
    const std::optional<double> v = parse_number(item);
    if (!v || !(*v > 0) || *v != std::floor(*v) || *v > 10000)
      throw std::invalid_argument(
          "--rain '" + s + "': '" + item +
          "' is not a whole rain rate in mm/h (the layout's folders are <R>mm, R an integer)");
    out.push_back(*v);
  }
  return out;
}

std::string group_name(double rate) {
  return fmt::format("{}mm", int64_t(rate));
}

/// Linear intensity -> 8-bit sRGB grey.
Image grey_image(const std::vector<float>& v, int w, int h) {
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

}  // namespace

void register_simulate(CLI::App& app, Command& run) {
  auto* cmd = app.add_subcommand(
      "simulate", "render labelled rain (or snow) events into a clean video (EventRain layout)");
  auto f = std::make_shared<SimulateFlags>();
  cmd->add_option("--out,-o", f->out, "output folder")->required();
  cmd->add_option("--rain", f->rain, "rain rates in mm/h, comma-separated (one run each)")
      ->capture_default_str();
  cmd->add_option("--duration", f->duration, "seconds of video per intensity")
      ->capture_default_str();
  cmd->add_option("--scene", f->scene, "procedural scene: drive, slide, fast, street or night")
      ->capture_default_str();
  cmd->add_option("--shake", f->shake, "hand-held shake of the scene, amplitude in pixels")
      ->capture_default_str();
  cmd->add_option("--drop-size", f->drop_size,
                  "rain drop diameters MIN,MAX in mm (Marshall-Palmer)")
      ->capture_default_str();
  cmd->add_option("--images", f->images, "a folder of PNG frames instead of a scene");
  cmd->add_option("--background", f->backgrounds,
                  "real recordings (any readable format, several allowed) as the clean events "
                  "instead of a scene: rain rendered for each file's sensor, membership labels");
  cmd->add_option("--background-start", f->background_start,
                  "seconds of each background recording skipped (from its first event)")
      ->capture_default_str();
  cmd->add_option("--background-level", f->background_level,
                  "linear grey the rain layer is rendered over for a recording background (with "
                  "--contrast, it sets the rain events' contrast)")
      ->capture_default_str();
  cmd->add_option("--fps", f->fps, "frame rate of --images")->capture_default_str();
  cmd->add_option("--size", f->size, "sensor size of the procedural scenes")->capture_default_str();
  cmd->add_flag("--snow", f->snow, "snowflakes instead of rain drops (water-equivalent rate)");
  cmd->add_option("--labels", f->labels,
                  "membership (the official layout's rule: clean events + the rain layer's) or "
                  "composite (rain occluding the scene, labelled by the rain layer's opacity)")
      ->capture_default_str();
  cmd->add_option("--alpha-threshold", f->alpha_threshold, "composite labels: opacity for rain")
      ->capture_default_str();
  cmd->add_option("--frame-rate", f->frame_rate,
                  "internal frames per second (0: from the scene's motion, >= 1000)")
      ->capture_default_str();
  cmd->add_option("--window", f->window, "window per EventRain file")->capture_default_str();
  cmd->add_option("--contrast", f->contrast, "ESIM contrast threshold (ON and OFF)")
      ->capture_default_str();
  cmd->add_option("--sigma", f->sigma, "per-pixel threshold mismatch (std. dev.)")
      ->capture_default_str();
  cmd->add_option("--refractory-us", f->refractory_us, "refractory period")->capture_default_str();
  cmd->add_option("--shot-noise-hz", f->shot_noise_hz, "v2e shot noise rate per pixel")
      ->capture_default_str();
  cmd->add_option("--leak-hz", f->leak_hz, "v2e leak event rate per pixel")->capture_default_str();
  cmd->add_option("--wind", f->wind, "horizontal wind across the image, m/s")
      ->capture_default_str();
  cmd->add_option("--recordings", f->recordings,
                  "also write one labelled recording per intensity, <out>/recordings/<R>mm.EXT "
                  "(EXT: npz, npy, h5, txt, raw, dat, aedat4)");
  cmd->add_option("--seed", f->seed, "seed of the scene, the particles and the sensor")
      ->capture_default_str();
  cmd->add_flag("-q,--quiet", f->quiet, "no progress line and no table");
  cmd->callback([f, &run] {
    run = [f] {
      sim::SimulateOptions o;
      const Geometry g = parse_geometry(f->size);
      o.camera = sim::PinholeCamera::with_size(g.width, g.height);
      o.scene = sim::parse_scene(f->scene);
      o.images = f->images;
      o.images_fps = f->fps;
      o.rates_mm_h = parse_rates(f->rain);
      o.particle = f->snow ? sim::ParticleKind::Snow : sim::ParticleKind::Rain;
      o.particles.wind_x_mps = f->wind;
      o.shake_px = f->shake;
      {
        const std::vector<std::string> items = split_commas(f->drop_size);
        const std::optional<double> lo = items.size() == 2 ? parse_number(items[0]) : std::nullopt,
                                    hi = items.size() == 2 ? parse_number(items[1]) : std::nullopt;
        if (!lo || !hi || !(*lo > 0) || !(*hi > *lo) || *hi > 20)
          throw std::invalid_argument("--drop-size '" + f->drop_size +
                                      "': expected MIN,MAX in mm with 0 < MIN < MAX <= 20");
        o.particles.d_min_mm = *lo;
        o.particles.d_max_mm = *hi;
      }
      o.labels = sim::parse_label_rule(f->labels);
      o.alpha_threshold = f->alpha_threshold;
      o.duration_s = f->duration;
      o.frame_rate_hz = f->frame_rate;
      o.window_us = parse_duration_us(f->window);
      o.esim.c_pos = o.esim.c_neg = f->contrast;
      o.esim.sigma = f->sigma;
      o.esim.refractory_us = f->refractory_us;
      o.esim.shot_noise_hz = f->shot_noise_hz;
      o.esim.leak_hz = f->leak_hz;
      o.seed = f->seed;
      o.backgrounds = f->backgrounds;
      o.background_start_s = f->background_start;
      o.background_level = f->background_level;

      const fs::path out(f->out);
      fs::create_directories(out);
      WriteOptions layout_opt;  // the official files: x, y, t, p (-1 / +1), no label column
      layout_opt.write_labels = false;
      layout_opt.signed_polarity = true;
      const bool membership = o.labels == sim::LabelRule::Membership;
      // Membership: one raw_data for every intensity (the clean video is the same). Composite:
      // raw_data differs per intensity, so each gets its own root.
      auto root_of = [&](double rate) {
        return membership ? out : out / ("composite_" + group_name(rate));
      };
      auto file_name = [](int64_t idx) { return fmt::format("{:010d}.npz", idx); };
      std::unique_ptr<EventWriter> recording;
      double recording_rate = -1;
      Geometry recording_geometry;
      std::vector<Image> tiles;
      sim::SimulationSink sink;
      sink.clean_window = [&](int64_t idx, const EventBuffer& clean) {
        const fs::path dir = out / "sythetic" / "raw_data";
        fs::create_directories(dir);
        write_events((dir / file_name(idx)).string(), clean, layout_opt);
      };
      sink.window = [&](double rate, int64_t idx, const EventBuffer& labelled) {
        const fs::path root = root_of(rate) / "sythetic";
        const fs::path merge = root / "merge_data" / group_name(rate);
        fs::create_directories(merge);
        write_events((merge / file_name(idx)).string(), labelled, layout_opt);
        if (!membership) {
          std::vector<uint8_t> bg(labelled.size());
          for (size_t i = 0; i < bg.size(); ++i) bg[i] = labelled.label[i] == kLabelBackground;
          fs::create_directories(root / "raw_data");
          write_events((root / "raw_data" / file_name(idx)).string(), labelled.select(bg),
                       layout_opt);
        }
        if (!f->recordings.empty()) {
          if (rate != recording_rate) {
            if (recording) recording->close();
            fs::create_directories(out / "recordings");
            recording = open_writer(
                (out / "recordings" / (group_name(rate) + "." + f->recordings)).string(),
                labelled.geometry);
            recording_rate = rate;
            recording_geometry = labelled.geometry;
          } else if (labelled.geometry != recording_geometry) {
            throw std::invalid_argument(fmt::format(
                "--recordings: the backgrounds have different sensor sizes ({}x{} and {}x{}); one "
                "recording per intensity needs one size",
                recording_geometry.width, recording_geometry.height, labelled.geometry.width,
                labelled.geometry.height));
          }
          recording->write(labelled);
        }
      };
      sink.preview = [&](const sim::SimPreview& pv) {
        RenderOptions ro;
        ro.palette = Palette::Label;
        tiles.push_back(grey_image(pv.clean, pv.width, pv.height));
        tiles.push_back(grey_image(pv.rainy, pv.width, pv.height));
        tiles.push_back(render_frame(pv.events, 0, pv.events.size(), {pv.width, pv.height}, ro));
      };
      Progress prog("simulating", stderr_is_terminal() && !f->quiet);
      const auto runs = sim::simulate(
          o, sink, [&](double fraction, uint64_t events) { prog.update(events, fraction); });
      if (recording) recording->close();
      uint64_t total = 0;
      for (const auto& r : runs) total += r.events;
      prog.done(total);
      write_png((out / "preview.png").string(), tile_images(tiles, 3));

      // Summary: printed (markdown) and summary.json.
      nlohmann::json js;
      const std::string source =
          !o.backgrounds.empty() ? "background:" + fmt::format("{}", fmt::join(o.backgrounds, ","))
          : o.images.empty()     ? sim::scene_name(o.scene)
                                 : "images:" + o.images;
      js["scene"] = source;
      js["particle"] = f->snow ? "snow" : "rain";
      js["labels"] = f->labels;
      if (o.backgrounds.empty())  // else each recording's own size
        js["sensor"] = {{"width", o.camera.width}, {"height", o.camera.height}};
      js["duration_s"] = o.duration_s;
      js["seed"] = o.seed;
      js["shake_px"] = o.shake_px;
      js["drop_size_mm"] = {o.particles.d_min_mm, o.particles.d_max_mm};
      js["wind_mps"] = o.particles.wind_x_mps;
      js["window_us"] = o.window_us;
      std::string table = "| rain (mm/h) | events/s | rain events/s | rain share | particles | " +
                          std::string(membership ? "collisions" : "suspect bg / rain") +
                          " | time |\n" + "|---|---|---|---|---|---|---|\n";
      for (const auto& r : runs) {
        const double secs = std::max(r.simulated_s, 1e-9);
        const double share = r.events ? double(r.rain) / double(r.events) : 0;
        nlohmann::json jr = {{"rate_mm_h", r.rate_mm_h},
                             {"events", r.events},
                             {"rain", r.rain},
                             {"background", r.background},
                             {"events_per_s", double(r.events) / secs},
                             {"rain_events_per_s", double(r.rain) / secs},
                             {"rain_share", share},
                             {"particles", r.particles},
                             {"late_background_events", r.late},
                             {"seconds", r.seconds},
                             {"simulated_s", r.simulated_s}};
        if (membership)
          jr["collisions"] = r.collisions;
        else
          jr["suspect_background"] = r.suspect_bg, jr["suspect_rain"] = r.suspect_rain;
        js["runs"].push_back(jr);
        table += fmt::format(
            "| {} | {} | {} | {:.1f} % | {} | {} | {} |\n", r.rate_mm_h,
            human_count(double(r.events) / secs), human_count(double(r.rain) / secs), 100 * share,
            r.particles,
            membership ? fmt::format("{}", r.collisions)
                       : fmt::format(
                             "{:.2f} % / {:.2f} %",
                             r.background ? 100.0 * double(r.suspect_bg) / double(r.background) : 0,
                             r.rain ? 100.0 * double(r.suspect_rain) / double(r.rain) : 0),
            human_duration(r.seconds));
      }
      {
        const std::string tmp = (out / "summary.json.tmp").string();
        std::ofstream(tmp) << js.dump(2) << "\n";
        fs::rename(tmp, out / "summary.json");
      }
      if (!f->quiet)
        fmt::print("{}\n{} -> {} (preview.png, summary.json)\n", table, source, f->out);
      return 0;
    };
  });
}

}  // namespace premamba::cli
