// Shared pieces of the format implementations (not public API).
#pragma once

#include <cstdint>
#include <cstdio>
#include <cstring>
#include <memory>
#include <string>
#include <vector>

#include "premamba/error.hpp"
#include "premamba/io.hpp"

namespace premamba::io {

/// The extension of a path's file name, lower case, without the dot ("" when none).
std::string extension(const std::string& path);

/// Output file written under a temporary name in the same directory and renamed over `path` by
/// commit(); the destructor removes the temporary if commit() was never reached. Path "-" is
/// standard output instead: every write() is flushed (a pipe downstream sees each chunk), a
/// reader gone away (EPIPE) throws BrokenPipe, and pwrite() is not possible.
class AtomicFile {
 public:
  explicit AtomicFile(std::string path);
  ~AtomicFile();
  AtomicFile(const AtomicFile&) = delete;
  AtomicFile& operator=(const AtomicFile&) = delete;
  void write(const void* data, size_t n);
  void write(const std::string& s) { write(s.data(), s.size()); }
  uint64_t tell() const { return written_; }
  /// Overwrites bytes already written (for sizes known only at the end).
  void pwrite(uint64_t offset, const void* data, size_t n);
  void commit();
  const std::string& path() const { return path_; }
  const std::string& temp_path() const { return temp_; }
  bool is_stream() const { return stream_; }

 private:
  [[noreturn]] void fail_write(int err) const;
  std::string path_, temp_;
  bool stream_ = false;
  std::FILE* f_ = nullptr;
  uint64_t written_ = 0;
};

/// Sequential, buffered view of a ByteSource; keeps the absolute offset for error messages.
class Cursor {
 public:
  explicit Cursor(const ByteSource& src, uint64_t start = 0, size_t block = size_t(1) << 22);
  /// Makes at least `n` bytes available (fewer only at end of source); returns how many are.
  size_t fill(size_t n);
  const uint8_t* data() const { return buf_.data() + pos_; }
  size_t available() const { return end_ - pos_; }
  void advance(size_t n) { pos_ += n; }
  uint64_t offset() const { return base_ + pos_; }  // absolute offset of data()
  bool at_end() const { return pos_ == end_ && base_ + end_ >= src_.size(); }
  /// Share of the source consumed; -1 for a stream (its size is not known before its end).
  double progress() const {
    if (src_.size() == ByteSource::kUnknownSize) return -1.0;
    return src_.size() ? double(offset()) / double(src_.size()) : 1.0;
  }
  const std::string& name() const { return src_.name(); }

 private:
  const ByteSource& src_;
  std::vector<uint8_t> buf_;
  size_t pos_ = 0, end_ = 0;  // valid bytes are buf_[pos_, end_)
  uint64_t base_;             // absolute offset of buf_[0]
};

template <typename T>
inline T load_le(const uint8_t* p) {
  T v;
  std::memcpy(&v, p,
              sizeof(T));  // x86-64 and aarch64 are little-endian; see static_assert in io.cpp
  return v;
}
template <typename T>
inline void append_le(std::vector<uint8_t>& out, T v) {
  const size_t n = out.size();
  out.resize(n + sizeof(T));
  std::memcpy(out.data() + n, &v, sizeof(T));
}

/// Prophesee-style text header: lines starting with "% " (RAW, DAT). Stops at "% end" (consumed)
/// or at the first byte that does not begin a '%' line.
struct PercentHeader {
  std::vector<std::pair<std::string, std::string>> fields;  // "% key value..." split at first space
  uint64_t end_offset = 0;                                  // first byte after the header
  const std::string* find(const std::string& key) const;
};
PercentHeader read_percent_header(const ByteSource& src);

/// Geometry checks shared by readers: throws FormatError at `offset` when (x, y) is outside.
[[noreturn]] void throw_outside_geometry(const std::string& file, uint64_t offset, unsigned x,
                                         unsigned y, const Geometry& g);

// Format factories (one per src/io/<format>.cpp).
std::unique_ptr<EventReader> make_evt2_reader(std::unique_ptr<ByteSource> src,
                                              const ReadOptions& o);
std::unique_ptr<EventReader> make_evt3_reader(std::unique_ptr<ByteSource> src,
                                              const ReadOptions& o);
std::unique_ptr<EventReader> make_dat_reader(std::unique_ptr<ByteSource> src, const ReadOptions& o);
std::unique_ptr<EventReader> make_npy_reader(std::unique_ptr<ByteSource> src, const ReadOptions& o);
std::unique_ptr<EventReader> make_npz_reader(std::unique_ptr<ByteSource> src, const ReadOptions& o);
std::unique_ptr<EventReader> make_text_reader(std::unique_ptr<ByteSource> src,
                                              const ReadOptions& o);
std::unique_ptr<EventReader> make_aedat4_reader(std::unique_ptr<ByteSource> src,
                                                const ReadOptions& o);
std::unique_ptr<EventReader> make_hdf5_reader(const std::string& path, const ReadOptions& o);

std::unique_ptr<EventWriter> make_evt2_writer(const std::string& path, const Geometry& g,
                                              const WriteOptions& o);
std::unique_ptr<EventWriter> make_evt3_writer(const std::string& path, const Geometry& g,
                                              const WriteOptions& o);
std::unique_ptr<EventWriter> make_dat_writer(const std::string& path, const Geometry& g,
                                             const WriteOptions& o);
std::unique_ptr<EventWriter> make_npy_writer(const std::string& path, const Geometry& g,
                                             const WriteOptions& o);
std::unique_ptr<EventWriter> make_npz_writer(const std::string& path, const Geometry& g,
                                             const WriteOptions& o);
std::unique_ptr<EventWriter> make_text_writer(const std::string& path, const Geometry& g,
                                              const WriteOptions& o);
std::unique_ptr<EventWriter> make_aedat4_writer(const std::string& path, const Geometry& g,
                                                const WriteOptions& o);
std::unique_ptr<EventWriter> make_hdf5_writer(const std::string& path, const Geometry& g,
                                              const WriteOptions& o);

/// A reader whose whole content is decoded up front (small formats: npz windows, npy, text).
class BufferedReader : public EventReader {
 public:
  BufferedReader(StreamInfo info, EventBuffer events);
  const StreamInfo& info() const override { return info_; }
  double progress() const override {
    return events_.empty() ? 1.0 : double(next_) / double(events_.size());
  }

