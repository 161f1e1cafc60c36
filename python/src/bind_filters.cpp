// The classic filters (filters.hpp) for Python: make_filter with a dict of parameters (the
// Python layer, premamba/filters.py, maps keyword names such as tonic's filter_time onto it).
#include <memory>

#include "bindings.hpp"
#include "numpy_events.hpp"
#include "premamba/filters.hpp"

namespace premamba::python {

namespace {

using filters::EventFilter;
using filters::FilterOptions;

py::dict options_dict(const FilterOptions& o) {
  py::dict d;
  if (o.dt_us) d["dt_us"] = *o.dt_us;
  if (o.k) d["k"] = *o.k;
  if (o.threshold) d["threshold"] = *o.threshold;
  if (o.radius) d["radius"] = *o.radius;
  if (o.window) d["window"] = *o.window;
  if (o.match_polarity) d["match_polarity"] = *o.match_polarity;
  return d;
}

FilterOptions options_from(const py::dict& params) {
  FilterOptions o;
  for (const auto& [key, value] : params) {
    const std::string name = key.cast<std::string>();
    if (name == "match_polarity")
      o.match_polarity = value.cast<bool>();
    else if (name == "dt_us" || name == "k" || name == "threshold" || name == "radius" ||
             name == "window")
      o = filters::with_param(o, name, value.cast<double>());
    else
      throw py::value_error("unknown filter parameter '" + name +
                            "' (expected dt_us or filter_time, k, threshold, radius, window, "
                            "match_polarity)");
  }
  return o;
}

class PyFilter {
 public:
  explicit PyFilter(std::unique_ptr<EventFilter> f) : f_(std::move(f)) {}
  /// keep [n] (True = signal) and, with `score`, the method's score [n].
  py::object classify(const py::handle& events, bool score) {
    const EventBuffer ev = events_from_numpy(events, f_->geometry());
    std::vector<uint8_t> keep;
    std::vector<float> s;
    {
      py::gil_scoped_release release;
      f_->classify(ev, keep, score ? &s : nullptr);
    }
    py::array_t<bool> k(py::ssize_t(keep.size()));
    std::copy(keep.begin(), keep.end(), k.mutable_data());
    if (!score) return std::move(k);
    py::array_t<float> sc(py::ssize_t(s.size()));
    std::copy(s.begin(), s.end(), sc.mutable_data());
    return py::make_tuple(k, sc);
  }
  py::array filter(const py::handle& events) {
    const EventBuffer ev = events_from_numpy(events, f_->geometry());
    EventBuffer kept;
    {
      py::gil_scoped_release release;
      std::vector<uint8_t> keep;
      f_->classify(ev, keep);
      kept = ev.select(keep);
    }
    return events_to_numpy(kept);
  }
  EventFilter& get() { return *f_; }

 private:
  std::unique_ptr<EventFilter> f_;
};

}  // namespace

void bind_filters(py::module_& m) {
  py::class_<PyFilter>(m, "EventFilter")
      .def("classify", &PyFilter::classify, py::arg("events"), py::arg("score") = false,
           "keep mask (True = signal) of every event, in order; with score=True also the "
           "method's score (keep == score >= score_cut)")
      .def("filter", &PyFilter::filter, py::arg("events"), "the events kept")
      .def(
          "reset", [](PyFilter& f) { f.get().reset(); }, "forget every past event")
      .def_property_readonly("name", [](PyFilter& f) { return f.get().name(); })
      .def_property_readonly("options", [](PyFilter& f) { return options_dict(f.get().options()); })
      .def_property_readonly("score_cut", [](PyFilter& f) { return f.get().score_cut(); })
      .def_property_readonly("sensor_size",
                             [](PyFilter& f) { return geometry_to_python(f.get().geometry()); })
      .def("__repr__", [](PyFilter& f) { return "<premamba filter " + f.get().describe() + ">"; });

  m.def(
      "make_filter",
      [](const std::string& method, const py::object& sensor_size, const py::dict& params) {
        const Geometry g = geometry_from_python(sensor_size);
        if (!g.known()) throw py::value_error("sensor_size: a filter needs the sensor size");
        return PyFilter(filters::make_filter(method, g, options_from(params)));
      },
      py::arg("method"), py::arg("sensor_size"), py::arg("params") = py::dict());
  m.def("filter_methods", [] {
    py::list out;
    for (const auto& info : filters::filter_method_infos()) {
      py::dict d;
      d["name"] = info.name;
      d["title"] = info.title;
      d["source"] = info.source;
      d["params"] = info.params;
      d["defaults"] = options_dict(info.defaults);
      d["score"] = info.score;
      out.append(d);
    }
    return out;
  });
}

}  // namespace premamba::python
