cmake_minimum_required(VERSION 3.20)
project(premamba VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)  # Python bindings later link libpremamba into a module
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

option(PREMAMBA_BUILD_TESTS "Build the GoogleTest suite" ON)
option(PREMAMBA_BUILD_BENCH "Build the Google Benchmark programs" ON)
option(PREMAMBA_FUZZ "Build libFuzzer targets (needs clang)" OFF)
option(PREMAMBA_BUILD_PYTHON "Build the Python package (needs python3-dev, pybind11, numpy)" ON)
option(PREMAMBA_IO_ONLY "Build only the I/O library and the fuzz targets (no LibTorch)" OFF)

add_compile_options(-Wall -Wextra -Wno-unused-parameter)

find_package(ZLIB REQUIRED)
find_package(HDF5 REQUIRED COMPONENTS C)
find_package(PkgConfig REQUIRED)
pkg_check_modules(LZ4 REQUIRED IMPORTED_TARGET liblz4)
pkg_check_modules(ZSTD REQUIRED IMPORTED_TARGET libzstd)
pkg_check_modules(BLOSC REQUIRED IMPORTED_TARGET blosc)
pkg_check_modules(DEFLATE REQUIRED IMPORTED_TARGET libdeflate)
find_program(FLATC flatc REQUIRED)

# AEDAT 4 flatbuffer schema -> generated header in the build tree (our own schema, src/io/aedat4.fbs).
set(FBS ${CMAKE_CURRENT_SOURCE_DIR}/src/io/aedat4.fbs)
set(FBS_OUT ${CMAKE_CURRENT_BINARY_DIR}/generated)
add_custom_command(
  OUTPUT ${FBS_OUT}/aedat4_generated.h
  COMMAND ${CMAKE_COMMAND} -E make_directory ${FBS_OUT}
  COMMAND ${FLATC} --cpp -o ${FBS_OUT} ${FBS}
  DEPENDS ${FBS}
  COMMENT "flatc aedat4.fbs")
add_custom_target(premamba_fbs DEPENDS ${FBS_OUT}/aedat4_generated.h)

