// Geometry and metadata from the "% key value" header of Prophesee RAW and DAT files.
#include <algorithm>
#include <regex>

#include "prophesee_header.hpp"

namespace premamba::io {

namespace {
Geometry geometry_from_plugin(const std::string& plugin) {
  // Old RAW files (before `% format`) only name the HAL plugin; its sensor fixes the size.
  // Order matters: "gen41" before "gen4", "gen31" before "gen3".
  static const struct {
    const char* key;
    int w, h;
  } table[] = {{"imx636", 1280, 720}, {"gen41", 1280, 720}, {"gen4", 1280, 720},
               {"imx646", 1280, 720}, {"imx8", 320, 320},   {"genx320", 320, 320},
               {"gen31", 640, 480},   {"gen3", 640, 480}};
  for (const auto& e : table)
    if (plugin.find(e.key) != std::string::npos) return {e.w, e.h};
  return {};
}
}  // namespace

RawHeaderInfo parse_prophesee_header(const PercentHeader& h, const std::string& file,
                                     int max_side) {
  RawHeaderInfo r;
  for (const auto& kv : h.fields) r.metadata[kv.first] = kv.second;
  // One side of the sensor from its header text: digits only, 1 .. max_side.
  const auto side = [&](const std::string& text, const std::string& field) {
    const bool digits =
        !text.empty() && text.size() <= 9 &&
        std::all_of(text.begin(), text.end(), [](char c) { return c >= '0' && c <= '9'; });
    const long v = digits ? std::stol(text) : 0;
    if (!digits || v < 1 || v > max_side)
      throw FormatError(file, "header % " + field,
                        "sensor size '" + text + "' (expected a whole number in 1.." +
                            std::to_string(max_side) + ", the format's address range)");
    return int(v);
  };
  static const std::regex kGeom(R"((\d+)x(\d+))");
  static const std::regex kW(R"(width=(\d+))"), kH(R"(height=(\d+))");
  std::smatch m;
  if (const std::string* f = h.find("format")) {
    // "EVT3;height=720;width=1280"
    r.format_token = f->substr(0, f->find(';'));
    std::smatch mw, mh;
    if (std::regex_search(*f, mw, kW) && std::regex_search(*f, mh, kH)) {
      r.geometry = {side(mw[1], "format width"), side(mh[1], "format height")};
      r.geometry_source = "header % format";
    }
  }
  if (!r.geometry.known())
    if (const std::string* g = h.find("geometry"); g && std::regex_search(*g, m, kGeom)) {
      r.geometry = {side(m[1], "geometry"), side(m[2], "geometry")};
      r.geometry_source = "header % geometry";
    }
  if (!r.geometry.known()) {
    const std::string* w = h.find("Width");
    const std::string* hh = h.find("Height");
    if (w && hh) {
      r.geometry = {side(*w, "Width"), side(*hh, "Height")};
      r.geometry_source = "header % Width/% Height";
    }
  }
  if (!r.geometry.known())
    if (const std::string* p = h.find("plugin_name")) {
      r.geometry = geometry_from_plugin(*p);
      if (r.geometry.known()) r.geometry_source = "sensor of plugin " + *p;
    }
  return r;
}

void apply_geometry(StreamInfo& info, const RawHeaderInfo& h, const ReadOptions& o) {
  info.metadata = h.metadata;
  if (o.geometry.known()) {
    info.geometry = o.geometry;
    info.metadata["geometry_source"] = "--geometry";
  } else {
    info.geometry = h.geometry;
    info.metadata["geometry_source"] = h.geometry.known() ? h.geometry_source : "unknown";
  }
}

PercentHeaderReader::PercentHeaderReader(std::unique_ptr<ByteSource> src, const ReadOptions& o,
                                         Format f, unsigned field_limit)
    : src_(std::move(src)), header_(read_percent_header(*src_)) {
  info_.path = src_->name();
  info_.format = f;
  apply_geometry(info_, parse_prophesee_header(header_, src_->name(), int(field_limit)), o);
  w_ = info_.geometry.known() ? unsigned(info_.geometry.width) : field_limit;
  h_ = info_.geometry.known() ? unsigned(info_.geometry.height) : field_limit;
  start_payload_at(header_.end_offset);
}

void PercentHeaderReader::start_payload_at(uint64_t offset) {
  cursor_ = std::make_unique<Cursor>(*src_, offset);
}

std::string prophesee_raw_header(const char* evt_version, const char* format_token,
                                 const Geometry& g) {
  std::string s;
  s += "% evt " + std::string(evt_version) + "\n";
  s += "% format " + std::string(format_token) + ";height=" + std::to_string(g.height) +
       ";width=" + std::to_string(g.width) + "\n";
  s += "% geometry " + std::to_string(g.width) + "x" + std::to_string(g.height) + "\n";
  s += "% integrator_name premamba\n";
  s += "% end\n";
  return s;
}

void TimePaddingBudget::take(uint64_t words, const std::string& path, const char* format,
                             uint64_t index, int64_t t) {
  if (words <= kMaxTimePaddingWords - used_) {
    used_ += words;
    return;
  }
  throw std::invalid_argument(
      path + ": " + format + " counts time from 0 in wrapping words; event " +
      std::to_string(index) + " at t = " + std::to_string(t) + " us would need more than " +
      std::to_string(kMaxTimePaddingWords) + " time words of padding in all (" + format +
      " suits times that start near 0, as cameras write them: shift them with convert --rebase, "
      "or write a format that keeps 64-bit times: .npz, .h5, .aedat4, text)");
}

}  // namespace premamba::io
