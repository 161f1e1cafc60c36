// Fuzz target for one binary reader (format chosen at compile time by PREMAMBA_FUZZ_FORMAT).
// Any input must either decode or throw one of our error types; crashes, hangs, sanitizer
// reports and other exceptions are bugs. Built two ways (fuzz/CMakeLists.txt):
//  * with clang and libFuzzer (scripts/fuzz.sh), coverage-guided;
//  * with the project's compiler and mutation_driver.cpp, run for a few seconds by ctest.
#include <cstddef>
#include <cstdint>
#include <stdexcept>

#include "premamba/error.hpp"
#include "premamba/io.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const premamba::Format format = premamba::parse_format(PREMAMBA_FUZZ_FORMAT);
  premamba::ReadOptions ro;
  ro.format = format;
  try {
    auto r = premamba::open_reader(premamba::memory_view_source("fuzz-input", data, size), ro);
    premamba::EventBuffer chunk;
    size_t total = 0;
    // Small chunks exercise the resumption paths of the streaming readers.
    while (r->read_chunk(chunk, 1000) && total < (size_t(1) << 24)) total += chunk.size();
  } catch (const premamba::FormatError&) {
  } catch (const premamba::IoError&) {
  } catch (const std::invalid_argument&) {
  }
  return 0;
}
