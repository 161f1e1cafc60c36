// Prophesee .dat CD events (version 2): "% " header lines, then one byte event type (0x00 Event2d
// or 0x0C CD) and one byte event size (8), then 8-byte records: uint32 t (us), uint32 with
// x = b13..0, y = b27..14, polarity = b28 (b31..29 unused, as Metavision's Python reader).
// A file without header has no type/size bytes (as Metavision's dat_tools assumes).
// The 32-bit time is unwrapped when it falls by more than 2^31 us (OpenEB keeps it wrapped).
#include <algorithm>
#include <cstring>
#include <ctime>
#include <vector>

#include "prophesee_header.hpp"

namespace premamba::io {
namespace {

class DatReader final : public PercentHeaderReader {
 public:
  DatReader(std::unique_ptr<ByteSource> src, const ReadOptions& o)
      : PercentHeaderReader(std::move(src), o, Format::Dat, 16384) {  // 14-bit coordinate fields
    const PercentHeader& h = header_;
    uint64_t start = h.end_offset;
    if (!h.fields.empty()) {
      uint8_t ts[2];
      src_->read_exact(start, ts, 2, "the event type and size bytes after the header");
      if (ts[0] != 0x00 && ts[0] != 0x0C)
        throw FormatError(src_->name(), at_byte(start),
                          "event type " + std::to_string(ts[0]) +
                              " is not CD (expected 0 for Event2d or 12 for CD)");
      if (ts[1] != 8)
        throw FormatError(src_->name(), at_byte(start + 1),
                          "event size " + std::to_string(ts[1]) + ", expected 8");
      start += 2;
    }
    // (A stream's size is not known: its partial last record is found where it ends.)
    if (!src_->is_stream() && (src_->size() - start) % 8 != 0)
      throw FormatError(src_->name(), at_byte(src_->size() - (src_->size() - start) % 8),
                        "truncated .dat: " + std::to_string((src_->size() - start) % 8) +
                            " trailing bytes (expected 8-byte events)");
    if (h.fields.empty()) check_headerless_records(start);
    start_payload_at(start);
  }

  /// A file without the `% ` header could be anything: its first records must look like CD
  /// events (bits 31..29 of the address word unused, times not going back), else it is not
  /// read as garbage events.
  void check_headerless_records(uint64_t start) {
    constexpr size_t kProbe = 1024;
    std::vector<uint32_t> rec(2 * kProbe);
    uint64_t n = std::min<uint64_t>((src_->size() - start) / 8, kProbe);
    if (src_->is_stream())
      n = src_->read_at(start, rec.data(), 8 * kProbe) / 8;
    else if (n)
      src_->read_exact(start, rec.data(), size_t(8 * n), "the first records");
    for (uint64_t i = 0; i < n; ++i) {
      const uint32_t t = rec[size_t(2 * i)], d = rec[size_t(2 * i + 1)];
      const bool back = i > 0 && t < rec[size_t(2 * i - 2)] &&
                        rec[size_t(2 * i - 2)] - t <= (1u << 31);  // a drop that is no wrap
      if ((d >> 29) != 0 || back)
        throw FormatError(src_->name(), at_byte(start + 8 * i),
                          std::string("no '% ' header and record ") + std::to_string(i) +
                              (back ? " goes back in time" : " has bits 31..29 set") +
                              ": not a Prophesee .dat file (one starts with '% ' header lines; "
                              "use --format for another format)");
    }
  }

  void decode(EventBuffer& out, size_t max_events) override {
    size_t n = 0;
    while (n < max_events) {
      const size_t avail = cursor_->fill(8);
      if (avail > 0 && avail < 8)  // a file's partial record was rejected in the constructor
        throw FormatError(src_->name(), at_byte(cursor_->offset()),
                          "truncated .dat: " + std::to_string(avail) +
                              " trailing bytes (expected 8-byte events)");
      if (avail < 8) break;
      const size_t k = std::min(avail / 8, max_events - n);
      out.resize_events(n + k);
      const uint8_t* b = cursor_->data();
      for (size_t i = 0; i < k; ++i) {
        uint32_t ts, d;
        std::memcpy(&ts, b + 8 * i, 4);
        std::memcpy(&d, b + 8 * i + 4, 4);
        if (ts < last_ts_ && last_ts_ - ts > (1u << 31)) ++loops_;
        last_ts_ = ts;
        const unsigned x = d & 0x3FFF, y = (d >> 14) & 0x3FFF;
        if (x >= w_ || y >= h_)
          throw_outside_geometry(src_->name(), cursor_->offset() + 8 * i, x, y, {int(w_), int(h_)});
        out.x[n + i] = uint16_t(x);
        out.y[n + i] = uint16_t(y);
        out.t[n + i] = (loops_ << 32) | ts;
        out.p[n + i] = uint8_t((d >> 28) & 1);
      }
      cursor_->advance(8 * k);
      n += k;
    }
  }

