// iniVation AEDAT 4.0 (as written by DV / dv-processing):
//   bytes 0-13   "#!AER-DAT4.0\r\n"
//   bytes 14..   IOHeader: size-prefixed flatbuffer "IOHE" (never compressed): compression,
//                dataTablePosition (-1: none), infoNode (XML naming the streams)
//   packets      int32 streamId, int32 size, then `size` bytes of body, until dataTablePosition
//                (or the end of the file). A body is compressed with the file's compression
//                (LZ4: LZ4 frame(s); ZSTD: zstd frame(s)) and decompresses to a size-prefixed
//                flatbuffer whose identifier is the stream's typeIdentifier ("EVTS": EventPacket).
//   data table   at dataTablePosition, no packet header, compressed: "FTAB" FileDataTable with
//                one entry per packet (absolute body offset, header, count, first/last time).
// The reader walks the packets in order (the data table is not needed), decodes the packets of
// the first event stream (the EVTS stream with the lowest id; further EVTS streams are skipped
// like IMUS, TRIG, FRME ... packets) and verifies every decoded buffer with the flatbuffers
// Verifier. Timestamps are the file's (absolute microseconds; tsOffset is only reported).
// The writer emits one EVTS stream (id 0), packets of at most 16384 events and a data table, and
// patches dataTablePosition into the header at close (the header is built with ForceDefaults so
// that its size does not depend on the value).
#include <lz4frame.h>
#include <lz4hc.h>
#include <zstd.h>

#include <algorithm>
#include <cctype>
#include <cstring>
#include <limits>
#include <set>

#include "aedat4_generated.h"
#include "io_internal.hpp"

namespace premamba::io {
namespace {

namespace fb = premamba::aedat4;

constexpr char kMagic[] = "#!AER-DAT4.0\r\n";
constexpr size_t kMagicLen = 14;
constexpr uint64_t kHeaderStart = kMagicLen;           // the IOHeader's size prefix
constexpr size_t kMaxBuffer = size_t(0x7FFFFFFF) - 8;  // below flatbuffers' 2 GiB limit
// The most a compressed packet (or header) may decode to: 256 MiB is 16 M events of 16 bytes,
// more than a second of the fastest sensors in one packet (DV writes packets of a few thousand
// events). Checked while inflating, so that a small "decompression bomb" packet costs at most
// this much memory before its error (docs/formats.md).
constexpr size_t kMaxDecodedPacket = size_t(256) << 20;
constexpr size_t kPacketEvents = 16384;  // events per written packet

const char* compression_name(int c) {
  switch (c) {
    case fb::CompressionType_NONE: return "NONE";
    case fb::CompressionType_LZ4: return "LZ4";
    case fb::CompressionType_LZ4_HIGH: return "LZ4_HIGH";
    case fb::CompressionType_ZSTD: return "ZSTD";
    case fb::CompressionType_ZSTD_HIGH: return "ZSTD_HIGH";
  }
  return "?";
}

std::string printable_id(const uint8_t* p) {
  std::string s;
  for (int i = 0; i < 4; ++i) {
    if (std::isprint(p[i])) {
      s += char(p[i]);
    } else {
      char b[8];
      std::snprintf(b, sizeof b, "\\x%02X", unsigned(p[i]));
      s += b;
    }
  }
  return s;
}

// ---------------------------------------------------------------------------------------------
// Minimal XML reader for the info node: elements, attributes, text, comments, CDATA, processing
// instructions and the predefined / numeric entities. Enough for DV's <dv><node><attr> documents.

struct XmlNode {
  std::string tag;
  std::vector<std::pair<std::string, std::string>> attrs;
  std::vector<XmlNode> children;
  std::string text;
  const std::string* attr(const char* name) const {
    for (const auto& a : attrs)
      if (a.first == name) return &a.second;
    return nullptr;
  }
};

class XmlParser {
 public:
  XmlParser(const std::string& s, const std::string& file, uint64_t base)
      : s_(s), file_(file), base_(base) {}

  XmlNode parse() {
    skip_misc();
    if (!peek('<')) fail("expected '<' starting the root element");
    ++i_;
    XmlNode root = element(0);
    skip_misc();
    if (i_ != s_.size()) fail("unexpected content after the root element");
    return root;
  }

