// Events between numpy and the library: tonic's structured arrays (fields x, y, t, p; label and
// prob when present) to and from premamba's structure-of-arrays EventBuffer, and the shared
// argument conversions of the bindings (paths, sensor sizes, error types).
#pragma once
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <string>

#include "premamba/events.hpp"

namespace premamba::python {

namespace py = pybind11;

/// The dtype the bindings hand out: x '<u2', y '<u2', t '<i8' (microseconds), p '|u1' (1 = ON),
/// then label '|i1' (-1 / 0 / 1) and prob '<f4' when present: tonic's names and field order.
py::dtype event_dtype(bool with_label, bool with_prob);

/// `events` as an EventBuffer of geometry `g`. Accepts any 1-D structured array (or record
/// array) with integer fields x, y, t and an integer or bool p (0 / 1, or -1 / +1 as
/// EventRain-27K stores it), optionally label (-1 / 0 / 1) and prob; other fields are ignored.
/// Throws py::type_error / py::value_error naming `arg`, the field and the first bad event.
EventBuffer events_from_numpy(const py::handle& events, const Geometry& g,
                              const char* arg = "events");

/// `ev` as a structured array of event_dtype: label / prob columns when `ev` has them, or when
/// asked for (then -1 / NaN where `ev` has none, so that every chunk of a stream has one dtype).
py::array events_to_numpy(const EventBuffer& ev, bool with_label = false, bool with_prob = false);

/// A sensor size: None (unknown), (W, H), or tonic's (W, H, P). Throws py::value_error.
Geometry geometry_from_python(const py::handle& sensor_size, const char* arg = "sensor_size");
/// (W, H), or None when unknown.
py::object geometry_to_python(const Geometry& g);

/// str or os.PathLike as a file name. Throws py::type_error.
std::string path_from_python(const py::handle& path, const char* arg = "path");

/// A 1-D array of `n` values of T from any array-like (bool / integer / float as T allows).
/// Throws py::value_error naming `arg` for another length or a non-numeric array.
template <typename T>
py::array_t<T, py::array::c_style | py::array::forcecast> column_from_python(const py::handle& a,
                                                                             size_t n,
                                                                             const char* arg) {
  auto col = py::array_t<T, py::array::c_style | py::array::forcecast>::ensure(a);
  if (!col) throw py::value_error(std::string(arg) + ": expected a numeric array");
  if (col.ndim() != 1 || size_t(col.shape(0)) != n)
    throw py::value_error(std::string(arg) + ": expected a 1-D array of " + std::to_string(n) +
                          " values, got shape " + std::string(py::str(col.attr("shape"))));
  return col;
}

}  // namespace premamba::python