 private:
  uint32_t last_ts_ = 0;
  int64_t loops_ = 0;
};

class DatWriter final : public EventWriter {
 public:
  DatWriter(const std::string& path, const Geometry& g) : out_(path), g_(g) {
    if (g.width > 16384 || g.height > 16384)
      throw std::invalid_argument(path + ": .dat stores 14-bit coordinates; geometry too large");
    char date[32];
    const std::time_t now = std::time(nullptr);
    std::strftime(date, sizeof date, "%Y-%m-%d %H:%M:%S", std::gmtime(&now));
    std::string h =
        "% Data file containing CD events.\n% Version 2\n% Date " + std::string(date) + "\n";
    if (g.known())
      h += "% Height " + std::to_string(g.height) + "\n% Width " + std::to_string(g.width) + "\n";
    out_.write(h);
    const uint8_t type_size[2] = {0x0C, 8};
    out_.write(type_size, 2);
  }
  void write(const EventBuffer& ev) override {
    buf_.resize(ev.size() * 2);
    for (size_t i = 0; i < ev.size(); ++i) {
      if (ev.t[i] < 0)
        throw std::invalid_argument(out_.path() + ": .dat cannot store negative time " +
                                    std::to_string(ev.t[i]));
      if (g_.known() && (ev.x[i] >= g_.width || ev.y[i] >= g_.height))
        throw std::invalid_argument(out_.path() + ": event outside the geometry");
      if (ev.x[i] >= 16384 || ev.y[i] >= 16384)
        throw std::invalid_argument(out_.path() + ": coordinate above 16383 does not fit .dat");
      // 32-bit times; a reader unwraps a wrap between consecutive events (a drop by more than
      // 2^31), starting from 0: the first time must be below 2^32 us and no step reach 2^31 us.
      const int64_t step = ev.t[i] - last_t_;
      if (!started_ && ev.t[i] >= (int64_t(1) << 32))
        throw std::invalid_argument(
            out_.path() + ": .dat stores 32-bit microsecond times: the first event's t = " +
            std::to_string(ev.t[i]) +
            " us is beyond 2^32 us (71.6 min) and would be cut; write another format (EVT3, "
            "HDF5, npz keep 64-bit times) or shift the times to start near 0");
      if (started_ && (step < 0 || step >= (int64_t(1) << 31)))
        throw std::invalid_argument(
            out_.path() +
            ": .dat needs time-ordered events less than 2^31 us apart (its 32-bit "
            "times are unwrapped from one event to the next): t = " +
            std::to_string(ev.t[i]) + " us after " + std::to_string(last_t_) + " us");
      started_ = true;
      last_t_ = ev.t[i];
      buf_[2 * i] = uint32_t(ev.t[i]);  // wraps after 2^32 us, unwrapped on reading
      buf_[2 * i + 1] =
          uint32_t(ev.x[i]) | (uint32_t(ev.y[i]) << 14) | (uint32_t(ev.p[i] & 1) << 28);
    }
    out_.write(buf_.data(), buf_.size() * 4);
  }
  void close() override { out_.commit(); }

 private:
  AtomicFile out_;
  Geometry g_;
  std::vector<uint32_t> buf_;
  int64_t last_t_ = 0;
  bool started_ = false;
};

}  // namespace

std::unique_ptr<EventReader> make_dat_reader(std::unique_ptr<ByteSource> src,
                                             const ReadOptions& o) {
  return std::make_unique<DatReader>(std::move(src), o);
}
std::unique_ptr<EventWriter> make_dat_writer(const std::string& path, const Geometry& g,
                                             const WriteOptions&) {
  return std::make_unique<DatWriter>(path, g);
}

}  // namespace premamba::io