 private:
  [[noreturn]] void fail(const std::string& what) const {
    throw FormatError(file_, at_byte(base_ + std::min(i_, s_.size())),
                      "malformed infoNode XML: " + what);
  }
  bool peek(char c) const { return i_ < s_.size() && s_[i_] == c; }
  bool starts(const char* lit) const { return s_.compare(i_, std::strlen(lit), lit) == 0; }
  void skip_ws() {
    while (i_ < s_.size() && std::isspace(static_cast<unsigned char>(s_[i_]))) ++i_;
  }
  void skip_past(const char* end, const char* what) {
    const size_t j = s_.find(end, i_);
    if (j == std::string::npos) fail(std::string("unterminated ") + what);
    i_ = j + std::strlen(end);
  }
  // Whitespace, comments, <?...?> and <!DOCTYPE ...> outside the root element.
  void skip_misc() {
    for (;;) {
      skip_ws();
      if (starts("<!--"))
        skip_past("-->", "comment");
      else if (starts("<?"))
        skip_past("?>", "processing instruction");
      else if (starts("<!"))
        skip_past(">", "declaration");
      else
        return;
    }
  }
  static bool name_char(char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-' || c == '.' ||
           c == ':' || (static_cast<unsigned char>(c) >= 0x80);
  }
  std::string name(const char* what) {
    const size_t b = i_;
    while (i_ < s_.size() && name_char(s_[i_])) ++i_;
    if (i_ == b) fail(std::string("expected ") + what);
    return s_.substr(b, i_ - b);
  }
  void append_utf8(std::string& out, unsigned long cp) {
    if (cp == 0 || cp > 0x10FFFF) fail("character reference out of range");
    if (cp < 0x80) {
      out += char(cp);
    } else if (cp < 0x800) {
      out += char(0xC0 | (cp >> 6));
      out += char(0x80 | (cp & 0x3F));
    } else if (cp < 0x10000) {
      out += char(0xE0 | (cp >> 12));
      out += char(0x80 | ((cp >> 6) & 0x3F));
      out += char(0x80 | (cp & 0x3F));
    } else {
      out += char(0xF0 | (cp >> 18));
      out += char(0x80 | ((cp >> 12) & 0x3F));
      out += char(0x80 | ((cp >> 6) & 0x3F));
      out += char(0x80 | (cp & 0x3F));
    }
  }
  // Characters up to (not including) `stop` or the end, entities decoded. In attribute values
  // (stop is a quote) a '<' is an error; in content the stop is '<' itself.
  void chars(char stop, std::string& out) {
    while (i_ < s_.size() && s_[i_] != stop) {
      const char c = s_[i_];
      if (c == '<') fail("'<' inside an attribute value");
      if (c != '&') {
        out += c;
        ++i_;
        continue;
      }
      const size_t semi = s_.find(';', i_);
      if (semi == std::string::npos || semi - i_ > 12) fail("unterminated entity reference");
      const std::string ent = s_.substr(i_ + 1, semi - i_ - 1);
      if (ent == "lt")
        out += '<';
      else if (ent == "gt")
        out += '>';
      else if (ent == "amp")
        out += '&';
      else if (ent == "quot")
        out += '"';
      else if (ent == "apos")
        out += '\'';
      else if (ent.size() > 1 && ent[0] == '#') {
        const bool hex = ent[1] == 'x' || ent[1] == 'X';
        const std::string digits = ent.substr(hex ? 2 : 1);
        if (digits.empty() || digits.size() > 8 ||
            digits.find_first_not_of(hex ? "0123456789abcdefABCDEF" : "0123456789") !=
                std::string::npos)
          fail("bad character reference &" + ent + ";");
        append_utf8(out, std::stoul(digits, nullptr, hex ? 16 : 10));
      } else {
        fail("unknown entity &" + ent + ";");
      }
      i_ = semi + 1;
    }
  }
  // After '<': the element's name, attributes and content up to its end tag.
  XmlNode element(int depth) {
    if (depth > 64) fail("elements nested deeper than 64 levels");
    XmlNode n;
    n.tag = name("an element name");
    for (;;) {
      skip_ws();
      if (starts("/>")) {
        i_ += 2;
        return n;
      }
      if (peek('>')) {
        ++i_;
        break;
      }
      std::string key = name("an attribute name, '>' or '/>'");
      skip_ws();
      if (!peek('=')) fail("expected '=' after attribute " + key);
      ++i_;
      skip_ws();
      if (!peek('"') && !peek('\'')) fail("expected a quoted value for attribute " + key);
      const char q = s_[i_++];
      std::string value;
      chars(q, value);
      if (!peek(q)) fail("unterminated value of attribute " + key);
      ++i_;
      n.attrs.emplace_back(std::move(key), std::move(value));
    }
    for (;;) {
      if (i_ >= s_.size()) fail("missing end tag </" + n.tag + ">");
      if (starts("</")) {
        i_ += 2;
        const std::string end = name("an end tag name");
        if (end != n.tag) fail("end tag </" + end + "> does not match <" + n.tag + ">");
        skip_ws();
        if (!peek('>')) fail("expected '>' closing </" + end);
        ++i_;
        return n;
      }
      if (starts("<!--")) {
        skip_past("-->", "comment");
      } else if (starts("<![CDATA[")) {
        i_ += 9;
        const size_t j = s_.find("]]>", i_);
        if (j == std::string::npos) fail("unterminated CDATA section");
        n.text.append(s_, i_, j - i_);
        i_ = j + 3;
      } else if (starts("<?")) {
        skip_past("?>", "processing instruction");
      } else if (peek('<')) {
        ++i_;
        n.children.push_back(element(depth + 1));
      } else {
        chars('<', n.text);  // character data up to the next '<'
      }
    }
  }

