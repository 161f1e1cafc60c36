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
/// (DAT), else the sensor named by `% plugin_name` (old RAW files).
RawHeaderInfo parse_prophesee_header(const PercentHeader& h, const std::string& file);
/// Fills info.geometry / metadata: the --geometry override wins over the header.
void apply_geometry(StreamInfo& info, const RawHeaderInfo& h, const ReadOptions& o);
/// Header text of the RAW files we write (sorted keys like OpenEB, terminated by `% end`).
std::string prophesee_raw_header(const char* evt_version, const char* format_token,
                                 const Geometry& g);

}  // namespace premamba::io
