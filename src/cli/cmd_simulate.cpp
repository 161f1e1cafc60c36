// premamba simulate --out DIR: labelled rain (or snow) events rendered into a clean video, in
// the EventRain-27K synthetic layout, with a preview picture and a summary per intensity.
#include <fmt/format.h>
#include <fmt/ranges.h>

#include <cmath>

#include "cli/app.hpp"
#include "cli/model_flags.hpp"
#include "premamba/sim.hpp"

namespace premamba::cli {

namespace {

struct SimulateFlags {
  std::string out, rain = "5,20,50,80,125,150", scene = "drive", images, labels = "membership",
                   size = "460x352", window = "100ms", recordings, generator = "physics";
  double duration = 10, fps = 30, frame_rate = 0, contrast = 0.2, sigma = 0.03, refractory_us = 100,
         shot_noise_hz = 0, leak_hz = 0, wind = 0, alpha_threshold = 0.02, shake = 0, speed = 1;
  std::string drop_size = "0.5,6";
  bool snow = false, quiet = false;
  uint64_t seed = 1;
  std::vector<std::string> backgrounds;
  double background_start = 0, background_level = 0.25, background_speed = 1, background_keep = 1;
};

/// "5,20,50" -> rain rates in mm/h (SimulateOptions::validate checks their range).
std::vector<double> parse_rates(const std::string& s) {
  std::vector<double> out;
  for (const std::string& item : split_commas(s)) {
    const std::optional<double> v = parse_number(item);
    if (!v) throw std::invalid_argument("--rain '" + s + "': '" + item + "' is not a number");
    out.push_back(*v);
  }
  return out;
}

}  // namespace

void register_simulate(CLI::App& app, Command& run) {
  auto* cmd = app.add_subcommand("simulate", handed_over_summary("simulate"));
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
  cmd->add_option("--speed", f->speed,
                  "playback speed of the scene or images: every motion times this (1: real time)")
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
  cmd->add_option("--background-speed", f->background_speed,
                  "play each background recording this many times as fast (augmentation)")
      ->capture_default_str();
  cmd->add_option("--background-keep", f->background_keep,
                  "keep this share of each background recording's events, chosen at random "
                  "(rate thinning, augmentation)")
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
  cmd->add_option("--generator", f->generator,
                  "rain model: physics (particles rendered into frames through ESIM) or streak "
                  "(event-space drop trajectories with per-sequence random camera, rain and "
                  "sensor; docs/generators.md)")
      ->capture_default_str();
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
      o.speed = f->speed;
      {
        const std::vector<std::string> items = split_commas(f->drop_size);
        const std::optional<double> lo = items.size() == 2 ? parse_number(items[0]) : std::nullopt,
                                    hi = items.size() == 2 ? parse_number(items[1]) : std::nullopt;
        if (!lo || !hi)
          throw std::invalid_argument("--drop-size '" + f->drop_size +
                                      "': expected MIN,MAX in mm (two numbers)");
        o.particles.d_min_mm = *lo;
        o.particles.d_max_mm = *hi;
      }
      o.labels = sim::parse_label_rule(f->labels);
      o.generator = sim::parse_rain_generator(f->generator);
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
      o.background_speed = f->background_speed;
      o.background_keep = f->background_keep;

      Progress prog("simulating", stderr_is_terminal() && !f->quiet);
      const auto runs = sim::simulate_layout(
          o, f->out, f->recordings,
          [&](double fraction, uint64_t events) { prog.update(events, fraction); });
      uint64_t total = 0;
      for (const auto& r : runs) total += r.events;
      prog.done(total);
      const bool membership = o.labels == sim::LabelRule::Membership;
      const std::string source =
          !o.backgrounds.empty() ? "background:" + fmt::format("{}", fmt::join(o.backgrounds, ","))
          : o.images.empty()     ? sim::scene_name(o.scene)
                                 : "images:" + o.images;
      std::string table = "| rain (mm/h) | events/s | rain events/s | rain share | particles | " +
                          std::string(membership ? "collisions" : "suspect bg / rain") +
                          " | time |\n" + "|---|---|---|---|---|---|---|\n";
      for (const auto& r : runs) {
        const double secs = std::max(r.simulated_s, 1e-9);
        const double share = r.events ? double(r.rain) / double(r.events) : 0;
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
      if (!f->quiet)
        fmt::print("{}\n{} -> {} (preview.png, summary.json)\n", table, source, f->out);
      return 0;
    };
  });
}

}  // namespace premamba::cli
