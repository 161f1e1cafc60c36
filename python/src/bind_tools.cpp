// The rest of the toolkit for Python: the official metrics (metrics.hpp), event frames as arrays
// and PNG files (viz.hpp), and the simulator writing the EventRain-27K layout (sim.hpp).

#include <cstring>

#include "bindings.hpp"
#include "numpy_events.hpp"
#include "premamba/metrics.hpp"
#include "premamba/sim.hpp"
#include "premamba/viz.hpp"

namespace premamba::python {

namespace {

py::dict score_dict(const Confusion& c) {
  const Score s = official_score(c);
  py::dict d;
  d["sr"] = s.sr;
  d["nr"] = s.nr;
  d["da"] = s.da;
  d["bg_kept"] = c.bg_kept;
  d["bg_removed"] = c.bg_removed;
  d["rain_kept"] = c.rain_kept;
  d["rain_removed"] = c.rain_removed;
  d["ignored"] = c.ignored;
  return d;
}

Confusion confusion_of(const py::handle& labels, const py::handle& predictions) {
  const auto l = column_from_python<int8_t>(labels, size_t(py::len(labels)), "labels");
  const auto p = column_from_python<uint8_t>(predictions, size_t(l.shape(0)), "predictions");
  std::vector<int8_t> lab(l.data(), l.data() + l.shape(0));
  std::vector<uint8_t> pred(p.data(), p.data() + p.shape(0));
  for (size_t i = 0; i < lab.size(); ++i) {
    if (lab[i] < -1 || lab[i] > 1)
      throw py::value_error("labels[" + std::to_string(i) + "] = " + std::to_string(lab[i]) +
                            ": expected -1 (unknown), 0 (background) or 1 (rain)");
    pred[i] = pred[i] != 0;
  }
  return confusion(lab, pred);
}

Image image_from_array(const py::handle& image) {
  const auto a = py::array_t<uint8_t, py::array::c_style | py::array::forcecast>::ensure(image);
  if (!a || a.ndim() != 3 || a.shape(2) != 3)
    throw py::value_error("image: expected an H x W x 3 uint8 array");
  Image img;
  img.height = int(a.shape(0));
  img.width = int(a.shape(1));
  img.rgb.assign(a.data(), a.data() + a.size());
  return img;
}

py::array image_to_array(const Image& img) {
  py::array_t<uint8_t> a({py::ssize_t(img.height), py::ssize_t(img.width), py::ssize_t(3)});
  std::memcpy(a.mutable_data(), img.rgb.data(), img.rgb.size());
  return std::move(a);
}

py::dict run_dict(const sim::SimulatedRun& r) {
  py::dict d;
  d["rate_mm_h"] = r.rate_mm_h;
  d["events"] = r.events;
  d["rain"] = r.rain;
  d["background"] = r.background;
  d["collisions"] = r.collisions;
  d["particles"] = r.particles;
  d["late_background_events"] = r.late;
  d["seconds"] = r.seconds;
  d["simulated_s"] = r.simulated_s;
  d["noise_events"] = r.noise;
  py::list draws;  // the streak generator's per-sequence draws (StreakDraw::json)
  const py::object loads = py::module_::import("json").attr("loads");
  for (const auto& j : r.draws) draws.append(loads(j));
  d["draws"] = draws;
  return d;
}

}  // namespace

void bind_tools(py::module_& m) {
  m.def(
      "sr_nr_da",
      [](const py::handle& labels, const py::handle& predictions) {
        const Confusion c = confusion_of(labels, predictions);
        const Score s = official_score(c);
        return py::make_tuple(s.sr, s.nr, s.da);
      },
      py::arg("labels"), py::arg("predictions"),
      "the official score of one sample: labels (-1 ignored, 0 background, 1 rain) against "
      "predictions (1 / True = rain, removed): (SR, NR, DA)");
  m.def(
      "score",
      [](const py::handle& labels, const py::handle& predictions) {
        return score_dict(confusion_of(labels, predictions));
      },
      py::arg("labels"), py::arg("predictions"));

  m.def(
      "render",
      [](const py::handle& events, const py::object& sensor_size, const std::string& palette,
         bool dark, int scale) {
        EventBuffer ev = events_from_numpy(events, geometry_from_python(sensor_size));
        RenderOptions o;
        if (palette == "label")
          o.palette = Palette::Label;
        else if (palette != "polarity")
          throw py::value_error("palette '" + palette + "': expected 'polarity' or 'label'");
        if (o.palette == Palette::Label && !ev.has_labels())
          throw py::value_error("palette 'label': the events have no label field");
        if (scale < 1 || scale > 16)
          throw py::value_error("scale " + std::to_string(scale) + ": expected 1..16");
        o.dark = dark;
        o.scale = scale;
        Image img;
        {
          py::gil_scoped_release release;
          const Geometry g = ev.geometry_or_extent();
          img = render_frame(ev, 0, ev.size(), g, o);
        }
        return image_to_array(img);
      },
      py::arg("events"), py::arg("sensor_size") = py::none(), py::arg("palette") = "polarity",
      py::arg("dark") = false, py::arg("scale") = 1,
      "an H x W x 3 uint8 frame of the events (polarity colours, or rain / background / unknown "
      "with palette='label')");
  m.def(
      "write_png",
      [](const py::object& path, const py::handle& image) {
        write_png(path_from_python(path), image_from_array(image));
      },
      py::arg("path"), py::arg("image"));
  m.def(
      "read_png",
      [](const py::object& path) { return image_to_array(read_png(path_from_python(path))); },
      py::arg("path"));

  m.def(
      "simulate",
      [](const py::object& out, const std::vector<double>& rain, const std::string& scene,
         double duration, const py::object& sensor_size, uint64_t seed, bool snow,
         const py::object& background, double background_start, double background_level,
         const std::string& labels, int64_t window_us, double contrast, double wind, double shake,
         std::pair<double, double> drop_size, const py::object& recordings,
         const std::string& generator, double background_speed, double background_keep) {
        sim::SimulateOptions o;
        const Geometry g = geometry_from_python(sensor_size);
        if (!g.known()) throw py::value_error("sensor_size: expected (width, height)");
        o.camera = sim::PinholeCamera::with_size(g.width, g.height);
        o.scene = sim::parse_scene(scene);
        o.rates_mm_h = rain;
        o.duration_s = duration;
        o.seed = seed;
        o.particle = snow ? sim::ParticleKind::Snow : sim::ParticleKind::Rain;
        if (!background.is_none()) {
          if (py::isinstance<py::str>(background) || !py::isinstance<py::sequence>(background))
            o.backgrounds.push_back(path_from_python(background, "background"));
          else
            for (const py::handle b : background)
              o.backgrounds.push_back(path_from_python(b, "background"));
        }
        o.background_start_s = background_start;
        o.background_level = background_level;
        o.background_speed = background_speed;
        o.background_keep = background_keep;
        o.generator = sim::parse_rain_generator(generator);
        o.labels = sim::parse_label_rule(labels);
        o.window_us = window_us;
        o.esim.c_pos = o.esim.c_neg = contrast;
        o.particles.wind_x_mps = wind;
        o.shake_px = shake;
        o.particles.d_min_mm = drop_size.first;
        o.particles.d_max_mm = drop_size.second;
        const std::string dir = path_from_python(out, "out");
        const std::string rec = recordings.is_none() ? "" : recordings.cast<std::string>();
        std::vector<sim::SimulatedRun> runs;
        {
          py::gil_scoped_release release;
          runs = sim::simulate_layout(o, dir, rec);
        }
        py::list result;
        for (const auto& r : runs) result.append(run_dict(r));
        return result;
      },
      py::arg("out"), py::arg("rain") = std::vector<double>{5, 20, 50, 80, 125, 150},
      py::arg("scene") = "drive", py::arg("duration") = 10.0,
      py::arg("sensor_size") = py::make_tuple(460, 352), py::arg("seed") = 1,
      py::arg("snow") = false, py::arg("background") = py::none(),
      py::arg("background_start") = 0.0, py::arg("background_level") = 0.25,
      py::arg("labels") = "membership", py::arg("window_us") = 100000, py::arg("contrast") = 0.2,
      py::arg("wind") = 0.0, py::arg("shake") = 0.0,
      py::arg("drop_size") = std::pair<double, double>{0.5, 6.0},
      py::arg("recordings") = py::none(), py::arg("generator") = "physics",
      py::arg("background_speed") = 1.0, py::arg("background_keep") = 1.0,
      "simulated rain (or snow) in the EventRain-27K layout under `out` (premamba simulate); "
      "generator: 'physics' or 'streak' (docs/generators.md); returns one dict of figures per "
      "intensity (with each sequence's draw for the streak generator)");
}

}  // namespace premamba::python
