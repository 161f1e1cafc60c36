// Fuzz target for one binary reader (format chosen at compile time by PREMAMBA_FUZZ_FORMAT).
// Any input must either decode or throw one of our error types; crashes, hangs, sanitizer
// reports and other exceptions are bugs. Built two ways (fuzz/CMakeLists.txt):
//  * with clang and libFuzzer (scripts/fuzz.sh), coverage-guided;
//  * with the project's compiler and mutation_driver.cpp, run for a few seconds by ctest.
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <stdexcept>
#include <string>

#include "premamba/error.hpp"
#include "premamba/io.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const premamba::Format format = premamba::parse_format(PREMAMBA_FUZZ_FORMAT);
  premamba::ReadOptions ro;
  ro.format = format;
  try {
    std::unique_ptr<premamba::EventReader> r;
    if (format == premamba::Format::Hdf5) {
      // The HDF5 library reads files by name: the input goes to a file of this process's own.
      static const struct InputFile {
        std::string path = (std::filesystem::exists("/dev/shm")
                                ? std::string("/dev/shm")
                                : std::filesystem::temp_directory_path().string()) +
                           "/premamba-fuzz-" + std::to_string(::getpid()) + ".h5";
        ~InputFile() { std::remove(path.c_str()); }
      } input;
      const std::string& path = input.path;
      std::FILE* f = std::fopen(path.c_str(), "wb");
      if (!f) return 0;
      const bool ok = std::fwrite(data, 1, size, f) == size;
      std::fclose(f);
      if (!ok) return 0;
      r = premamba::open_reader(path, ro);
    } else {
      r = premamba::open_reader(premamba::memory_view_source("fuzz-input", data, size), ro);
    }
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
