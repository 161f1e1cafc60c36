// Format registry, byte sources, atomic output files and the shared reader/writer plumbing.
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <random>
#include <stdexcept>

#include "io_internal.hpp"

namespace premamba {

static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__,
              "the format code reads little-endian words with memcpy");

namespace {

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

std::string extension(const std::string& path) {
  const auto slash = path.find_last_of('/');
  const auto dot = path.find_last_of('.');
  if (dot == std::string::npos || (slash != std::string::npos && dot < slash)) return "";
  return lower(path.substr(dot + 1));
}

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
    std::memcpy(dst, data_ + offset, k);
    return k;
  }

 private:
  std::string name_;
  std::vector<uint8_t> bytes_;  // owned bytes, or empty for a view
  const uint8_t* data_;
  size_t size_;
};

}  // namespace

void ByteSource::read_exact(uint64_t offset, void* dst, size_t n, const char* what) const {
  if (read_at(offset, dst, n) != n)
    throw FormatError(name(), at_byte(offset),
                      std::string("truncated file: expected ") + std::to_string(n) + " bytes of " +
                          what + ", file has " + std::to_string(size()) + " bytes");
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

std::string format_name(Format f) {
  switch (f) {
    case Format::Auto: return "auto";
    case Format::Npz: return "npz";
    case Format::Npy: return "npy";
    case Format::Text: return "text";
    case Format::Evt2: return "evt2";
    case Format::Evt3: return "evt3";
    case Format::Dat: return "dat";
    case Format::Aedat4: return "aedat4";
    case Format::Hdf5: return "hdf5";
  }
  return "?";
}

Format parse_format(const std::string& name) {
  const std::string n = lower(name);
  if (n == "auto") return Format::Auto;
  if (n == "npz") return Format::Npz;
  if (n == "npy") return Format::Npy;
  if (n == "text" || n == "txt" || n == "csv") return Format::Text;
  if (n == "evt2" || n == "evt2.0" || n == "raw-evt2") return Format::Evt2;
  if (n == "evt3" || n == "evt3.0" || n == "raw-evt3" || n == "raw") return Format::Evt3;
  if (n == "dat") return Format::Dat;
  if (n == "aedat4" || n == "aedat") return Format::Aedat4;
  if (n == "hdf5" || n == "h5") return Format::Hdf5;
  throw std::invalid_argument("unknown format '" + name +
                              "' (expected npz, npy, text, evt2, evt3, dat, aedat4 or hdf5)");
}

Format format_from_extension(const std::string& path) {
  const std::string e = extension(path);
  if (e == "npz") return Format::Npz;
  if (e == "npy") return Format::Npy;
  if (e == "txt" || e == "csv" || e == "text") return Format::Text;
  if (e == "raw") return Format::Evt3;  // Prophesee's current default; reading sniffs the header
  if (e == "dat") return Format::Dat;
  if (e == "aedat4" || e == "aedat") return Format::Aedat4;
  if (e == "h5" || e == "hdf5") return Format::Hdf5;
  return Format::Auto;
}

Format detect_format(const std::string& path) {
  Format f = format_from_extension(path);
  auto src = open_file_source(path);
  uint8_t head[16] = {};
  const size_t n = src->read_at(0, head, sizeof head);
  auto starts = [&](const char* magic) {
    const size_t m = std::strlen(magic);
    return n >= m && std::memcmp(head, magic, m) == 0;
  };
  if (starts("\x93NUMPY")) return Format::Npy;
  if (starts("PK\x03\x04") || starts("PK\x05\x06")) return Format::Npz;
  if (starts("#!AER-DAT4")) return Format::Aedat4;
  if (starts("\x89HDF\r\n\x1a\n")) return Format::Hdf5;
  if (f == Format::Evt3 || (f == Format::Auto && starts("% "))) {
    // RAW and DAT both start with "% " lines: the header says which.
    const auto h = io::read_percent_header(*src);
    if (const std::string* evt = h.find("evt")) return *evt == "2.0" ? Format::Evt2 : Format::Evt3;
    if (const std::string* fmt = h.find("format")) {
      if (fmt->rfind("EVT2", 0) == 0) return Format::Evt2;
      if (fmt->rfind("EVT3", 0) == 0) return Format::Evt3;
    }
    if (f == Format::Auto && h.find("Version")) return Format::Dat;
  }
  if (f == Format::Auto)
    throw FormatError(path, "",
                      "cannot tell the event format from the extension or the first bytes"
                      " (use --format)");
  return f;
}

bool format_can_write(Format f) {
  return f != Format::Auto;
}

TimeUnit parse_time_unit(const std::string& s) {
  const std::string u = lower(s);
  if (u == "auto") return TimeUnit::Auto;
  if (u == "s") return TimeUnit::Seconds;
  if (u == "ms") return TimeUnit::Milliseconds;
  if (u == "us") return TimeUnit::Microseconds;
  if (u == "ns") return TimeUnit::Nanoseconds;
  throw std::invalid_argument("unknown time unit '" + s + "' (expected auto, s, ms, us or ns)");
}

Evt3TimeRule parse_evt3_time_rule(const std::string& s) {
  const std::string r = lower(s);
  if (r == "openeb" || r == "prophesee") return Evt3TimeRule::OpenEB;
  if (r == "expelliarmus") return Evt3TimeRule::Expelliarmus;
  throw std::invalid_argument("unknown EVT3 time rule '" + s +
                              "' (expected openeb or expelliarmus)");
}

std::unique_ptr<EventReader> open_reader(std::unique_ptr<ByteSource> src, const ReadOptions& o) {
  switch (o.format) {
    case Format::Npz: return io::make_npz_reader(std::move(src), o);
    case Format::Npy: return io::make_npy_reader(std::move(src), o);
    case Format::Text: return io::make_text_reader(std::move(src), o);
    case Format::Evt2: return io::make_evt2_reader(std::move(src), o);
    case Format::Evt3: return io::make_evt3_reader(std::move(src), o);
    case Format::Dat: return io::make_dat_reader(std::move(src), o);
    case Format::Aedat4: return io::make_aedat4_reader(std::move(src), o);
    case Format::Hdf5:
    case Format::Auto: break;
  }
  throw std::invalid_argument("open_reader(ByteSource): format " + format_name(o.format) +
                              " needs a file path");
}

std::unique_ptr<EventReader> open_reader(const std::string& path, const ReadOptions& opt) {
  ReadOptions o = opt;
  if (o.format == Format::Auto) o.format = detect_format(path);
  if (o.format == Format::Hdf5) return io::make_hdf5_reader(path, o);
  return open_reader(open_file_source(path), o);
}

EventBuffer read_events(const std::string& path, const ReadOptions& opt) {
  auto reader = open_reader(path, opt);
  EventBuffer all, chunk;
  reader->read_chunk(all, opt.chunk_events);
  // Fresh memory is expensive here (page faults dominate a whole-file read), so size the result
  // once from the share of the input the first chunk consumed, then decode into one reused chunk.
  const double done = reader->progress();
  if (done > 0 && done < 1) {
    const size_t estimate = size_t(double(all.size()) / done * 1.02) + 16;
    all.reserve(estimate);
    if (all.has_labels()) all.label.reserve(estimate);
    if (all.has_probability()) all.prob.reserve(estimate);
  }
  while (reader->read_chunk(chunk, opt.chunk_events)) all.append(chunk);
  all.geometry = reader->info().geometry;
  if (!all.geometry.known()) all.geometry = all.geometry_or_extent();  // formats without geometry
  return all;
}

std::unique_ptr<EventWriter> open_writer(const std::string& path, const Geometry& g,
                                         const WriteOptions& opt) {
  Format f = opt.format == Format::Auto ? format_from_extension(path) : opt.format;
  switch (f) {
    case Format::Npz: return io::make_npz_writer(path, g, opt);
    case Format::Npy: return io::make_npy_writer(path, g, opt);
    case Format::Text: return io::make_text_writer(path, g, opt);
    case Format::Evt2: return io::make_evt2_writer(path, g, opt);
    case Format::Evt3: return io::make_evt3_writer(path, g, opt);
    case Format::Dat: return io::make_dat_writer(path, g, opt);
    case Format::Aedat4: return io::make_aedat4_writer(path, g, opt);
    case Format::Hdf5: return io::make_hdf5_writer(path, g, opt);
    case Format::Auto: break;
  }
  throw std::invalid_argument(path +
                              ": cannot tell the output format from the extension "
                              "(use .npz .npy .txt .csv .raw .dat .aedat4 .h5 or --format)");
}

void write_events(const std::string& path, const EventBuffer& events, const WriteOptions& opt) {
  auto w = open_writer(path, events.geometry_or_extent(), opt);
  w->write(events);
  w->close();
}

namespace io {

AtomicFile::AtomicFile(std::string path) : path_(std::move(path)) {
  // Unique name in the target directory so that rename() is atomic (same file system).
  std::random_device rd;
  temp_ = path_ + ".tmp-" + std::to_string(::getpid()) + "-" + std::to_string(rd() & 0xffffff);
  f_ = std::fopen(temp_.c_str(), "wb");
  if (!f_) throw IoError(path_ + ": cannot create output file: " + std::strerror(errno));
}

AtomicFile::~AtomicFile() {
  if (f_) {
    std::fclose(f_);
    std::remove(temp_.c_str());
  }
}

void AtomicFile::write(const void* data, size_t n) {
  if (n && std::fwrite(data, 1, n, f_) != n)
    throw IoError(path_ + ": write failed: " + std::strerror(errno));
  written_ += n;
}

void AtomicFile::pwrite(uint64_t offset, const void* data, size_t n) {
  if (std::fflush(f_) != 0 || ::pwrite(::fileno(f_), data, n, off_t(offset)) != ssize_t(n))
    throw IoError(path_ + ": write failed: " + std::strerror(errno));
}

void AtomicFile::commit() {
  std::FILE* f = f_;
  f_ = nullptr;
  if (std::fflush(f) != 0 || std::fclose(f) != 0) {
    std::remove(temp_.c_str());
    throw IoError(path_ + ": write failed: " + std::strerror(errno));
  }
  if (std::rename(temp_.c_str(), path_.c_str()) != 0) {
    const int e = errno;
    std::remove(temp_.c_str());
    throw IoError(path_ + ": cannot move the finished output into place: " + std::strerror(e));
  }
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
    const size_t r = src_.read_at(base_ + end_, buf_.data() + end_, buf_.size() - end_);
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
  PercentHeader h;
  uint64_t off = 0;
  std::string line;
  char c;
  constexpr uint64_t kMaxHeader = 1 << 20;
  while (off < src.size() && off < kMaxHeader) {
    if (src.read_at(off, &c, 1) != 1 || c != '%') break;
    line.clear();
    uint64_t p = off;
    while (p < src.size() && src.read_at(p, &c, 1) == 1 && c != '\n') {
      line.push_back(c);
      ++p;
    }
    off = p + 1;  // past '\n'
    if (!line.empty() && line.back() == '\r') line.pop_back();
    std::string body = line.substr(1);
    if (!body.empty() && body[0] == ' ') body.erase(0, 1);
    if (body == "end") break;
    const auto sp = body.find(' ');
    if (sp == std::string::npos)
      h.fields.emplace_back(body, "");
    else
      h.fields.emplace_back(body.substr(0, sp), body.substr(sp + 1));
  }
  h.end_offset = std::min<uint64_t>(off, src.size());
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

bool BufferedReader::read_chunk(EventBuffer& out, size_t max_events) {
  out.clear();
  out.geometry = info_.geometry;
  if (next_ >= events_.size()) return false;
  const size_t end = std::min(events_.size(), next_ + std::max<size_t>(1, max_events));
  out.append(events_, next_, end);
  next_ = end;
  return true;
}

void CollectingWriter::close() {
  if (closed_) return;
  closed_ = true;
  write_all(events_);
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
