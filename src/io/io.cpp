// The shared plumbing of the formats (io_internal.hpp): byte sources, the chunk contract of
// EventReader::read_chunk, atomic output files, cursors, the % header, buffered readers and
// collecting writers. The format registry is in formats.cpp.
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#include <cassert>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <stdexcept>

#include "io_internal.hpp"
#include "premamba/atomic_file.hpp"

namespace premamba {

static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__,
              "the format code reads little-endian words with memcpy");

namespace {

class FileSource final : public ByteSource {
 public:
  explicit FileSource(std::string path) : path_(std::move(path)) {
    fd_ = ::open(path_.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd_ < 0) throw IoError(path_ + ": cannot open: " + std::strerror(errno));
    struct stat st {};
    if (::fstat(fd_, &st) != 0 || S_ISDIR(st.st_mode)) {
      ::close(fd_);
      throw IoError(path_ + ": not a regular file");
    }
    size_ = uint64_t(st.st_size);
  }
  ~FileSource() override { ::close(fd_); }
  const std::string& name() const override { return path_; }
  uint64_t size() const override { return size_; }
  size_t read_at(uint64_t offset, void* dst, size_t n) const override {
    size_t done = 0;
    while (done < n) {
      const ssize_t r =
          ::pread(fd_, static_cast<char*>(dst) + done, n - done, off_t(offset + done));
      if (r < 0) {
        if (errno == EINTR) continue;
        throw IoError(path_ + ": read failed at byte " + std::to_string(offset + done) + ": " +
                      std::strerror(errno));
      }
      if (r == 0) break;
      done += size_t(r);
    }
    return done;
  }

 private:
  std::string path_;
  int fd_ = -1;
  uint64_t size_ = 0;
};

class MemorySource final : public ByteSource {
 public:
  MemorySource(std::string name, std::vector<uint8_t> bytes)
      : name_(std::move(name)),
        bytes_(std::move(bytes)),
        data_(bytes_.data()),
        size_(bytes_.size()) {}
  MemorySource(std::string name, const uint8_t* data, size_t size)
      : name_(std::move(name)), data_(data), size_(size) {}
  const std::string& name() const override { return name_; }
  uint64_t size() const override { return size_; }
  size_t read_at(uint64_t offset, void* dst, size_t n) const override {
    if (offset >= size_) return 0;
    const size_t k = size_t(std::min<uint64_t>(n, size_ - offset));
    if (k) std::memcpy(dst, data_ + offset, k);  // dst may be null when k is 0 (an empty vector)
    return k;
  }

 private:
  std::string name_;
  std::vector<uint8_t> bytes_;  // owned bytes, or empty for a view
  const uint8_t* data_;
  size_t size_;
};

/// A pipe or standard input: read forward, the bytes from kStreamKeepBack behind the furthest
/// read on kept (a header is read twice: once to tell the format, once by its reader).
class StreamSource final : public ByteSource {
 public:
  StreamSource(int fd, std::string name) : fd_(fd), name_(std::move(name)) {}
  const std::string& name() const override { return name_; }
  uint64_t size() const override { return eof_ ? base_ + buf_.size() : kUnknownSize; }
  bool is_stream() const override { return true; }
  size_t read_at(uint64_t offset, void* dst, size_t n) const override {
    return read_some(offset, dst, n, n);
  }
  size_t read_some(uint64_t offset, void* dst, size_t min, size_t max) const override {
    if (offset < base_)
      throw IoError(name_ + ": cannot go back to byte " + std::to_string(offset) +
                    " of a stream (it keeps the last " + std::to_string(kStreamKeepBack) +
                    " bytes, from byte " + std::to_string(base_) + ")");
    min = std::min(min, max);
    // A read ahead of what has arrived (a packet skipped) drops what it passes as it goes:
    // the buffer stays within kStreamKeepBack plus a pull of the furthest read.
    furthest_ = std::max(furthest_, offset);
    while (!eof_ && base_ + buf_.size() < offset + min) {
      pull();
      forget_old_bytes();
    }
    const uint64_t have = base_ + buf_.size();
    if (offset >= have) return 0;
    const size_t k = size_t(std::min<uint64_t>(max, have - offset));
    if (k) std::memcpy(dst, buf_.data() + (offset - base_), k);
    furthest_ = std::max(furthest_, offset + k);
    forget_old_bytes();
    return k;
  }

 private:
  static constexpr size_t kPull = size_t(256) << 10;  // per read(2); a pipe holds 64 KiB
  void pull() const {
    const size_t old = buf_.size();
    buf_.resize(old + kPull);
    ssize_t r;
    do r = ::read(fd_, buf_.data() + old, kPull);
    while (r < 0 && errno == EINTR);
    if (r < 0) {
      const int e = errno;
      buf_.resize(old);
      throw IoError(name_ + ": read failed at byte " + std::to_string(base_ + old) + ": " +
                    std::strerror(e));
    }
    buf_.resize(old + size_t(r));
    if (r == 0) eof_ = true;
  }
  void forget_old_bytes() const {
    if (furthest_ <= kStreamKeepBack) return;
    const uint64_t keep_from = furthest_ - kStreamKeepBack;
    if (keep_from <= base_) return;
    const size_t cut = size_t(std::min<uint64_t>(keep_from - base_, buf_.size()));
    if (cut < buf_.size() / 2) return;  // moves amortised: each byte at most about twice
    buf_.erase(buf_.begin(), buf_.begin() + std::ptrdiff_t(cut));
    base_ += cut;
  }
  int fd_;
  std::string name_;
  mutable std::vector<uint8_t> buf_;  // bytes [base_, base_ + size)
  mutable uint64_t base_ = 0, furthest_ = 0;
  mutable bool eof_ = false;
};

}  // namespace

