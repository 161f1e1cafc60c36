// Event file formats behind one streaming interface. A reader yields chunks of events so that a
// file larger than memory can be processed; `read_events` is the whole-file convenience call.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "premamba/events.hpp"

namespace premamba {

enum class Format {
  Auto,    // by extension, then by magic
  Npz,     // EventRain-27K window: zip of x.npy, y.npy, t.npy, p.npy (+ label.npy)
  Npy,     // structured array with fields t, x, y, p (+ label) as tonic / expelliarmus write
  Text,    // "t x y p [label]" per line (CSV or whitespace)
  Evt2,    // Prophesee RAW EVT 2.0
  Evt3,    // Prophesee RAW EVT 3.0
  Dat,     // Prophesee .dat CD events (version 2)
  Aedat4,  // iniVation AEDAT 4.0
  Hdf5,    // DSEC layout: events/{x,y,t,p}, t_offset, ms_to_idx
};

std::string format_name(Format f);  // "npz", "evt3", ...
/// Parses a --format value ("evt2", "raw-evt3", "csv", "h5" ...); throws std::invalid_argument.
Format parse_format(const std::string& name);
/// Format from the file extension only (.raw is Evt3 for writing, sniffed for reading).
Format format_from_extension(const std::string& path);
/// Format of an existing file: extension, refined by the file's first bytes (RAW: `% evt` header).
Format detect_format(const std::string& path);
bool format_can_write(Format f);
/// Whether files of format f keep a label column (npz, npy, text, HDF5; not RAW, DAT, AEDAT 4).
bool format_stores_labels(Format f);

/// Unit of the time column of text files.
enum class TimeUnit { Auto, Seconds, Milliseconds, Microseconds, Nanoseconds };
TimeUnit parse_time_unit(const std::string& s);  // "auto", "s", "ms", "us", "ns"

/// How EVT 3.0 TIME_HIGH / TIME_LOW words make timestamps.
enum class Evt3TimeRule {
  /// Prophesee's definition (OpenEB's decoder): t = loops << 24 | high << 12 | low; a 24-bit loop
  /// is counted when TIME_HIGH falls by at least half its range; words before the first
  /// TIME_HIGH are dropped.
  OpenEB,
  /// expelliarmus' decoder: a loop is counted whenever TIME_HIGH decreases, and every decrease
  /// of TIME_LOW adds 4096 us on top (so each TIME_HIGH step is counted twice). Reproduces the
  /// files that tool wrote (e.g. ../shared/data/real/evt3_*.npy) bit for bit.
  Expelliarmus,
};
Evt3TimeRule parse_evt3_time_rule(const std::string& s);  // "openeb" | "expelliarmus"

struct ReadOptions {
  Format format = Format::Auto;
  /// Overrides (or supplies) the geometry a file does not carry; events must fit it.
  Geometry geometry;
  TimeUnit text_time_unit = TimeUnit::Auto;
  Evt3TimeRule evt3_time_rule = Evt3TimeRule::OpenEB;
  /// Events per chunk requested from read_chunk by the convenience calls.
  size_t chunk_events = size_t(1) << 20;
};

/// What a reader knows about the stream before decoding events.
struct StreamInfo {
  std::string path;
  Format format = Format::Auto;
  Geometry geometry;  // unknown (0x0) if the file does not say and no override was given
  std::map<std::string, std::string> metadata;  // header fields (RAW `% key value`, AEDAT attrs)
  bool has_labels = false;
};

/// Random-access bytes: a file (pread) or memory (tests, fuzzing); or a stream (a pipe,
/// standard input), which reads forward only and keeps the last kStreamKeepBack bytes.
class ByteSource {
 public:
  /// size() of a stream whose end has not been reached yet.
  static constexpr uint64_t kUnknownSize = ~uint64_t(0);
  /// How far behind the furthest byte read a stream can still be read again (a header read
  /// twice, a format sniffed before it is decoded).
  static constexpr uint64_t kStreamKeepBack = uint64_t(4) << 20;
  virtual ~ByteSource() = default;
  virtual const std::string& name() const = 0;
  /// Bytes in the source; a stream's is kUnknownSize until its end has been read.
  virtual uint64_t size() const = 0;
  /// Reads up to n bytes at offset; returns the number read (short only at the end). A stream
  /// waits for them; bytes more than kStreamKeepBack behind its furthest read may be gone,
  /// and reading them throws IoError.
  virtual size_t read_at(uint64_t offset, void* dst, size_t n) const = 0;
  /// Reads at least `min` bytes (fewer only at the end) and at most `max` at offset, without
  /// waiting for more than `min` where the source is a stream: what a live decoder needs. A
  /// file or memory reads `max`.
  virtual size_t read_some(uint64_t offset, void* dst, size_t min, size_t max) const {
    (void)min;
    return read_at(offset, dst, max);
  }
  /// Whether this is a forward-only stream (no size, no seeking back).
  virtual bool is_stream() const { return false; }
  /// Reads exactly n bytes or throws FormatError("truncated ...") naming `what`.
  void read_exact(uint64_t offset, void* dst, size_t n, const char* what) const;
};
std::unique_ptr<ByteSource> open_file_source(const std::string& path);
/// The stream on file descriptor `fd` (not closed), named `name` in errors.
std::unique_ptr<ByteSource> open_stream_source(int fd, std::string name);
/// Whether `path` names standard input / output ("-", as OpenEB's and dv-processing's tools and
/// the Unix convention spell it).
inline bool is_standard_stream(const std::string& path) {
  return path == "-";
}
std::unique_ptr<ByteSource> memory_source(std::string name, std::vector<uint8_t> bytes);
/// Non-owning view of bytes that outlive the source (benchmarks, fuzzing: no copy).
std::unique_ptr<ByteSource> memory_view_source(std::string name, const uint8_t* data, size_t size);

class EventReader {
 public:
  virtual ~EventReader() = default;
  virtual const StreamInfo& info() const = 0;
  /// Replaces `out`'s events by the next at most `max_events` events (at least one is asked
  /// for when max_events is 0; geometry set from info()). Returns false once the stream is
  /// exhausted (and `out` is then empty). Non-virtual: the steps this promise needs are done
  /// here once, around each format's decode().
  bool read_chunk(EventBuffer& out, size_t max_events);
  /// Share of the input consumed so far in [0, 1] (for progress bars), or -1 when unknown.
  virtual double progress() const { return -1.0; }

