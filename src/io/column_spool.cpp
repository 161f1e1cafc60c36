// ColumnSpool: event columns in anonymous temporary files, for the .npy / .npz writers.
#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>

#include "io_internal.hpp"

namespace premamba::io {
namespace {

/// A read-write file without a name in the directory of `path` (same file system as the output,
/// so that /tmp's size does not bound what can be written).
int anonymous_file_near(const std::string& path) {
  std::string dir = std::filesystem::path(path).parent_path().string();
  if (dir.empty()) dir = ".";
#ifdef O_TMPFILE
  const int fd = ::open(dir.c_str(), O_TMPFILE | O_RDWR | O_CLOEXEC, 0600);
  if (fd >= 0) return fd;
#endif
  std::string name = dir + "/.premamba-spool-XXXXXX";
  const int fd2 = ::mkstemp(name.data());
  if (fd2 < 0)
    throw IoError(path + ": cannot create a temporary spool file in " + dir + ": " +
                  std::strerror(errno));
  ::unlink(name.c_str());
  return fd2;
}

}  // namespace

ColumnSpool::ColumnSpool(std::string output_path, bool keep_labels)
    : path_(std::move(output_path)), keep_labels_(keep_labels) {
  for (Column c : {X, Y, T, P}) fd_[c] = anonymous_file_near(path_);
}

ColumnSpool::~ColumnSpool() {
  for (int fd : fd_)
    if (fd >= 0) ::close(fd);
}

void ColumnSpool::put(Column c, uint64_t item, const void* data, size_t bytes) {
  const auto* p = static_cast<const uint8_t*>(data);
  uint64_t at = item * kItemSize[c];
  while (bytes) {
    const ssize_t w = ::pwrite(fd_[c], p, std::min<size_t>(bytes, size_t(1) << 30), off_t(at));
    if (w < 0 && errno == EINTR) continue;
    if (w <= 0) throw IoError(path_ + ": write failed (spool): " + std::strerror(errno));
    p += w, at += uint64_t(w), bytes -= size_t(w);
  }
}

void ColumnSpool::pad(Column c, uint64_t item, uint64_t n) {
  const uint8_t fill = c == Label ? uint8_t(kLabelUnknown) : 0;  // prob: 0.0f is all zero bytes
  std::vector<uint8_t> block(size_t(std::min<uint64_t>(n, uint64_t(1) << 20)) * kItemSize[c], fill);
  for (uint64_t done = 0; done < n;) {
    const uint64_t m = std::min<uint64_t>(n - done, block.size() / kItemSize[c]);
    put(c, item + done, block.data(), size_t(m) * kItemSize[c]);
    done += m;
  }
}

void ColumnSpool::append(const EventBuffer& ev) {
  const size_t n = ev.size();
  if (ev.y.size() != n || ev.t.size() != n || ev.p.size() != n ||
      (ev.has_labels() && ev.label.size() != n) || (ev.has_probability() && ev.prob.size() != n))
    throw std::invalid_argument(path_ + ": event columns of different sizes (x " +
                                std::to_string(n) + ", y " + std::to_string(ev.y.size()) + ", t " +
                                std::to_string(ev.t.size()) + ", p " + std::to_string(ev.p.size()) +
                                ", label " + std::to_string(ev.label.size()) + ", prob " +
                                std::to_string(ev.prob.size()) + ")");
  if (n == 0) return;
  // Every column is written at the end of the stream, in step.
  put(X, count_, ev.x.data(), n * 2);
  put(Y, count_, ev.y.data(), n * 2);
  put(T, count_, ev.t.data(), n * 8);
  put(P, count_, ev.p.data(), n);
  const auto optional = [&](Column c, bool present, const void* data) {
    if (present && !has(c)) {  // first chunk with the column: pad the events before
      fd_[c] = anonymous_file_near(path_);
      pad(c, 0, count_);
    }
    if (!has(c)) return;
    if (present)
      put(c, count_, data, n * kItemSize[c]);
    else
      pad(c, count_, n);
  };
  optional(Label, keep_labels_ && ev.has_labels(), ev.label.data());
  optional(Prob, ev.has_probability(), ev.prob.data());
  count_ += n;
}

void ColumnSpool::read(Column c, uint64_t begin, size_t n, void* dst) const {
  if (!has(c) || begin + n > count_)
    throw std::out_of_range("ColumnSpool::read: column " + std::to_string(int(c)) + " items [" +
                            std::to_string(begin) + ", " + std::to_string(begin + n) + ") of " +
                            std::to_string(count_));
  auto* p = static_cast<uint8_t*>(dst);
  size_t bytes = n * kItemSize[c];
  uint64_t at = begin * kItemSize[c];
  while (bytes) {
    const ssize_t r = ::pread(fd_[c], p, std::min<size_t>(bytes, size_t(1) << 30), off_t(at));
    if (r < 0 && errno == EINTR) continue;
    if (r <= 0) throw IoError(path_ + ": read failed (spool): " + std::strerror(errno));
    p += r, at += uint64_t(r), bytes -= size_t(r);
  }
}

}  // namespace premamba::io
