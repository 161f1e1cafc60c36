// Temporary-and-rename output (atomic_file.hpp).
#include "premamba/atomic_file.hpp"

#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <random>

#include "premamba/error.hpp"

namespace premamba {

std::string temporary_path_for(const std::string& path) {
  std::random_device rd;
  return path + ".tmp-" + std::to_string(::getpid()) + "-" + std::to_string(rd() & 0xffffff);
}

void move_into_place(const std::string& temp, const std::string& path) {
  if (std::rename(temp.c_str(), path.c_str()) != 0) {
    const int e = errno;
    std::remove(temp.c_str());
    throw IoError(path + ": cannot move the finished output into place: " + std::strerror(e));
  }
}

void write_file_atomically(const std::string& path, const std::string& content) {
  const std::string temp = temporary_path_for(path);
  std::FILE* f = std::fopen(temp.c_str(), "wb");
  if (!f) throw IoError(path + ": cannot create output file: " + std::strerror(errno));
  const bool written = std::fwrite(content.data(), 1, content.size(), f) == content.size();
  const int e = errno;
  if (std::fclose(f) != 0 || !written) {
    std::remove(temp.c_str());
    throw IoError(path + ": write failed: " + std::strerror(written ? errno : e));
  }
  move_into_place(temp, path);
}

}  // namespace premamba