  const std::string& s_;
  const std::string& file_;
  uint64_t base_;
  size_t i_ = 0;
};

std::string trim(const std::string& s) {
  size_t b = 0, e = s.size();
  while (b < e && std::isspace(static_cast<unsigned char>(s[b]))) ++b;
  while (e > b && std::isspace(static_cast<unsigned char>(s[e - 1]))) --e;
  return s.substr(b, e - b);
}

// <attr key="K" ...>V</attr> children of a <node>.
std::map<std::string, std::string> node_attrs(const XmlNode& n) {
  std::map<std::string, std::string> out;
  for (const auto& c : n.children) {
    if (c.tag != "attr") continue;
    const std::string* k = c.attr("key");
    if (k) out.emplace(*k, trim(c.text));
  }
  return out;
}

const XmlNode* find_node(const XmlNode& n, const char* name, int depth = 0) {
  if (depth > 64) return nullptr;
  for (const auto& c : n.children) {
    if (c.tag == "node") {
      const std::string* nm = c.attr("name");
      if (nm && *nm == name) return &c;
    }
  }
  for (const auto& c : n.children)
    if (const XmlNode* r = find_node(c, name, depth + 1)) return r;
  return nullptr;
}

struct StreamDesc {
  int32_t id = 0;
  std::string output_name, type_id;
  std::map<std::string, std::string> attrs, info;  // stream attrs, its "info" node's attrs
};

std::vector<StreamDesc> parse_streams(const std::string& xml, const std::string& file,
                                      uint64_t base) {
  XmlNode root = XmlParser(xml, file, base).parse();
  if (root.tag != "dv")
    throw FormatError(file, at_byte(base),
                      "infoNode XML has root element <" + root.tag + ">, expected <dv>");
  std::vector<StreamDesc> out;
  const XmlNode* outinfo = find_node(root, "outInfo");
  if (!outinfo) return out;
  for (const auto& c : outinfo->children) {
    const std::string* nm = c.tag == "node" ? c.attr("name") : nullptr;
    if (!nm || nm->empty() || nm->size() > 9 ||
        nm->find_first_not_of("0123456789") != std::string::npos)
      continue;
    StreamDesc d;
    d.id = int32_t(std::stol(*nm));
    d.attrs = node_attrs(c);
    auto on = d.attrs.find("originalOutputName");
    auto ti = d.attrs.find("typeIdentifier");
    if (on == d.attrs.end() || ti == d.attrs.end()) continue;
    d.output_name = on->second;
    d.type_id = ti->second;
    for (const auto& cc : c.children) {
      const std::string* cn = cc.tag == "node" ? cc.attr("name") : nullptr;
      if (cn && *cn == "info") d.info = node_attrs(cc);
    }
    bool dup = false;
    for (const auto& o : out) dup |= o.id == d.id;
    if (!dup) out.push_back(std::move(d));
  }
  return out;
}

int parse_size_attr(const std::map<std::string, std::string>& m, const char* key,
                    const std::string& file, uint64_t base) {
  auto it = m.find(key);
  if (it == m.end()) return 0;
  const std::string& v = it->second;
  if (v.empty() || v.size() > 6 || v.find_first_not_of("0123456789") != std::string::npos ||
      std::stoi(v) <= 0 || std::stoi(v) > 32768)
    throw FormatError(file, at_byte(base),
                      std::string("infoNode attribute ") + key + " = '" + v +
                          "', expected an integer in 1..32768");
  return std::stoi(v);
}

// ---------------------------------------------------------------------------------------------
// Decompression of one packet body into `out` (whose size() is kept at its capacity; the valid
// length is returned).

class Decompressor {
 public:
  Decompressor() = default;
  ~Decompressor() {
    if (lz4_) LZ4F_freeDecompressionContext(lz4_);
    if (zstd_) ZSTD_freeDCtx(zstd_);
  }
  Decompressor(const Decompressor&) = delete;
  Decompressor& operator=(const Decompressor&) = delete;

  /// Returns the decompressed length, or throws FormatError at `offset` (the body's offset).
  size_t run(int compression, const uint8_t* src, size_t n, std::vector<uint8_t>& out,
             const std::string& file, uint64_t offset) {
    switch (compression) {
      case fb::CompressionType_NONE:
        grow(out, n, file, offset);
        if (n) std::memcpy(out.data(), src, n);
        return n;
      case fb::CompressionType_LZ4:
      case fb::CompressionType_LZ4_HIGH: return lz4(src, n, out, file, offset);
      case fb::CompressionType_ZSTD:
      case fb::CompressionType_ZSTD_HIGH: return zstd(src, n, out, file, offset);
    }
    throw FormatError(file, at_byte(offset), "unknown compression");
  }

 private:
  static void grow(std::vector<uint8_t>& out, size_t need, const std::string& file,
                   uint64_t offset) {
    if (need > kMaxDecodedPacket)
      throw FormatError(file, at_byte(offset),
                        "packet decompresses to more than " +
                            std::to_string(kMaxDecodedPacket >> 20) +
                            " MiB (expected a packet of at most 16 M events)");
    if (out.size() < need) out.resize(std::max(need, std::min(kMaxDecodedPacket, out.size() * 2)));
  }