 private:
  StreamInfo info_;
  EventBuffer events_;
  size_t next_ = 0;

  void decode(EventBuffer& out, size_t max_events) override;
};

/// The columns of an event stream spooled to anonymous temporary files next to the output
/// (O_TMPFILE, or unlinked at once: nothing is left behind, even after SIGKILL), for the formats
/// that can only be written once the count is known (.npy records, .npz members): memory stays at
/// one chunk, not the whole stream (issue 14, item 8). The label and probability columns start
/// with the first chunk that has them, the events before padded with unknown / 0 as
/// EventBuffer::append does. Throws IoError naming the output (a full disk, for one).
class ColumnSpool {
 public:
  enum Column { X, Y, T, P, Label, Prob, kColumns };
  static constexpr size_t kItemSize[kColumns] = {2, 2, 8, 1, 1, 4};  // bytes per event
  ColumnSpool(std::string output_path, bool keep_labels);
  ~ColumnSpool();
  ColumnSpool(const ColumnSpool&) = delete;
  ColumnSpool& operator=(const ColumnSpool&) = delete;
  void append(const EventBuffer& chunk);
  uint64_t size() const { return count_; }
  bool has(Column c) const { return fd_[c] >= 0; }
  /// Copies items [begin, begin + n) of column `c` into `dst` (n * kItemSize[c] bytes).
  void read(Column c, uint64_t begin, size_t n, void* dst) const;

 private:
  void put(Column c, uint64_t item, const void* data, size_t bytes);  // at item * item size
  void pad(Column c, uint64_t item, uint64_t n);  // n items of unknown / 0 from `item`
  std::string path_;
  bool keep_labels_;
  int fd_[kColumns] = {-1, -1, -1, -1, -1, -1};
  uint64_t count_ = 0;
};

}  // namespace premamba::io

namespace premamba::io {
/// For whole-array formats: throws FormatError naming the element when an event is outside
/// a known geometry; with no geometry known, sets it to the events' extent.
void settle_geometry(EventBuffer& ev, const std::string& file);
/// Reads a whole source into memory (small formats).
std::vector<uint8_t> slurp(const ByteSource& src);
}  // namespace premamba::io

namespace premamba::io {
/// Registers premamba's Blosc filter (id 32001, used by DSEC) with HDF5, in place of any plugin
/// HDF5 would load: a chunk comes from the file, and HDF5 copies as many bytes out of a
/// filter's output as the chunk should hold, so the filter must refuse a Blosc header whose
/// sizes disagree with the chunk (the reference hdf5-blosc plugin trusts the header, and a
/// corrupt file then reads past its buffer). True when registered; idempotent.   // hdf5_blosc.cpp
bool register_blosc_filter();
/// The decompressed size the Blosc filter requires of every chunk that the calling thread reads
/// while this object lives (the dataset's chunk dimension times its element size); without
/// one, the filter checks the chunk size the writer recorded in the filter's parameters.
class ExpectedBloscChunkBytes {
 public:
  explicit ExpectedBloscChunkBytes(size_t bytes);
  ~ExpectedBloscChunkBytes();
  ExpectedBloscChunkBytes(const ExpectedBloscChunkBytes&) = delete;
  ExpectedBloscChunkBytes& operator=(const ExpectedBloscChunkBytes&) = delete;

 private:
  size_t previous_;
};
EventBuffer parse_npz_events(const ByteSource& src);          // npz.cpp
std::vector<int8_t> parse_label_file(const ByteSource& src);  // npz.cpp: .npy or .npz
}  // namespace premamba::io
