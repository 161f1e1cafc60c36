// The format registry: names, extensions and magic bytes to formats, and the factories behind
// open_reader / open_writer and the whole-file calls (io.hpp). The shared plumbing the formats
// use (byte sources, the chunk contract, atomic output, cursors) is in io.cpp.
#include <algorithm>
#include <cctype>
#include <stdexcept>

#include "io_internal.hpp"

namespace premamba {

namespace {

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

}  // namespace

std::string io::extension(const std::string& path) {
  const auto slash = path.find_last_of('/');
  const auto dot = path.find_last_of('.');
  if (dot == std::string::npos || (slash != std::string::npos && dot < slash)) return "";
  return lower(path.substr(dot + 1));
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
  const std::string e = io::extension(path);
  if (e == "npz") return Format::Npz;
  if (e == "npy") return Format::Npy;
  if (e == "txt" || e == "csv" || e == "text") return Format::Text;
  if (e == "raw") return Format::Evt3;  // Prophesee's current default; reading sniffs the header
  if (e == "dat") return Format::Dat;
  if (e == "aedat4" || e == "aedat") return Format::Aedat4;
  if (e == "h5" || e == "hdf5") return Format::Hdf5;
  return Format::Auto;
}

namespace {

/// The format of the bytes of `src` (named `name` in errors), `f` the one its extension says
/// (Auto: none): magic numbers, then the "% " header of RAW and DAT.
Format sniff_format(const ByteSource& src, Format f, const std::string& name) {
  uint8_t head[16] = {};
  const size_t n = src.read_at(0, head, sizeof head);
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
    const auto h = io::read_percent_header(src);
    // `% evt 2.0` / `% evt 3.0` (OpenEB writes both "% evt" and "% format EVTn;..."); other
    // versions (EVT 2.1, EVT 4.0) are not decoded as one of these.
    const auto unsupported = [&](const std::string& what) {
      return FormatError(name, "header",
                         what + " is not supported (supported: EVT 2.0 and EVT 3.0 RAW files)");
    };
    if (const std::string* evt = h.find("evt")) {
      if (*evt == "2.0" || *evt == "2") return Format::Evt2;
      if (*evt == "3.0" || *evt == "3") return Format::Evt3;
      throw unsupported("% evt " + *evt);
    }
    if (const std::string* fmt = h.find("format")) {
      const std::string token = fmt->substr(0, fmt->find(';'));
      if (token == "EVT2") return Format::Evt2;
      if (token == "EVT3") return Format::Evt3;
      if (token.rfind("EVT", 0) == 0) throw unsupported("% format " + token);
    }
    if (f == Format::Auto && h.find("Version")) return Format::Dat;
  }
  // A stream has no extension: text is told by its first bytes (digits, a sign or a '#'
  // comment, then printable characters only).
  if (f == Format::Auto && src.is_stream() && n > 0 &&
      (std::isdigit(head[0]) || head[0] == '#' || head[0] == '-' || head[0] == '+') &&
      std::all_of(head, head + n, [](uint8_t c) { return std::isprint(c) || std::isspace(c); }))
    return Format::Text;
  if (f == Format::Auto)
    throw FormatError(name, "",
                      "cannot tell the event format from the extension or the first bytes"
                      " (use --format)");
  return f;
}

}  // namespace

Format detect_format(const std::string& path) {
  return sniff_format(*open_file_source(path), format_from_extension(path), path);
}

bool format_can_stream(Format f) {
  return f == Format::Evt2 || f == Format::Evt3 || f == Format::Dat || f == Format::Aedat4 ||
         f == Format::Text;
}

namespace {
/// "text, evt2, evt3, dat, aedat4": the formats format_can_stream accepts, for messages.
std::string streaming_formats() {
  std::string list;
  for (const Format f : {Format::Npz, Format::Npy, Format::Text, Format::Evt2, Format::Evt3,
                         Format::Dat, Format::Aedat4, Format::Hdf5})
    if (format_can_stream(f)) list += (list.empty() ? "" : ", ") + format_name(f);
  return list;
}
}  // namespace

bool format_can_write(Format f) {
  return f != Format::Auto;
}

bool format_stores_labels(Format f) {
  // The camera formats have no label field; npz, npy, text and HDF5 have a label column.
  return f == Format::Npz || f == Format::Npy || f == Format::Text || f == Format::Hdf5;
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

std::unique_ptr<EventReader> open_reader(std::unique_ptr<ByteSource> src, const ReadOptions& opt) {
  ReadOptions o = opt;
  if (o.format == Format::Auto) o.format = sniff_format(*src, Format::Auto, src->name());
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
  if (is_standard_stream(path)) {
    auto src = open_stream_source(0, "standard input");
    if (o.format == Format::Auto) o.format = sniff_format(*src, Format::Auto, src->name());
    if (!format_can_stream(o.format))
      throw FormatError(src->name(), "",
                        format_name(o.format) +
                            " cannot be read from a stream (it needs a file; the formats that "
                            "stream: " +
                            streaming_formats() + ")");
    return open_reader(std::move(src), o);
  }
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
  if (is_standard_stream(path)) {
    if (f == Format::Auto)
      throw std::invalid_argument("standard output: name its format (--to one of " +
                                  streaming_formats() + ")");
    if (!format_can_stream(f))
      throw std::invalid_argument("standard output: " + format_name(f) +
                                  " cannot be written to a stream (it needs a file; the formats "
                                  "that stream: " +
                                  streaming_formats() + ")");
  }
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

}  // namespace premamba