  size_t lz4(const uint8_t* src, size_t n, std::vector<uint8_t>& out, const std::string& file,
             uint64_t offset) {
    if (!lz4_) {
      if (LZ4F_isError(LZ4F_createDecompressionContext(&lz4_, LZ4F_VERSION)))
        throw std::bad_alloc();
    } else {
      LZ4F_resetDecompressionContext(lz4_);
    }
    grow(out, std::max<size_t>(n * 4, 1 << 16), file, offset);
    size_t in = 0, pos = 0;
    bool in_frame = false;
    for (;;) {
      if (pos == out.size()) grow(out, out.size() + 1, file, offset);
      size_t dst_n = out.size() - pos, src_n = n - in;
      const size_t r = LZ4F_decompress(lz4_, out.data() + pos, &dst_n, src + in, &src_n, nullptr);
      if (LZ4F_isError(r)) {
        LZ4F_resetDecompressionContext(lz4_);
        throw FormatError(file, at_byte(offset + in),
                          std::string("LZ4 decompression failed (") + LZ4F_getErrorName(r) +
                              "; expected a valid LZ4 frame)");
      }
      in += src_n;
      pos += dst_n;
      in_frame = r != 0;
      if (!in_frame && in == n) return pos;  // last frame complete
      if (in_frame && in == n && pos < out.size()) {
        LZ4F_resetDecompressionContext(lz4_);
        throw FormatError(file, at_byte(offset + n),
                          "truncated LZ4 frame: packet body ends inside the frame");
      }
      // Otherwise: output full (grow and go on), or another frame follows.
    }
  }

  size_t zstd(const uint8_t* src, size_t n, std::vector<uint8_t>& out, const std::string& file,
              uint64_t offset) {
    if (!zstd_) {
      zstd_ = ZSTD_createDCtx();
      if (!zstd_) throw std::bad_alloc();
    }
    const unsigned long long cs = ZSTD_getFrameContentSize(src, n);
    if (cs == ZSTD_CONTENTSIZE_ERROR)
      throw FormatError(file, at_byte(offset),
                        "ZSTD decompression failed (not a zstd frame: bad magic or frame header)");
    if (cs != ZSTD_CONTENTSIZE_UNKNOWN && cs > kMaxDecodedPacket)  // sized by its own header
      grow(out, size_t(std::min<unsigned long long>(cs, kMaxBuffer)), file, offset);
    // One frame of known, moderate size: in one call. Several frames, unknown or large sizes:
    // streaming below.
    if (cs != ZSTD_CONTENTSIZE_UNKNOWN && cs <= (64u << 20) &&
        ZSTD_findFrameCompressedSize(src, n) == n) {
      grow(out, std::max<size_t>(size_t(cs), 1), file, offset);
      const size_t r = ZSTD_decompressDCtx(zstd_, out.data(), size_t(cs), src, n);
      if (ZSTD_isError(r))
        throw FormatError(file, at_byte(offset),
                          std::string("ZSTD decompression failed (") + ZSTD_getErrorName(r) + ")");
      return r;
    }
    // Unknown (or large) content size: stream, growing the output as it is produced.
    ZSTD_DCtx_reset(zstd_, ZSTD_reset_session_only);
    grow(out, std::max<size_t>(n * 4, 1 << 16), file, offset);
    ZSTD_inBuffer ib{src, n, 0};
    size_t pos = 0;
    for (;;) {
      if (pos == out.size()) grow(out, out.size() + 1, file, offset);
      ZSTD_outBuffer ob{out.data(), out.size(), pos};
      const size_t r = ZSTD_decompressStream(zstd_, &ob, &ib);
      if (ZSTD_isError(r)) {
        ZSTD_DCtx_reset(zstd_, ZSTD_reset_session_only);
        throw FormatError(file, at_byte(offset + ib.pos),
                          std::string("ZSTD decompression failed (") + ZSTD_getErrorName(r) + ")");
      }
      pos = ob.pos;
      if (r == 0 && ib.pos == ib.size) return pos;
      if (r != 0 && ib.pos == ib.size && ob.pos < ob.size) {
        ZSTD_DCtx_reset(zstd_, ZSTD_reset_session_only);
        throw FormatError(file, at_byte(offset + n),
                          "truncated zstd frame: packet body ends inside the frame");
      }
    }
  }

