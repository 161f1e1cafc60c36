// _premamba: the native half of the Python package (python/premamba/__init__.py re-exports it).
// Errors: FormatError (malformed input: file, offset or field, what was expected) and IoError
// (the operating system's) become OSError subclasses; bad arguments (std::invalid_argument)
// ValueError, as pybind11 maps them.
#include <pybind11/pybind11.h>

#include "bindings.hpp"
#include "premamba/error.hpp"

namespace py = pybind11;

PYBIND11_MODULE(_premamba, m) {
  m.doc() = "premamba: rain and snow removal for event-camera streams (native module)";
  m.attr("__version__") = "0.1.0";
  py::register_exception<premamba::FormatError>(m, "FormatError", PyExc_OSError);
  py::register_exception<premamba::IoError>(m, "IoError", PyExc_OSError);
  premamba::python::bind_io(m);
  premamba::python::bind_derainer(m);
  premamba::python::bind_filters(m);
  premamba::python::bind_tools(m);
}
