// Geometry and metadata from the "% key value" header of Prophesee RAW and DAT files.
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

RawHeaderInfo parse_prophesee_header(const PercentHeader& h, const std::string& file) {
  RawHeaderInfo r;
  for (const auto& kv : h.fields) r.metadata[kv.first] = kv.second;
  static const std::regex kGeom(R"((\d+)x(\d+))");
  static const std::regex kW(R"(width=(\d+))"), kH(R"(height=(\d+))");
  std::smatch m;
  if (const std::string* f = h.find("format")) {
    // "EVT3;height=720;width=1280"
    r.format_token = f->substr(0, f->find(';'));
    std::smatch mw, mh;
    if (std::regex_search(*f, mw, kW) && std::regex_search(*f, mh, kH)) {
      r.geometry = {std::stoi(mw[1]), std::stoi(mh[1])};
      r.geometry_source = "header % format";
    }
  }
  if (!r.geometry.known())
    if (const std::string* g = h.find("geometry"); g && std::regex_search(*g, m, kGeom)) {
      r.geometry = {std::stoi(m[1]), std::stoi(m[2])};
      r.geometry_source = "header % geometry";
    }
  if (!r.geometry.known()) {
    const std::string* w = h.find("Width");
    const std::string* hh = h.find("Height");
    if (w && hh) {
      try {
        r.geometry = {std::stoi(*w), std::stoi(*hh)};
        r.geometry_source = "header % Width/% Height";
      } catch (...) {
        throw FormatError(file, "header",
                          "unreadable % Width / % Height: '" + *w + "', '" + *hh + "'");
      }
    }
  }
  if (!r.geometry.known())
    if (const std::string* p = h.find("plugin_name")) {
      r.geometry = geometry_from_plugin(*p);
      if (r.geometry.known()) r.geometry_source = "sensor of plugin " + *p;
    }
  if (r.geometry.known() && (r.geometry.width > 65535 || r.geometry.height > 65535))
    throw FormatError(file, "header",
                      "geometry " + std::to_string(r.geometry.width) + "x" +
                          std::to_string(r.geometry.height) + " exceeds 65535");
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
  apply_geometry(info_, parse_prophesee_header(header_, src_->name()), o);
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

}  // namespace premamba::io