  LZ4F_dctx* lz4_ = nullptr;
  ZSTD_DCtx* zstd_ = nullptr;
};

/// Checks a decoded size-prefixed buffer: prefix, identifier and flatbuffers verification.
template <typename T>
const T* verified_root(const uint8_t* buf, size_t len, const char* id, const char* what,
                       const std::string& file, uint64_t offset) {
  if (len < 12)
    throw FormatError(file, at_byte(offset),
                      std::string(what) + " decodes to " + std::to_string(len) +
                          " bytes, expected a size-prefixed flatbuffer of at least 12");
  const uint32_t prefix = load_le<uint32_t>(buf);
  if (prefix > len - 4 || prefix < 8)
    throw FormatError(file, at_byte(offset),
                      std::string(what) + ": flatbuffer size prefix " + std::to_string(prefix) +
                          " does not fit the " + std::to_string(len) + " decoded bytes");
  if (std::memcmp(buf + 8, id, 4) != 0)
    throw FormatError(file, at_byte(offset),
                      std::string(what) + " has identifier '" + printable_id(buf + 8) +
                          "', expected '" + id + "'");
  flatbuffers::Verifier v(buf, size_t(prefix) + 4);
  if (!v.VerifySizePrefixedBuffer<T>(id))
    throw FormatError(file, at_byte(offset),
                      std::string(what) + ": flatbuffer verification failed (expected a valid '" +
                          id + "' table)");
  return flatbuffers::GetSizePrefixedRoot<T>(buf);
}

// ---------------------------------------------------------------------------------------------

class Aedat4Reader final : public EventReader {
 public:
  Aedat4Reader(std::unique_ptr<ByteSource> src, const ReadOptions& o) : src_(std::move(src)) {
    const std::string& file = src_->name();
    file_size_ = src_->size();
    uint8_t head[kMagicLen + 4];
    const size_t got = src_->read_at(0, head, sizeof head);
    if (got < kMagicLen || std::memcmp(head, kMagic, kMagicLen) != 0)
      throw FormatError(file, at_byte(0),
                        "not an AEDAT 4.0 file (expected the magic line \"#!AER-DAT4.0\\r\\n\")");
    if (got < sizeof head)
      throw FormatError(file, at_byte(kHeaderStart),
                        "truncated file: expected the 4-byte IOHeader size after the magic line");
    const uint32_t hsize = load_le<uint32_t>(head + kMagicLen);
    if (hsize > kMaxBuffer || kHeaderStart + 4 + uint64_t(hsize) > file_size_)
      throw FormatError(file, at_byte(kHeaderStart),
                        "truncated file: IOHeader of " + std::to_string(hsize) +
                            " bytes runs past the end of the file (" + std::to_string(file_size_) +
                            " bytes)");
    std::vector<uint8_t> hb(size_t(hsize) + 4);
    src_->read_exact(kHeaderStart, hb.data(), hb.size(), "IOHeader");
    const fb::IOHeader* h =
        verified_root<fb::IOHeader>(hb.data(), hb.size(), "IOHE", "IOHeader", file, kHeaderStart);
    compression_ = int(h->compression());
    if (compression_ < fb::CompressionType_MIN || compression_ > fb::CompressionType_MAX)
      throw FormatError(file, at_byte(kHeaderStart),
                        "unknown compression " + std::to_string(compression_) +
                            " in the IOHeader (expected 0 NONE, 1 LZ4, 2 LZ4_HIGH, 3 ZSTD or "
                            "4 ZSTD_HIGH)");
    pos_ = kHeaderStart + hb.size();
    const int64_t dtp = h->data_table_position();
    if (dtp >= 0 && uint64_t(dtp) < pos_)
      throw FormatError(file, at_byte(kHeaderStart),
                        "dataTablePosition " + std::to_string(dtp) +
                            " lies inside the header (expected -1 or at least " +
                            std::to_string(pos_) + ")");
    has_table_ = dtp >= 0;
    end_ = has_table_ ? uint64_t(dtp) : file_size_;

    // Streams from the info node.
    const flatbuffers::String* xml = h->info_node();
    const uint64_t xml_at =
        xml ? kHeaderStart + uint64_t(reinterpret_cast<const uint8_t*>(xml->c_str()) - hb.data())
            : kHeaderStart;
    const auto streams = parse_streams(xml ? xml->str() : std::string(), file, xml_at);
    const StreamDesc* ev = nullptr;
    std::string list;
    for (const auto& s : streams) {
      if (s.type_id == "EVTS" && (!ev || s.id < ev->id)) ev = &s;
      list += (list.empty() ? "" : " ") + std::to_string(s.id) + ":" + s.type_id + "(" +
              s.output_name + ")";
    }
    if (!ev)
      throw FormatError(file, at_byte(xml_at),
                        "no event stream: the infoNode names no stream with typeIdentifier EVTS"
                        " (streams: " +
                            (list.empty() ? std::string("none") : list) + ")");
    stream_id_ = ev->id;
    for (const auto& st : streams) declared_.insert(st.id);
    declared_list_ = list;

    info_.path = file;
    info_.format = Format::Aedat4;
    const Geometry hg{parse_size_attr(ev->info, "sizeX", file, xml_at),
                      parse_size_attr(ev->info, "sizeY", file, xml_at)};
    if (o.geometry.known()) {
      info_.geometry = o.geometry;
      info_.metadata["geometry_source"] = "--geometry";
    } else {
      info_.geometry = hg.known() ? hg : Geometry{};
      info_.metadata["geometry_source"] = hg.known() ? "header" : "unknown";
    }
    for (const char* k : {"source", "tsOffset"}) {
      auto it = ev->info.find(k);
      if (it != ev->info.end()) info_.metadata[k] = it->second;
    }
    info_.metadata["compression"] = compression_name(compression_);
    info_.metadata["stream_id"] = std::to_string(stream_id_);
    info_.metadata["streams"] = list;
    // Without a geometry the coordinates are bounded by int16 (negative ones are rejected).
    w_ = info_.geometry.known() ? unsigned(info_.geometry.width) : 32768u;
    h_ = info_.geometry.known() ? unsigned(info_.geometry.height) : 32768u;
  }

  const StreamInfo& info() const override { return info_; }
  double progress() const override {
    if (end_ == ByteSource::kUnknownSize) return -1.0;  // a stream without a table
    return end_ ? double(pos_) / double(end_) : 1.0;
  }