 protected:
  /// Appends the next at most `max_events` (>= 1) events to `out`, which comes empty with
  /// info()'s geometry; leaves it empty only at the end of the stream.
  virtual void decode(EventBuffer& out, size_t max_events) = 0;
};

/// Opens `path` for streaming; "-" reads standard input (the formats that stream: EVT 2.0,
/// EVT 3.0, DAT, AEDAT 4 and text, told by --format or by the first bytes). Throws
/// FormatError / IoError.
std::unique_ptr<EventReader> open_reader(const std::string& path, const ReadOptions& opt = {});
/// Whether format f can be read from, or written to, a stream (a pipe): EVT 2.0, EVT 3.0, DAT,
/// AEDAT 4 and text; npz, npy and HDF5 need a file.
bool format_can_stream(Format f);
/// Reader over any byte source (the fuzz targets, a stream); Auto tells the format by the first
/// bytes; HDF5 needs a path.
std::unique_ptr<EventReader> open_reader(std::unique_ptr<ByteSource> src, const ReadOptions& opt);
/// Whole file in memory.
EventBuffer read_events(const std::string& path, const ReadOptions& opt = {});

struct WriteOptions {
  Format format = Format::Auto;  // Auto: by extension
  bool compress = true;  // npz: deflate (savez_compressed) vs stored (savez); hdf5: shuffle+gzip
  /// AEDAT 4 packet compression, the IOHeader enum: 0 none, 1 LZ4, 2 LZ4 high, 3 Zstd, 4 Zstd high.
  int aedat4_compression = 1;
  bool write_labels = true;  // write the label column where the format has one
  /// npz: polarity as int8 -1 / +1 (the EventRain-27K files and the model's strength feature)
  /// instead of uint8 0 / 1. The readers accept both.
  bool signed_polarity = false;
  TimeUnit text_time_unit = TimeUnit::Microseconds;  // text output: integer us or float seconds
};

/// Streams chunks to a temporary file next to `path`; `close()` renames it into place. Destroying
/// a writer that was not closed (an exception on the way) deletes the temporary: a failed run
/// never leaves a truncated output file.
class EventWriter {
 public:
  virtual ~EventWriter() = default;
  virtual void write(const EventBuffer& chunk) = 0;
  virtual void close() = 0;
};
/// "-" writes to standard output (a format that can stream, named by opt.format), flushed after
/// every write() so that a pipe downstream sees each chunk as it is made; a closed pipe
/// downstream throws BrokenPipe.
std::unique_ptr<EventWriter> open_writer(const std::string& path, const Geometry& geometry,
                                         const WriteOptions& opt = {});
void write_events(const std::string& path, const EventBuffer& events, const WriteOptions& opt = {});

}  // namespace premamba
