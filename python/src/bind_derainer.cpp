// premamba.Derainer over premamba::Derainer (derainer.hpp), and the process-wide settings it runs
// under (threads, engine). The network runs with the GIL released.
#include <memory>
#include <optional>

#include "bindings.hpp"
#include "numpy_events.hpp"
#include "premamba/derainer.hpp"
#include "premamba/engine.hpp"
#include "premamba/tensors.hpp"

namespace premamba::python {

namespace {

class PyDerainer {
 public:
  PyDerainer(const py::object& model, int64_t window_us, int windows, const std::string& mode,
             int stride, const py::object& threshold, uint64_t seed, const py::object& sensor_size,
             const py::object& origin_us, const py::object& threads, const std::string& precision,
             const py::object& threshold_rule) {
    if (precision != "float32")
      throw py::value_error("precision '" + precision +
                            "': this build runs the network in float32 only");
    DerainerOptions o;
    o.window_us = window_us;
    o.windows = windows;
    o.mode = parse_context_mode(mode);
    o.stride = stride;
    if (!threshold.is_none()) o.threshold = threshold.cast<double>();
    if (!threshold_rule.is_none())
      o.threshold_rule = parse_threshold_rule(threshold_rule.cast<std::string>());
    o.seed = seed;
    o.geometry = geometry_from_python(sensor_size);
    if (!origin_us.is_none()) o.origin_us = origin_us.cast<int64_t>();
    o.validate();  // before the model is read
    model_path_ = model.is_none() ? default_model_path() : path_from_python(model, "model");
    if (!threads.is_none()) configure_threads(threads.cast<int>());
    configure_allocator();  // as the CLI: page faults were 12 % of a derain run
    py::gil_scoped_release release;
    d_ = std::make_unique<Derainer>(model_path_, o);
  }

  /// The labelled events of `chunk` whose labels became final (x, y, t, p, label = the
  /// prediction, prob = the rain probability).
  py::array push(const py::handle& chunk, const py::object& sensor_size) {
    const EventBuffer ev = events_from_numpy(chunk, chunk_geometry(sensor_size), "chunk");
    DerainedEvents out;
    {
      py::gil_scoped_release release;
      out = d_->push(ev);
    }
    return labelled(out);
  }

  py::array finish() {
    DerainedEvents out;
    {
      py::gil_scoped_release release;
      out = d_->finish();
    }
    return labelled(out);
  }

  /// One whole stream: (the events as handed back, their rain probability [n], rain [n]).
  DerainedEvents run(const py::handle& events, const py::object& sensor_size) {
    if (d_->events_in() != d_->events_out())
      throw py::value_error(
          "a stream is in progress (push() without finish()): call finish() first");
    const EventBuffer ev = events_from_numpy(events, chunk_geometry(sensor_size));
    DerainedEvents all;
    {
      py::gil_scoped_release release;
      all = d_->push(ev);
      DerainedEvents rest = d_->finish();
      all.events.append(rest.events);
      all.rain_probability.insert(all.rain_probability.end(), rest.rain_probability.begin(),
                                  rest.rain_probability.end());
      all.rain.insert(all.rain.end(), rest.rain.begin(), rest.rain.end());
    }
    // Events come back window by window in input order, so a time-sorted input (which push
    // requires) comes back as it went in.
    if (all.size() != ev.size())
      throw std::logic_error("Derainer returned " + std::to_string(all.size()) + " of " +
                             std::to_string(ev.size()) + " events");
    return all;
  }

  py::array rain_probability(const py::handle& events, const py::object& sensor_size) {
    DerainedEvents all = run(events, sensor_size);
    py::array_t<float> out(py::ssize_t(all.size()));
    std::copy(all.rain_probability.begin(), all.rain_probability.end(), out.mutable_data());
    return std::move(out);
  }

  py::array is_rain(const py::handle& events, const py::object& sensor_size) {
    DerainedEvents all = run(events, sensor_size);
    py::array_t<bool> out(py::ssize_t(all.size()));
    std::copy(all.rain.begin(), all.rain.end(), out.mutable_data());
    return std::move(out);
  }