  void decode(EventBuffer& out, size_t max_events) override {
    size_t n = 0;
    while (n < max_events) {
      if (next_ == count_ && !next_packet()) break;
      const size_t k = std::min(count_ - next_, max_events - n);
      out.x.resize(n + k);
      out.y.resize(n + k);
      out.t.resize(n + k);
      out.p.resize(n + k);
      uint16_t* ox = out.x.data() + n;
      uint16_t* oy = out.y.data() + n;
      int64_t* ot = out.t.data() + n;
      uint8_t* op = out.p.data() + n;
      const fb::Event* e = events_ + next_;
      for (size_t i = 0; i < k; ++i) {
        const uint16_t x = uint16_t(e[i].x()), y = uint16_t(e[i].y());
        if (x >= w_ || y >= h_) outside(e[i], next_ + i);
        ox[i] = x;
        oy[i] = y;
        ot[i] = e[i].timestamp();
        op[i] = e[i].polarity() ? 1 : 0;
      }
      next_ += k;
      n += k;
    }
  }

 private:
  [[noreturn]] void outside(const fb::Event& e, size_t index) const {
    if (e.x() < 0 || e.y() < 0)
      throw FormatError(src_->name(), at_byte(body_at_),
                        "event " + std::to_string(index) +
                            " of the packet has negative (x, y) = (" + std::to_string(e.x()) +
                            ", " + std::to_string(e.y()) + "), expected 0 <= x, y");
    throw_outside_geometry(src_->name(), body_at_, unsigned(e.x()), unsigned(e.y()),
                           {int(w_), int(h_)});
  }

  /// Loads the next packet of the event stream; false at the end of the packets.
  bool next_packet() {
    const std::string& file = src_->name();
    next_ = count_ = 0;
    events_ = nullptr;
    while (pos_ < end_) {
      uint8_t ph[8];
      const size_t got = src_->read_at(pos_, ph, 8);
      if (got == 0 && end_ == ByteSource::kUnknownSize) break;  // a stream's end
      if (got != 8)
        throw FormatError(
            file, at_byte(pos_),
            "truncated file: expected an 8-byte packet header, the file ends at byte " +
                std::to_string(pos_ + got));
      const int32_t sid = load_le<int32_t>(ph);
      const int32_t size = load_le<int32_t>(ph + 4);
      if (size < 0)
        throw FormatError(file, at_byte(pos_ + 4),
                          "negative packet size " + std::to_string(size) + " (stream " +
                              std::to_string(sid) + ")");
      const uint64_t body = pos_ + 8, next = body + uint64_t(size);
      if (next > file_size_)
        throw FormatError(file, at_byte(pos_),
                          "truncated file: packet of stream " + std::to_string(sid) + " with " +
                              std::to_string(size) + " bytes runs past the end of the file (" +
                              std::to_string(file_size_) + " bytes)");
      if (next > end_)
        throw FormatError(file, at_byte(pos_),
                          "packet of stream " + std::to_string(sid) + " with " +
                              std::to_string(size) + " bytes runs into the data table at byte " +
                              std::to_string(end_));
      pos_ = next;
      if (sid != stream_id_) {
        // IMUS, TRIG, FRME, other event streams: skipped. A stream the infoNode does not
        // declare means a damaged file or a misread header: an error, not silently 0 events.
        if (!declared_.count(sid))
          throw FormatError(
              file, at_byte(body - 8),
              "packet of stream " + std::to_string(sid) +
                  ", which the infoNode does not declare (streams: " + declared_list_ + ")");
        continue;
      }
      size_t len = size_t(size);
      if (compression_ == fb::CompressionType_NONE) {
        if (raw_.size() < len) raw_.resize(len);
        src_->read_exact(body, raw_.data(), len, "packet body");
      } else {
        comp_.resize(len);
        src_->read_exact(body, comp_.data(), len, "packet body");
        len = dec_.run(compression_, comp_.data(), len, raw_, file, body);
      }
      const fb::EventPacket* pk =
          verified_root<fb::EventPacket>(raw_.data(), len, "EVTS", "event packet", file, body);
      body_at_ = body;
      const auto* elems = pk->elements();
      if (!elems || elems->size() == 0) continue;
      events_ = reinterpret_cast<const fb::Event*>(elems->Data());
      count_ = elems->size();
      return true;
    }
    if (has_table_ && end_ >= file_size_)
      throw FormatError(src_->name(), at_byte(end_),
                        "truncated file: the data table at byte " + std::to_string(end_) +
                            " is missing (the file ends at byte " + std::to_string(file_size_) +
                            ")");
    return false;
  }

  std::unique_ptr<ByteSource> src_;
  StreamInfo info_;
  uint64_t file_size_ = 0, pos_ = 0, end_ = 0, body_at_ = 0;
  int compression_ = 0;
  bool has_table_ = false;
  int32_t stream_id_ = 0;
  std::set<int32_t> declared_;  // every stream id of the infoNode
  std::string declared_list_;
  unsigned w_ = 0, h_ = 0;
  Decompressor dec_;
  std::vector<uint8_t> comp_, raw_;
  const fb::Event* events_ = nullptr;  // into raw_
  size_t count_ = 0, next_ = 0;
};

// ---------------------------------------------------------------------------------------------

class Aedat4Writer final : public EventWriter {
 public:
  Aedat4Writer(const std::string& path, const Geometry& g, int compression)
      : g_(check_geometry(path, g)), compression_(compression), out_(path) {
    if (compression < fb::CompressionType_MIN || compression > fb::CompressionType_MAX)
      throw std::invalid_argument(path + ": unknown AEDAT 4 compression " +
                                  std::to_string(compression));
    xml_ = info_xml();
    const auto h = header(-1);
    header_size_ = h.size();
    out_.write(kMagic, kMagicLen);
    out_.write(h.data(), h.size());
    pending_.reserve(kPacketEvents);
  }
  ~Aedat4Writer() override {
    if (zstd_) ZSTD_freeCCtx(zstd_);
  }

