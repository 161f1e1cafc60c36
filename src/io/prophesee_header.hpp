#pragma once

#include <map>
#include <string>

#include "io_internal.hpp"

namespace premamba::io {

struct RawHeaderInfo {
  Geometry geometry;
  std::string geometry_source;
  std::string format_token;  // "EVT3" from "% format EVT3;..." or ""
  std::map<std::string, std::string> metadata;
};

/// Geometry from `% format ...;height=H;width=W`, else `% geometry WxH`, else `% Width`/`% Height`
/// (DAT), else the sensor named by `% plugin_name` (old RAW files). A size that is not a number,
/// zero, or larger than the format's address range (`max_side`: 2048 for the 11-bit EVT
/// fields, 16384 for DAT's 14-bit ones) is a FormatError naming the header field.
RawHeaderInfo parse_prophesee_header(const PercentHeader& h, const std::string& file, int max_side);
/// Fills info.geometry / metadata: the --geometry override wins over the header.
void apply_geometry(StreamInfo& info, const RawHeaderInfo& h, const ReadOptions& o);
/// Header text of the RAW files we write (sorted keys like OpenEB, terminated by `% end`).
std::string prophesee_raw_header(const char* evt_version, const char* format_token,
                                 const Geometry& g);

/// RAW EVT 2 / 3 count time from 0 in TIME_HIGH words that wrap (EVT 2: 2^34 us, EVT 3: 2^24 us),
/// so a writer reaches an event time T, or crosses a gap, with padding words stepping less than
/// half a wrap each (EVT 2: 2^33 us, EVT 3: 8.4 s). The padding of one file is bounded by
/// kMaxTimePaddingWords (2^24: 64 MiB of EVT 2 that reach 4,500 years, 32 MiB of EVT 3 that
/// reach 4.5 years) instead of writing gigabytes for times near INT64_MAX (issue 14, item 4b).
class TimePaddingBudget {
 public:
  static constexpr uint64_t kMaxTimePaddingWords = uint64_t(1) << 24;
  /// Takes `words` more padding words for event `index` at time `t`, or throws
  /// std::invalid_argument naming the file, the event and `convert --rebase`.
  void take(uint64_t words, const std::string& path, const char* format, uint64_t index, int64_t t);

 private:
  uint64_t used_ = 0;
};

/// What the RAW and DAT readers share: the "% " header, the geometry (header or --geometry;
/// without one, coordinates are bounded by the format's field width) and a cursor over the
/// payload that starts after the header.
class PercentHeaderReader : public EventReader {
 public:
  const StreamInfo& info() const override { return info_; }
  double progress() const override { return cursor_->progress(); }

 protected:
  PercentHeaderReader(std::unique_ptr<ByteSource> src, const ReadOptions& o, Format f,
                      unsigned field_limit);
  /// Restarts the payload cursor at `offset` (DAT: after its type and size bytes).
  void start_payload_at(uint64_t offset);

  std::unique_ptr<ByteSource> src_;
  StreamInfo info_;
  PercentHeader header_;
  std::unique_ptr<Cursor> cursor_;
  unsigned w_ = 0, h_ = 0;  // exclusive coordinate bounds
};

}  // namespace premamba::io