# The I/O library: every reader and writer with the event buffer and windows, without LibTorch,
# so that the fuzz targets build with sanitizers on their own (scripts/fuzz.sh, issue 14).
file(GLOB PREMAMBA_IO_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/io/*.cpp)
list(APPEND PREMAMBA_IO_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/src/events/event_buffer.cpp
     ${CMAKE_CURRENT_SOURCE_DIR}/src/events/windows.cpp)
add_library(premamba_io STATIC ${PREMAMBA_IO_SOURCES})
add_dependencies(premamba_io premamba_fbs)
target_include_directories(premamba_io
  PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src ${FBS_OUT} ${HDF5_INCLUDE_DIRS})
target_link_libraries(premamba_io
  PRIVATE ZLIB::ZLIB PkgConfig::DEFLATE ${HDF5_C_LIBRARIES} PkgConfig::LZ4 PkgConfig::ZSTD PkgConfig::BLOSC)
target_compile_definitions(premamba_io PRIVATE ${HDF5_DEFINITIONS})

if(PREMAMBA_IO_ONLY)
  add_subdirectory(fuzz)
  return()
endif()

find_package(PNG REQUIRED)
find_package(fmt REQUIRED)
find_package(CLI11 REQUIRED)
find_package(nlohmann_json REQUIRED)

# The runtime library (issue 34): what needs no LibTorch beyond the I/O (filters, pictures,
# metrics, thresholds, process set-up), so that the runtime binary `premamba` links no LibTorch.
set(PREMAMBA_RUNTIME_SOURCES)
foreach(dir runtime filters viz)
  file(GLOB dir_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/${dir}/*.cpp)
  list(APPEND PREMAMBA_RUNTIME_SOURCES ${dir_sources})
endforeach()
# The runtime network (src/runtime) and the fast engine.s kernels and drivers on raw rows (src/engine, but not its LibTorch adapter
# fused_torch.cpp) and the FLOP counters belong to it too.
file(GLOB engine_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/engine/*.cpp)
list(REMOVE_ITEM engine_sources ${CMAKE_CURRENT_SOURCE_DIR}/src/engine/fused_torch.cpp)
list(APPEND PREMAMBA_RUNTIME_SOURCES ${engine_sources}
     ${CMAKE_CURRENT_SOURCE_DIR}/src/ops/flops.cpp
     ${CMAKE_CURRENT_SOURCE_DIR}/src/eval/metrics.cpp
     ${CMAKE_CURRENT_SOURCE_DIR}/src/derain/threshold.cpp
     ${CMAKE_CURRENT_SOURCE_DIR}/src/derain/derainer.cpp)
find_package(OpenMP REQUIRED)
add_library(premamba_runtime STATIC ${PREMAMBA_RUNTIME_SOURCES})
target_include_directories(premamba_runtime
  PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(premamba_runtime PUBLIC premamba_io OpenMP::OpenMP_CXX
                      PRIVATE PNG::PNG fmt::fmt)

find_package(Torch REQUIRED)
# LibTorch's at::parallel_for (OpenMP backend in Debian's build) is inline in ATen/Parallel.h:
# the `#pragma omp parallel` is compiled in OUR translation units, so without -fopenmp every
# parallel_for here silently runs on one thread, whatever at::set_num_threads says.
find_package(OpenMP REQUIRED)
# Gloo headers for c10d's ProcessGroupGloo (libtorch_cpu has the c10d code; Debian: libgloo-dev).
find_path(GLOO_INCLUDE_DIR gloo/config.h REQUIRED)  # only checked: a system include dir
find_library(GLOO_LIBRARY gloo REQUIRED)
# cblas_sgemm for the training products (src/ops/train_gemm.cpp): the libblas.so.3 LibTorch
# loads, OpenBLAS (openmp) through Debian's alternatives.
find_library(BLAS_LIBRARY blas REQUIRED)

file(GLOB_RECURSE PREMAMBA_LIB_SOURCES CONFIGURE_DEPENDS
     ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
list(FILTER PREMAMBA_LIB_SOURCES EXCLUDE REGEX "/src/cli/")
list(REMOVE_ITEM PREMAMBA_LIB_SOURCES ${PREMAMBA_IO_SOURCES} ${PREMAMBA_RUNTIME_SOURCES})

add_library(premamba ${PREMAMBA_LIB_SOURCES})
# The inference engine's kernels, one copy per instruction set, chosen at run time
# (src/engine/isa.cpp); -ffp-contract=fast lets a * b + c become one FMA there.
if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64|amd64")
  set_source_files_properties(src/engine/kernels_avx2.cpp PROPERTIES
    COMPILE_OPTIONS "-mavx2;-mfma;-ffp-contract=fast")
  set_source_files_properties(src/engine/kernels_avx512.cpp PROPERTIES
    COMPILE_OPTIONS "-mavx512f;-mavx512dq;-mavx512bw;-mavx512vl;-mavx2;-mfma;-ffp-contract=fast")
endif()
set_source_files_properties(src/engine/kernels_generic.cpp PROPERTIES
  COMPILE_OPTIONS "-ffp-contract=fast")
add_dependencies(premamba premamba_fbs)
target_include_directories(premamba
  PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src ${FBS_OUT} ${HDF5_INCLUDE_DIRS})
target_link_libraries(premamba
  PUBLIC premamba_runtime ${TORCH_LIBRARIES} OpenMP::OpenMP_CXX
  PRIVATE ZLIB::ZLIB PNG::PNG ${HDF5_C_LIBRARIES} PkgConfig::LZ4 PkgConfig::ZSTD PkgConfig::BLOSC fmt::fmt
          ${GLOO_LIBRARY} ${BLAS_LIBRARY})
target_compile_definitions(premamba PRIVATE ${HDF5_DEFINITIONS})
# The default model's place in the source tree (derainer.cpp only: a flag on every source would
# rebuild the library when the checkout moves).
set_source_files_properties(src/derain/derainer.cpp PROPERTIES
  COMPILE_DEFINITIONS PREMAMBA_SOURCE_DIR="${CMAKE_CURRENT_SOURCE_DIR}")
# Torch's config already defines USE_C10D_GLOO; the gloo headers sit in /usr/include (system).

# The command line (src/cli/app.hpp): `premamba`, linking no LibTorch, runs the commands that
# need no model and hands the others to `premamba-torch` (next to it, or ../libexec/premamba/).
set(CLI_DIR ${CMAKE_CURRENT_SOURCE_DIR}/src/cli)
add_library(premamba_cli_common STATIC ${CLI_DIR}/app.cpp ${CLI_DIR}/common.cpp
            ${CLI_DIR}/cmd_info.cpp ${CLI_DIR}/cmd_convert.cpp ${CLI_DIR}/cmd_render.cpp
            ${CLI_DIR}/cmd_filter.cpp ${CLI_DIR}/cmd_derain.cpp)
target_include_directories(premamba_cli_common PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(premamba_cli_common
  PUBLIC premamba_runtime fmt::fmt CLI11::CLI11 PRIVATE nlohmann_json::nlohmann_json)
add_executable(premamba_cli ${CLI_DIR}/main.cpp)
set_target_properties(premamba_cli PROPERTIES OUTPUT_NAME premamba)
target_link_libraries(premamba_cli PRIVATE premamba_cli_common)

file(GLOB PREMAMBA_TORCH_CLI_SOURCES CONFIGURE_DEPENDS ${CLI_DIR}/*.cpp)
list(REMOVE_ITEM PREMAMBA_TORCH_CLI_SOURCES ${CLI_DIR}/main.cpp ${CLI_DIR}/app.cpp
     ${CLI_DIR}/common.cpp ${CLI_DIR}/cmd_info.cpp ${CLI_DIR}/cmd_convert.cpp
     ${CLI_DIR}/cmd_render.cpp ${CLI_DIR}/cmd_filter.cpp ${CLI_DIR}/cmd_derain.cpp)
add_executable(premamba_torch_cli ${PREMAMBA_TORCH_CLI_SOURCES})
set_target_properties(premamba_torch_cli PROPERTIES OUTPUT_NAME premamba-torch)
target_link_libraries(premamba_torch_cli PRIVATE premamba_cli_common premamba)
# Building `premamba` builds what it hands over to.
add_dependencies(premamba_cli premamba_torch_cli)

if(PREMAMBA_BUILD_PYTHON)
  # Debian's python3 (where python3-numpy and python3-pybind11 live), not a pyenv / venv python
  # that may come first on PATH; -DPython3_EXECUTABLE=... picks another.
  if(NOT Python3_EXECUTABLE AND EXISTS /usr/bin/python3)
    set(Python3_EXECUTABLE /usr/bin/python3)
  endif()
  find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module)
  set(PYBIND11_FINDPYTHON ON)
  find_package(pybind11 CONFIG REQUIRED)
  add_subdirectory(python)
endif()
if(PREMAMBA_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(PREMAMBA_BUILD_BENCH)
  add_subdirectory(bench)
endif()
add_subdirectory(fuzz)

add_executable(premamba_make_sample tools/make_sample.cpp)
target_link_libraries(premamba_make_sample PRIVATE premamba)