  void write(const EventBuffer& ev) override {
    if (closed_) throw std::logic_error(out_.path() + ": write after close");
    const size_t n = ev.size();
    if (ev.x.size() != n || ev.y.size() != n || ev.p.size() != n)
      throw std::invalid_argument(out_.path() + ": event columns of different sizes");
    for (size_t i = 0; i < n; ++i)  // the whole chunk first: a rejected chunk writes nothing
      if (ev.x[i] >= g_.width || ev.y[i] >= g_.height)
        throw std::invalid_argument(
            out_.path() + ": event " + std::to_string(written_ + i) + " at (" +
            std::to_string(ev.x[i]) + ", " + std::to_string(ev.y[i]) + ") outside the " +
            std::to_string(g_.width) + "x" + std::to_string(g_.height) + " geometry");
    for (size_t i = 0; i < n; ++i) {
      pending_.emplace_back(ev.t[i], int16_t(ev.x[i]), int16_t(ev.y[i]), ev.p[i] != 0);
      if (pending_.size() == kPacketEvents) flush();
    }
    written_ += n;
    if (out_.is_stream()) flush();  // a packet per write: downstream sees every chunk
  }

  void close() override {
    if (closed_) return;
    flush();
    if (out_.is_stream()) {  // no data table (dataTablePosition stays -1, as live DV streams)
      out_.commit();
      closed_ = true;
      return;
    }
    // Data table (no packet header, compressed like the packets).
    const int64_t dtp = int64_t(out_.tell());
    fbb_.Clear();
    fbb_.ForceDefaults(true);
    std::vector<flatbuffers::Offset<fb::FileDataDefinition>> defs;
    defs.reserve(table_.size());
    for (const auto& t : table_) {
      const fb::PacketHeader ph(t.stream_id, t.size);
      defs.push_back(
          fb::CreateFileDataDefinition(fbb_, t.body_offset, &ph, t.count, t.t_first, t.t_last));
    }
    fbb_.FinishSizePrefixed(fb::CreateFileDataTable(fbb_, fbb_.CreateVector(defs)), "FTAB");
    const auto& tab = compress(fbb_.GetBufferPointer(), fbb_.GetSize());
    out_.write(tab.data(), tab.size());
    const auto h = header(dtp);
    if (h.size() != header_size_)
      throw std::logic_error(out_.path() + ": AEDAT 4 header size changed when patching");
    out_.pwrite(kHeaderStart, h.data(), h.size());
    out_.commit();
    closed_ = true;
  }

 private:
  struct TableEntry {
    int64_t body_offset;
    int32_t stream_id, size;
    int64_t count, t_first, t_last;
  };

  static Geometry check_geometry(const std::string& path, const Geometry& g) {
    if (!g.known() || g.width > 32768 || g.height > 32768)
      throw std::invalid_argument(path +
                                  ": AEDAT 4 needs a known geometry of at most 32768x32768"
                                  " (int16 coordinates), got " +
                                  std::to_string(g.width) + "x" + std::to_string(g.height));
    return g;
  }

  std::string info_xml() const {
    const char* c = compression_name(compression_);
    std::string s;
    s += "<dv version=\"2.0\">\n";
    s += "    <node name=\"outInfo\" path=\"/mainloop/Recorder/outInfo/\">\n";
    s += "        <node name=\"0\" path=\"/mainloop/Recorder/outInfo/0/\">\n";
    s += "            <attr key=\"compression\" type=\"string\">" + std::string(c) + "</attr>\n";
    s += "            <attr key=\"originalModuleName\" type=\"string\">premamba</attr>\n";
    s += "            <attr key=\"originalOutputName\" type=\"string\">events</attr>\n";
    s += "            <attr key=\"typeDescription\" type=\"string\">Array of events (polarity "
         "ON/OFF).</attr>\n";
    s += "            <attr key=\"typeIdentifier\" type=\"string\">EVTS</attr>\n";
    s += "            <node name=\"info\" path=\"/mainloop/Recorder/outInfo/0/info/\">\n";
    s += "                <attr key=\"sizeX\" type=\"int\">" + std::to_string(g_.width) +
         "</attr>\n";
    s += "                <attr key=\"sizeY\" type=\"int\">" + std::to_string(g_.height) +
         "</attr>\n";
    s += "                <attr key=\"source\" type=\"string\">premamba</attr>\n";
    s += "                <attr key=\"tsOffset\" type=\"long\">0</attr>\n";
    s += "            </node>\n";
    s += "        </node>\n";
    s += "    </node>\n";
    s += "</dv>\n";
    return s;
  }