void ByteSource::read_exact(uint64_t offset, void* dst, size_t n, const char* what) const {
  const size_t got = read_at(offset, dst, n);
  if (got == n) return;
  if (is_stream())
    throw FormatError(name(), at_byte(offset),
                      std::string("truncated stream: expected ") + std::to_string(n) +
                          " bytes of " + what + ", the stream ends at byte " +
                          std::to_string(offset + got));
  throw FormatError(name(), at_byte(offset),
                    std::string("truncated file: expected ") + std::to_string(n) + " bytes of " +
                        what + ", file has " + std::to_string(size()) + " bytes");
}

std::unique_ptr<ByteSource> open_stream_source(int fd, std::string name) {
  return std::make_unique<StreamSource>(fd, std::move(name));
}

std::unique_ptr<ByteSource> open_file_source(const std::string& path) {
  return std::make_unique<FileSource>(path);
}
std::unique_ptr<ByteSource> memory_source(std::string name, std::vector<uint8_t> bytes) {
  return std::make_unique<MemorySource>(std::move(name), std::move(bytes));
}
std::unique_ptr<ByteSource> memory_view_source(std::string name, const uint8_t* data, size_t size) {
  return std::make_unique<MemorySource>(std::move(name), data, size);
}

bool EventReader::read_chunk(EventBuffer& out, size_t max_events) {
  out.clear();
  out.geometry = info().geometry;
  max_events = std::max<size_t>(max_events, 1);
  decode(out, max_events);
  assert(out.size() <= max_events);
  out.geometry = info().geometry;  // a decoder may have replaced `out` whole
  return !out.empty();
}

