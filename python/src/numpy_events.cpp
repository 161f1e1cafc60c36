// numpy <-> EventBuffer (numpy_events.hpp). A structured array is an array of structures and the
// EventBuffer a structure of arrays, so each direction is one copy per column; numpy does the
// casts (strided field views included) and the range checks before any value is narrowed.
#include "numpy_events.hpp"

#include <cstring>
#include <limits>

namespace premamba::python {

namespace {

py::module_ numpy() {
  return py::module_::import("numpy");
}

std::string dtype_str(const py::array& a) {
  return py::str(a.dtype()).cast<std::string>();
}

/// Index of the first true entry of a bool array, or -1.
int64_t first_true(const py::object& mask) {
  py::module_ np = numpy();
  if (!np.attr("any")(mask).cast<bool>()) return -1;
  return np.attr("argmax")(mask).cast<int64_t>();
}

[[noreturn]] void bad_value(const char* arg, const std::string& field, const py::array& col,
                            int64_t i, const std::string& expected) {
  throw py::value_error(std::string(arg) + "[" + std::to_string(i) + "]." + field + " = " +
                        py::str(col[py::int_(i)]).cast<std::string>() + ": expected " + expected);
}

/// The field `name` of `a`, checked to be of a kind in `kinds` ("iub": integer, unsigned, bool).
py::array field(const py::array& a, const char* name, const char* kinds, const char* arg,
                const char* expected) {
  py::array col = a[py::str(name)];
  const char kind = col.dtype().kind();
  if (!std::strchr(kinds, kind))
    throw py::value_error(std::string(arg) + ": field '" + name + "' is " + dtype_str(col) +
                          ", expected " + expected);
  return col;
}

/// Copies `col` (n values, cast to T) into dst after checking lo <= v <= hi (no check when
/// lo > hi).
template <typename T>
void copy_checked(const py::array& col, T* dst, size_t n, long long lo, long long hi,
                  const char* arg, const char* name, const std::string& expected) {
  if (n == 0) return;
  py::module_ np = numpy();
  if (lo <= hi && col.dtype().kind() != 'b') {  // lo > hi: every value of the dtype fits T
    const py::object outside = np.attr("logical_or")(np.attr("less")(col, py::int_(lo)),
                                                     np.attr("greater")(col, py::int_(hi)));
    const int64_t i = first_true(outside);
    if (i >= 0) bad_value(arg, name, col, i, expected);
  }
  auto c = py::array_t<T, py::array::c_style | py::array::forcecast>::ensure(col);
  std::memcpy(dst, c.data(), n * sizeof(T));
}

}  // namespace

py::dtype event_dtype(bool with_label, bool with_prob) {
  py::list fields;
  fields.append(py::make_tuple("x", "<u2"));
  fields.append(py::make_tuple("y", "<u2"));
  fields.append(py::make_tuple("t", "<i8"));
  fields.append(py::make_tuple("p", "u1"));
  if (with_label) fields.append(py::make_tuple("label", "i1"));
  if (with_prob) fields.append(py::make_tuple("prob", "<f4"));
  return py::dtype::from_args(fields);
}

EventBuffer events_from_numpy(const py::handle& obj, const Geometry& g, const char* arg) {
  if (!py::isinstance<py::array>(obj))
    throw py::type_error(std::string(arg) +
                         ": expected a numpy structured array with fields x, y, t, p (tonic's "
                         "layout), got " +
                         py::str(py::type::handle_of(obj).attr("__name__")).cast<std::string>());
  const py::array a = py::reinterpret_borrow<py::array>(obj);
  const py::object names = a.dtype().attr("names");
  if (names.is_none())
    throw py::value_error(std::string(arg) +
                          ": expected a structured array with fields x, y, t, p (tonic's "
                          "layout), got dtype " +
                          dtype_str(a));
  if (a.ndim() != 1)
    throw py::value_error(std::string(arg) + ": expected a 1-D array of events, got " +
                          std::to_string(a.ndim()) + " dimensions");
  bool has_label = false, has_prob = false;
  for (const char* need : {"x", "y", "t", "p"}) {
    bool found = false;
    for (const py::handle n : names) found |= n.cast<std::string>() == need;
    if (!found)
      throw py::value_error(std::string(arg) + ": no field '" + need +
                            "' (expected x, y, t, p as tonic names them), dtype " + dtype_str(a));
  }
  for (const py::handle n : names) {
    has_label |= n.cast<std::string>() == "label";
    has_prob |= n.cast<std::string>() == "prob";
  }
  const size_t n = size_t(a.shape(0));
  EventBuffer ev;
  ev.geometry = g;
  ev.resize_events(n);
  const std::string coord = "an integer pixel coordinate in 0..65535";
  copy_checked(field(a, "x", "iu", arg, "integers"), ev.x.data(), n, 0, 65535, arg, "x", coord);
  copy_checked(field(a, "y", "iu", arg, "integers"), ev.y.data(), n, 0, 65535, arg, "y", coord);
  {
    const py::array t = field(a, "t", "iu", arg, "integer microseconds (tonic's convention)");
    if (t.dtype().kind() == 'u' && t.dtype().itemsize() >= 8)  // only uint64 can exceed int64
      copy_checked(t, ev.t.data(), n, 0, std::numeric_limits<long long>::max(), arg, "t",
                   "a time in microseconds that fits int64");
    else
      copy_checked(t, ev.t.data(), n, 0, -1, arg, "t", "");
  }
  {
    const py::array p = field(a, "p", "iub", arg, "bool or integers (0 / 1 or -1 / +1)");
    if (n && p.dtype().kind() != 'b') {
      py::module_ np = numpy();
      const int64_t i = first_true(np.attr("logical_or")(np.attr("less")(p, py::int_(-1)),
                                                         np.attr("greater")(p, py::int_(1))));
      if (i >= 0) bad_value(arg, "p", p, i, "a polarity 0 / 1 or -1 / +1");
    }
    // -1 (OFF as EventRain-27K stores it) and 0 are OFF, 1 is ON.
    const py::array on = numpy().attr("greater")(p, py::int_(0));
    copy_checked(on, ev.p.data(), n, 0, -1, arg, "p", "");
  }
  if (has_label) {
    ev.label.resize(n);
    copy_checked(field(a, "label", "iub", arg, "integers -1 / 0 / 1"), ev.label.data(), n, -1, 1,
                 arg, "label", "-1 (unknown), 0 (background) or 1 (rain)");
  }
  if (has_prob) {
    ev.prob.resize(n);
    const py::array col = field(a, "prob", "f", arg, "floats");
    if (n) {
      auto c = py::array_t<float, py::array::c_style | py::array::forcecast>::ensure(col);
      std::memcpy(ev.prob.data(), c.data(), n * sizeof(float));
    }
  }
  try {
    ev.validate();  // coordinates inside a known sensor size
  } catch (const std::invalid_argument& e) {
    throw py::value_error(std::string(arg) + ": " + e.what());
  }
  return ev;
}

py::array events_to_numpy(const EventBuffer& ev, bool with_label, bool with_prob) {
  const bool label = with_label || ev.has_labels(), prob = with_prob || ev.has_probability();
  const int8_t no_label = kLabelUnknown;
  const float no_prob = std::numeric_limits<float>::quiet_NaN();
  const py::dtype dt = event_dtype(label, prob);
  const size_t n = ev.size();
  py::array out(dt, std::vector<py::ssize_t>{py::ssize_t(n)});
  auto* base = static_cast<uint8_t*>(out.mutable_data());
  const size_t item = size_t(dt.itemsize());
  {
    py::gil_scoped_release release;
    for (size_t i = 0; i < n; ++i) {  // packed fields: x 0, y 2, t 4, p 12, label 13, prob 13/14
      uint8_t* r = base + i * item;
      std::memcpy(r, &ev.x[i], 2);
      std::memcpy(r + 2, &ev.y[i], 2);
      std::memcpy(r + 4, &ev.t[i], 8);
      r[12] = ev.p[i];
      if (label) std::memcpy(r + 13, ev.has_labels() ? &ev.label[i] : &no_label, 1);
      if (prob)
        std::memcpy(r + (label ? 14 : 13), ev.has_probability() ? &ev.prob[i] : &no_prob, 4);
    }
  }
  return out;
}

Geometry geometry_from_python(const py::handle& s, const char* arg) {
  if (s.is_none()) return {};
  const auto fail = [&] {
    throw py::value_error(std::string(arg) + ": expected (width, height) or tonic's (width, " +
                          "height, polarities) with positive integers, got " +
                          py::repr(s).cast<std::string>());
  };
  if (!py::isinstance<py::sequence>(s) || py::isinstance<py::str>(s)) fail();
  const py::sequence seq = py::reinterpret_borrow<py::sequence>(s);
  if (seq.size() != 2 && seq.size() != 3) fail();
  long long w = 0, h = 0;
  try {
    w = seq[0].cast<long long>();
    h = seq[1].cast<long long>();
  } catch (const py::cast_error&) {
    fail();
  }
  if (w <= 0 || h <= 0 || w > 65536 || h > 65536) fail();
  return {int(w), int(h)};
}

py::object geometry_to_python(const Geometry& g) {
  if (!g.known()) return py::none();
  return py::make_tuple(g.width, g.height);
}

std::string path_from_python(const py::handle& path, const char* arg) {
  try {
    return py::module_::import("os").attr("fspath")(path).cast<std::string>();
  } catch (const py::error_already_set&) {
    throw py::type_error(std::string(arg) + ": expected a str or os.PathLike file name, got " +
                         py::repr(path).cast<std::string>());
  } catch (const py::cast_error&) {
    throw py::type_error(std::string(arg) + ": expected a str file name (not bytes), got " +
                         py::repr(path).cast<std::string>());
  }
}

}  // namespace premamba::python