  py::array derain(const py::handle& events, const py::object& sensor_size, bool rain) {
    DerainedEvents all = run(events, sensor_size);
    EventBuffer kept;
    {
      py::gil_scoped_release release;
      kept = all.predicted_as(rain);
    }
    return events_to_numpy(kept);
  }

  py::dict options() const {
    const DerainerOptions& o = d_->options();
    py::dict d;
    d["model"] = model_path_;
    d["window_us"] = o.window_us;
    d["windows"] = o.windows;
    d["mode"] = to_string(o.mode);
    d["stride"] = o.stride;
    d["threshold"] = d_->threshold();  // the options', else the model's calibrated one, else 0.5
    d["model_threshold"] =
        d_->model_threshold() ? py::object(py::float_(*d_->model_threshold())) : py::none();
    d["threshold_rule"] = to_string(d_->threshold_rule());  // the options', else the model's
    d["seed"] = o.seed;
    d["max_points"] = o.max_points;
    d["sensor_size"] = geometry_to_python(o.geometry);
    d["origin_us"] = o.origin_us ? py::object(py::int_(*o.origin_us)) : py::none();
    return d;
  }

  uint64_t events_in() const { return d_->events_in(); }
  uint64_t events_out() const { return d_->events_out(); }

 private:
  Geometry chunk_geometry(const py::object& sensor_size) const {
    const Geometry g = geometry_from_python(sensor_size);
    return g.known() ? g : d_->options().geometry;
  }
  static py::array labelled(const DerainedEvents& d) {
    EventBuffer ev;
    {
      py::gil_scoped_release release;
      ev = d.labelled();
    }
    return events_to_numpy(ev, /*with_label=*/true, /*with_prob=*/true);
  }

  std::string model_path_;
  std::unique_ptr<Derainer> d_;
};

}  // namespace

void bind_derainer(py::module_& m) {
  // LibTorch starts with one thread: all cores, or $PREMAMBA_THREADS, as the CLI does.
  configure_threads(0);
  m.def(
      "set_num_threads", [](int n) { return configure_threads(n); }, py::arg("n"),
      "worker threads of the network and filters (<= 0: $PREMAMBA_THREADS, else all cores); "
      "returns the number set");
  m.def("get_num_threads", [] { return at::get_num_threads(); });
  m.def(
      "set_engine", [](const std::string& e) { set_inference_engine(parse_inference_engine(e)); },
      py::arg("engine"), "'fast' (fused kernels, default) or 'reference' (LibTorch modules)");
  m.def("get_engine", [] { return to_string(inference_engine()); });
  m.def("default_model_path", &default_model_path);

  py::class_<PyDerainer>(m, "Derainer")
      .def(py::init<const py::object&, int64_t, int, const std::string&, int, const py::object&,
                    uint64_t, const py::object&, const py::object&, const py::object&,
                    const std::string&, const py::object&>(),
           py::arg("model") = py::none(), py::arg("window_us") = 100000, py::arg("windows") = 5,
           py::arg("mode") = "sliding", py::arg("stride") = kDefaultStride,
           py::arg("threshold") = py::none(), py::arg("seed") = 0,
           py::arg("sensor_size") = py::none(), py::arg("origin_us") = py::none(),
           py::arg("threads") = py::none(), py::arg("precision") = "float32",
           py::arg("threshold_rule") = py::none())
      .def("push", &PyDerainer::push, py::arg("chunk"), py::arg("sensor_size") = py::none())
      .def("finish", &PyDerainer::finish)
      .def("rain_probability", &PyDerainer::rain_probability, py::arg("events"),
           py::arg("sensor_size") = py::none())
      .def("is_rain", &PyDerainer::is_rain, py::arg("events"), py::arg("sensor_size") = py::none())
      .def("derain", &PyDerainer::derain, py::arg("events"), py::arg("sensor_size") = py::none(),
           py::arg("rain") = false)
      .def_property_readonly("options", &PyDerainer::options)
      .def_property_readonly("events_in", &PyDerainer::events_in)
      .def_property_readonly("events_out", &PyDerainer::events_out);
}

}  // namespace premamba::python