namespace io {

AtomicFile::AtomicFile(std::string path) : path_(std::move(path)) {
  if (is_standard_stream(path_)) {
    stream_ = true;
    path_ = "standard output";
    const int fd = ::dup(STDOUT_FILENO);
    f_ = fd >= 0 ? ::fdopen(fd, "wb") : nullptr;
    if (!f_) {
      const int e = errno;
      if (fd >= 0) ::close(fd);
      throw IoError("standard output: cannot write: " + std::string(std::strerror(e)));
    }
    return;
  }
  temp_ = temporary_path_for(path_);
  f_ = std::fopen(temp_.c_str(), "wb");
  if (!f_) {
    const int e = errno;
    discard_temporary(temp_);
    throw IoError(path_ + ": cannot create output file: " + std::strerror(e));
  }
}

AtomicFile::~AtomicFile() {
  if (f_) {
    std::fclose(f_);
    if (!stream_) discard_temporary(temp_);
  }
}

void AtomicFile::fail_write(int err) const {
  if (stream_ && err == EPIPE)
    throw BrokenPipe(path_ + ": the reader closed the pipe after " + std::to_string(written_) +
                     " bytes");
  throw IoError(path_ + ": write failed: " + std::strerror(err));
}

void AtomicFile::write(const void* data, size_t n) {
  if (n && std::fwrite(data, 1, n, f_) != n) fail_write(errno);
  if (stream_ && std::fflush(f_) != 0) fail_write(errno);
  written_ += n;
}

void AtomicFile::pwrite(uint64_t offset, const void* data, size_t n) {
  if (stream_)
    throw std::logic_error(path_ + ": a stream cannot be patched at byte " +
                           std::to_string(offset));
  if (std::fflush(f_) != 0 || ::pwrite(::fileno(f_), data, n, off_t(offset)) != ssize_t(n))
    throw IoError(path_ + ": write failed: " + std::strerror(errno));
}

void AtomicFile::commit() {
  std::FILE* f = f_;
  f_ = nullptr;
  if (stream_) {
    const int flushed = std::fflush(f);
    const int e = errno;
    std::fclose(f);
    if (flushed != 0) fail_write(e);
    return;
  }
  if (std::fflush(f) != 0 || std::fclose(f) != 0) {
    discard_temporary(temp_);
    throw IoError(path_ + ": write failed: " + std::strerror(errno));
  }
  move_into_place(temp_, path_);
}

Cursor::Cursor(const ByteSource& src, uint64_t start, size_t block)
    : src_(src),
      // No larger than what is left of the source: small inputs (fuzzing, tiny files) stay cheap.
      buf_(size_t(std::min<uint64_t>(
          block, std::max<uint64_t>(src.size() > start ? src.size() - start : 0, 64)))),
      base_(start) {}

size_t Cursor::fill(size_t n) {
  if (available() >= n) return available();
  // Move the unread tail to the front, then read behind it.
  const size_t keep = available();
  if (keep && pos_) std::memmove(buf_.data(), buf_.data() + pos_, keep);
  base_ += pos_;
  pos_ = 0;
  end_ = keep;
  if (buf_.size() < n) buf_.resize(n);
  while (end_ < buf_.size()) {
    // A stream gives what it has once n bytes are there: a live decoder does not wait for a
    // whole block.
    const size_t r = src_.read_some(base_ + end_, buf_.data() + end_, n > end_ ? n - end_ : 1,
                                    buf_.size() - end_);
    if (r == 0) break;
    end_ += r;
    if (end_ >= n) break;
  }
  return available();
}

const std::string* PercentHeader::find(const std::string& key) const {
  for (const auto& kv : fields)
    if (kv.first == key) return &kv.second;
  return nullptr;
}

PercentHeader read_percent_header(const ByteSource& src) {
  // A header is short "% key value" lines; 1 MiB bounds the whole of it (the longest real ones
  // are a few KiB), so that a stray '%' file cannot make the reader scan gigabytes. Read in
  // pieces, so that a live stream is not waited on for more than its header.
  constexpr size_t kMaxHeader = 1 << 20;
  PercentHeader h;
  std::string head;
  bool at_end = false;
  const auto read_more = [&] {
    const size_t old = head.size();
    if (at_end || old >= kMaxHeader) return false;
    head.resize(std::min(kMaxHeader, old + (size_t(64) << 10)));
    const size_t got = src.read_some(old, head.data() + old, 1, head.size() - old);
    head.resize(old + got);
    at_end = got == 0;
    return got > 0;
  };
  size_t off = 0;
  while (true) {
    if (off == head.size() && !read_more()) break;
    if (head[off] != '%') break;
    size_t eol = head.find('\n', off);
    while (eol == std::string::npos && read_more()) eol = head.find('\n', off);
    // (A line that the end of the input cuts is its last: read it.)
    if (eol == std::string::npos && !at_end)
      throw FormatError(src.name(), at_byte(off),
                        "header line without an end of line within the first " +
                            std::to_string(kMaxHeader) +
                            " bytes (expected '% key value' lines ending in '\\n')");
    std::string line = head.substr(off, (eol == std::string::npos ? head.size() : eol) - off);
    off = eol == std::string::npos ? head.size() : eol + 1;  // past '\n'
    if (!line.empty() && line.back() == '\r') line.pop_back();
    std::string body = line.substr(1);
    if (!body.empty() && body[0] == ' ') body.erase(0, 1);
    if (body == "end") break;
    const auto sp = body.find(' ');
    if (sp == std::string::npos)
      h.fields.emplace_back(body, "");
    else
      h.fields.emplace_back(body.substr(0, sp), body.substr(sp + 1));
    char next;
    if (off == kMaxHeader && src.read_some(off, &next, 1, 1) == 1)
      throw FormatError(src.name(), at_byte(off),
                        "header longer than " + std::to_string(kMaxHeader) +
                            " bytes (expected a few '% key value' lines)");
  }
  h.end_offset = off;
  return h;
}

void throw_outside_geometry(const std::string& file, uint64_t offset, unsigned x, unsigned y,
                            const Geometry& g) {
  throw FormatError(file, at_byte(offset),
                    "event at (x, y) = (" + std::to_string(x) + ", " + std::to_string(y) +
                        ") outside the " + std::to_string(g.width) + "x" +
                        std::to_string(g.height) +
                        " geometry of the header (expected x < width, y < height; override with "
                        "--geometry WxH)");
}

BufferedReader::BufferedReader(StreamInfo info, EventBuffer events)
    : info_(std::move(info)), events_(std::move(events)) {
  if (!info_.geometry.known()) info_.geometry = events_.geometry;
  events_.geometry = info_.geometry;
  info_.has_labels = events_.has_labels();
}

void BufferedReader::decode(EventBuffer& out, size_t max_events) {
  if (next_ >= events_.size()) return;
  const size_t end = std::min(events_.size(), next_ + max_events);
  out.append(events_, next_, end);
  next_ = end;
}

}  // namespace io
}  // namespace premamba

namespace premamba::io {

void settle_geometry(EventBuffer& ev, const std::string& file) {
  if (!ev.geometry.known()) {
    ev.geometry = ev.geometry_or_extent();
    return;
  }
  const Geometry g = ev.geometry;
  for (size_t i = 0; i < ev.size(); ++i)
    if (ev.x[i] >= g.width || ev.y[i] >= g.height)
      throw FormatError(file, "event " + std::to_string(i),
                        "(x, y) = (" + std::to_string(ev.x[i]) + ", " + std::to_string(ev.y[i]) +
                            ") outside the " + std::to_string(g.width) + "x" +
                            std::to_string(g.height) + " geometry (override with --geometry WxH)");
}

std::vector<uint8_t> slurp(const ByteSource& src) {
  std::vector<uint8_t> b(src.size());
  src.read_exact(0, b.data(), b.size(), "file content");
  return b;
}

}  // namespace premamba::io
