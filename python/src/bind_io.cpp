// premamba.read / write / open / Writer: every format of io.hpp, events as tonic's structured
// arrays. Decoding and encoding run with the GIL released.
#include <memory>

#include "bindings.hpp"
#include "numpy_events.hpp"
#include "premamba/io.hpp"

namespace premamba::python {

namespace {

ReadOptions read_options(const py::object& format, const py::object& sensor_size,
                         const std::string& time_unit, const std::string& evt3_time,
                         size_t chunk_events) {
  ReadOptions o;
  if (!format.is_none()) o.format = parse_format(format.cast<std::string>());
  o.geometry = geometry_from_python(sensor_size);
  o.text_time_unit = parse_time_unit(time_unit);
  o.evt3_time_rule = parse_evt3_time_rule(evt3_time);
  if (chunk_events == 0) throw py::value_error("chunk_events: expected at least 1, got 0");
  o.chunk_events = chunk_events;
  return o;
}

py::dict info_dict(const StreamInfo& s) {
  py::dict d;
  d["path"] = s.path;
  d["format"] = format_name(s.format);
  d["sensor_size"] = geometry_to_python(s.geometry);
  d["metadata"] = s.metadata;
  d["has_labels"] = s.has_labels;
  return d;
}

WriteOptions write_options(const py::object& format, bool compress, bool labels,
                           bool signed_polarity) {
  WriteOptions o;
  if (!format.is_none()) o.format = parse_format(format.cast<std::string>());
  o.compress = compress;
  o.write_labels = labels;
  o.signed_polarity = signed_polarity;
  return o;
}

/// premamba.open(path): a reader iterated chunk by chunk.
class Reader {
 public:
  Reader(std::unique_ptr<EventReader> r, size_t chunk) : reader_(std::move(r)), chunk_(chunk) {}
  py::dict info() const { return info_dict(live().info()); }
  double progress() const { return live().progress(); }
  py::array next() {
    EventBuffer chunk;
    bool more = false;
    {
      py::gil_scoped_release release;
      more = live().read_chunk(chunk, chunk_);
    }
    if (!more) throw py::stop_iteration();
    return events_to_numpy(chunk);
  }
  void close() { reader_.reset(); }

 private:
  EventReader& live() const {
    if (!reader_) throw py::value_error("I/O operation on a closed premamba reader");
    return *reader_;
  }
  std::unique_ptr<EventReader> reader_;
  size_t chunk_;
};

/// premamba.Writer(path, sensor_size): chunks streamed to a temporary file, renamed by close().
class Writer {
 public:
  Writer(std::unique_ptr<EventWriter> w, Geometry g) : writer_(std::move(w)), geometry_(g) {}
  void write(const py::handle& events) {
    const EventBuffer ev = events_from_numpy(events, geometry_);
    py::gil_scoped_release release;
    live().write(ev);
  }
  void close() {
    live().close();
    writer_.reset();
  }
  /// Drops the temporary file: nothing appears under the final name.
  void abandon() { writer_.reset(); }

 private:
  EventWriter& live() {
    if (!writer_) throw py::value_error("I/O operation on a closed premamba writer");
    return *writer_;
  }
  std::unique_ptr<EventWriter> writer_;
  Geometry geometry_;
};

}  // namespace

void bind_io(py::module_& m) {
  m.def(
      "read",
      [](const py::object& path, const py::object& format, const py::object& sensor_size,
         const std::string& time_unit, const std::string& evt3_time) {
        const std::string file = path_from_python(path);
        const ReadOptions o = read_options(format, sensor_size, time_unit, evt3_time, 1 << 20);
        EventBuffer ev;
        StreamInfo info;
        {
          py::gil_scoped_release release;
          auto reader = open_reader(file, o);
          info = reader->info();
          EventBuffer chunk;
          while (reader->read_chunk(chunk, o.chunk_events)) ev.append(chunk);
          ev.geometry = info.geometry;
        }
        return py::make_tuple(events_to_numpy(ev), info_dict(info));
      },
      py::arg("path"), py::arg("format") = py::none(), py::arg("sensor_size") = py::none(),
      py::arg("time_unit") = "auto", py::arg("evt3_time") = "openeb");

  py::class_<Reader>(m, "Reader")
      .def_property_readonly("info", &Reader::info)
      .def_property_readonly("progress", &Reader::progress)
      .def("__iter__", [](Reader& r) -> Reader& { return r; })
      .def("__next__", &Reader::next)
      .def("close", &Reader::close)
      .def("__enter__", [](Reader& r) -> Reader& { return r; })
      .def("__exit__", [](Reader& r, py::args) { r.close(); });
  m.def(
      "open",
      [](const py::object& path, size_t chunk_events, const py::object& format,
         const py::object& sensor_size, const std::string& time_unit,
         const std::string& evt3_time) {
        const std::string file = path_from_python(path);
        const ReadOptions o = read_options(format, sensor_size, time_unit, evt3_time, chunk_events);
        std::unique_ptr<EventReader> r;
        {
          py::gil_scoped_release release;
          r = open_reader(file, o);
        }
        return Reader(std::move(r), chunk_events);
      },
      py::arg("path"), py::arg("chunk_events") = size_t(1) << 20, py::arg("format") = py::none(),
      py::arg("sensor_size") = py::none(), py::arg("time_unit") = "auto",
      py::arg("evt3_time") = "openeb");

  m.def(
      "write",
      [](const py::object& path, const py::handle& events, const py::object& sensor_size,
         const py::object& format, bool compress, bool labels, bool signed_polarity) {
        const std::string file = path_from_python(path);
        EventBuffer ev = events_from_numpy(events, geometry_from_python(sensor_size));
        const WriteOptions o = write_options(format, compress, labels, signed_polarity);
        py::gil_scoped_release release;
        ev.geometry = ev.geometry_or_extent();
        write_events(file, ev, o);
      },
      py::arg("path"), py::arg("events"), py::arg("sensor_size") = py::none(),
      py::arg("format") = py::none(), py::arg("compress") = true, py::arg("labels") = true,
      py::arg("signed_polarity") = false);

  py::class_<Writer>(m, "Writer")
      .def(py::init([](const py::object& path, const py::object& sensor_size,
                       const py::object& format, bool compress, bool labels, bool signed_polarity) {
             const std::string file = path_from_python(path);
             const Geometry g = geometry_from_python(sensor_size);
             if (!g.known())
               throw py::value_error(
                   "sensor_size: a streamed file needs the sensor size up front, got None");
             const WriteOptions o = write_options(format, compress, labels, signed_polarity);
             return Writer(open_writer(file, g, o), g);
           }),
           py::arg("path"), py::arg("sensor_size"), py::arg("format") = py::none(),
           py::arg("compress") = true, py::arg("labels") = true, py::arg("signed_polarity") = false)
      .def("write", &Writer::write, py::arg("events"))
      .def("close", &Writer::close)
      .def("__enter__", [](Writer& w) -> Writer& { return w; })
      .def("__exit__", [](Writer& w, const py::object& type, py::args) {
        if (type.is_none())
          w.close();
        else
          w.abandon();  // an exception in the with block: no partial file
      });

  m.def("formats", [] {
    py::dict d;
    for (Format f : {Format::Npz, Format::Npy, Format::Text, Format::Evt2, Format::Evt3,
                     Format::Dat, Format::Aedat4, Format::Hdf5})
      d[py::str(format_name(f))] = format_can_write(f);
    return d;
  });
}

}  // namespace premamba::python
