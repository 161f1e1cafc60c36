// The native module _premamba, one registration function per area (module.cpp calls them).
#pragma once
#include <pybind11/pybind11.h>

namespace premamba::python {

void bind_io(pybind11::module_& m);        // read, open, write, Writer (bind_io.cpp)
void bind_derainer(pybind11::module_& m);  // Derainer, threads, engine (bind_derainer.cpp)
void bind_filters(pybind11::module_& m);   // the classic filters (bind_filters.cpp)
void bind_tools(pybind11::module_& m);     // metrics, render, write_png, simulate (bind_tools.cpp)

}  // namespace premamba::python