  std::vector<uint8_t> header(int64_t dtp) {
    flatbuffers::FlatBufferBuilder b(4096);
    b.ForceDefaults(true);  // always store dataTablePosition: same size before and after patching
    const auto xml = b.CreateString(xml_);
    b.FinishSizePrefixed(fb::CreateIOHeader(b, fb::CompressionType(compression_), dtp, xml),
                         "IOHE");
    return {b.GetBufferPointer(), b.GetBufferPointer() + b.GetSize()};
  }

  void flush() {
    if (pending_.empty()) return;
    fbb_.Clear();
    fbb_.FinishSizePrefixed(
        fb::CreateEventPacket(fbb_, fbb_.CreateVectorOfStructs(pending_.data(), pending_.size())),
        "EVTS");
    const auto& body = compress(fbb_.GetBufferPointer(), fbb_.GetSize());
    if (body.size() > size_t(std::numeric_limits<int32_t>::max()))
      throw std::length_error(out_.path() + ": AEDAT 4 packet too large");
    uint8_t ph[8];
    const int32_t sid = 0, size = int32_t(body.size());
    std::memcpy(ph, &sid, 4);
    std::memcpy(ph + 4, &size, 4);
    const int64_t body_at = int64_t(out_.tell()) + 8;
    out_.write(ph, 8);
    out_.write(body.data(), body.size());
    table_.push_back({body_at, sid, size, int64_t(pending_.size()), pending_.front().timestamp(),
                      pending_.back().timestamp()});
    pending_.clear();
  }

  /// Compressed copy of [src, src + n) in the file's compression.
  const std::vector<uint8_t>& compress(const uint8_t* src, size_t n) {
    switch (compression_) {
      case fb::CompressionType_NONE: cbuf_.assign(src, src + n); break;
      case fb::CompressionType_LZ4:
      case fb::CompressionType_LZ4_HIGH: {
        LZ4F_preferences_t prefs;
        std::memset(&prefs, 0, sizeof prefs);
        prefs.frameInfo.contentSize = n;
        prefs.frameInfo.contentChecksumFlag = LZ4F_contentChecksumEnabled;
        prefs.compressionLevel =
            compression_ == fb::CompressionType_LZ4_HIGH ? LZ4HC_CLEVEL_DEFAULT : 0;
        cbuf_.resize(LZ4F_compressFrameBound(n, &prefs));
        const size_t r = LZ4F_compressFrame(cbuf_.data(), cbuf_.size(), src, n, &prefs);
        if (LZ4F_isError(r))
          throw std::runtime_error(out_.path() +
                                   ": LZ4 compression failed: " + LZ4F_getErrorName(r));
        cbuf_.resize(r);
        break;
      }
      case fb::CompressionType_ZSTD:
      case fb::CompressionType_ZSTD_HIGH: {
        if (!zstd_ && !(zstd_ = ZSTD_createCCtx())) throw std::bad_alloc();
        cbuf_.resize(ZSTD_compressBound(n));
        const int level = compression_ == fb::CompressionType_ZSTD_HIGH ? 19 : ZSTD_CLEVEL_DEFAULT;
        ZSTD_CCtx_reset(zstd_, ZSTD_reset_session_and_parameters);
        ZSTD_CCtx_setParameter(zstd_, ZSTD_c_compressionLevel, level);
        ZSTD_CCtx_setParameter(zstd_, ZSTD_c_checksumFlag, 1);  // corruption is detected
        const size_t r = ZSTD_compress2(zstd_, cbuf_.data(), cbuf_.size(), src, n);
        if (ZSTD_isError(r))
          throw std::runtime_error(out_.path() +
                                   ": ZSTD compression failed: " + ZSTD_getErrorName(r));
        cbuf_.resize(r);
        break;
      }
    }
    return cbuf_;
  }

  Geometry g_;
  int compression_;
  AtomicFile out_;
  std::string xml_;
  size_t header_size_ = 0;
  flatbuffers::FlatBufferBuilder fbb_{size_t(kPacketEvents) * 16 + 1024};
  std::vector<fb::Event> pending_;
  std::vector<TableEntry> table_;
  std::vector<uint8_t> cbuf_;
  ZSTD_CCtx* zstd_ = nullptr;
  size_t written_ = 0;
  bool closed_ = false;
};

}  // namespace

std::unique_ptr<EventReader> make_aedat4_reader(std::unique_ptr<ByteSource> src,
                                                const ReadOptions& o) {
  return std::make_unique<Aedat4Reader>(std::move(src), o);
}

/// Writer with an explicit compression (0 NONE, 1 LZ4, 2 LZ4_HIGH, 3 ZSTD, 4 ZSTD_HIGH).
std::unique_ptr<EventWriter> make_aedat4_writer_with_compression(const std::string& path,
                                                                 const Geometry& g,
                                                                 int compression) {
  return std::make_unique<Aedat4Writer>(path, g, compression);
}

std::unique_ptr<EventWriter> make_aedat4_writer(const std::string& path, const Geometry& g,
                                                const WriteOptions& o) {
  if (o.aedat4_compression < 0 || o.aedat4_compression > 4)
    throw std::invalid_argument(path + ": AEDAT 4 compression " +
                                std::to_string(o.aedat4_compression) +
                                " (expected 0 none, 1 lz4, 2 lz4-high, 3 zstd, 4 zstd-high)");
  return make_aedat4_writer_with_compression(path, g, o.aedat4_compression);
}

}  // namespace premamba::io
