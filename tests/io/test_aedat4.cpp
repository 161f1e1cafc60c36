// iniVation AEDAT 4.0: the real DVXplorer recording of ../shared/data/real, chunked reading,
// round trips through our writer with every compression, and malformed input.
#include <zstd.h>

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>

#include "premamba/error.hpp"
#include "premamba/io.hpp"
#include "test_support.hpp"

namespace premamba::io {
// src/io/aedat4.cpp: writer with an explicit compression (0 NONE, 1 LZ4, 2 LZ4_HIGH, 3 ZSTD,
// 4 ZSTD_HIGH); WriteOptions has no field for it, the public factory writes LZ4.
std::unique_ptr<EventWriter> make_aedat4_writer_with_compression(const std::string& path,
                                                                 const Geometry& g,
                                                                 int compression);
}  // namespace premamba::io

using namespace premamba;
using namespace premamba::testing;

namespace {

constexpr int kNone = 0, kLz4 = 1, kLz4High = 2, kZstd = 3, kZstdHigh = 4;

template <typename T>
T get(const std::vector<uint8_t>& b, size_t at) {
  T v;
  std::memcpy(&v, b.data() + at, sizeof v);
  return v;
}
template <typename T>
void put(std::vector<uint8_t>& b, size_t at, T v) {
  std::memcpy(b.data() + at, &v, sizeof v);
}

// A second, independent look at the container, written against the byte layout only (no
// flatbuffers library): the IOHeader table's fields and the chain of 8-byte packet headers.
struct Layout {
  uint32_t header_size = 0;   // bytes 14..17
  size_t compression_at = 0;  // absolute offset of the compression field (0: absent)
  size_t table_pos_at = 0;    // absolute offset of dataTablePosition (0: absent)
  int32_t compression = 0;
  int64_t data_table = -1;
  uint64_t first_packet = 0;                          // 18 + header_size
  uint64_t packets_end = 0;                           // where the packet walk stopped
  std::map<int32_t, size_t> packets;                  // stream id -> packet count
  std::vector<std::pair<uint64_t, int32_t>> headers;  // (header offset, stream id)
};

Layout walk(const std::vector<uint8_t>& b) {
  Layout l;
  l.header_size = get<uint32_t>(b, 14);
  const size_t base = 18;  // flatbuffer offsets count from after the size prefix
  const size_t root = base + get<uint32_t>(b, base);
  const size_t vt = size_t(int64_t(root) - get<int32_t>(b, root));
  const uint16_t vsize = get<uint16_t>(b, vt);
  auto field = [&](int k) -> size_t {
    if (4u + 2u * unsigned(k) >= vsize) return 0;
    const uint16_t off = get<uint16_t>(b, vt + 4 + 2 * k);
    return off ? root + off : 0;
  };
  l.compression_at = field(0);
  l.table_pos_at = field(1);
  if (l.compression_at) l.compression = get<int32_t>(b, l.compression_at);
  if (l.table_pos_at) l.data_table = get<int64_t>(b, l.table_pos_at);
  l.first_packet = 18 + l.header_size;
  const uint64_t end = l.data_table >= 0 ? uint64_t(l.data_table) : b.size();
  uint64_t pos = l.first_packet;
  while (pos + 8 <= end) {
    const int32_t sid = get<int32_t>(b, pos);
    const int32_t size = get<int32_t>(b, pos + 4);
    l.headers.emplace_back(pos, sid);
    ++l.packets[sid];
    pos += 8 + uint64_t(size);
  }
  l.packets_end = pos;
  return l;
}

std::string chunked_read_error(const std::string& path, size_t chunk = size_t(1) << 20) {
  ReadOptions o;
  o.chunk_events = chunk;
  return read_error(path, o);
}

void replace_once(std::vector<uint8_t>& b, const std::string& from, const std::string& to) {
  ASSERT_EQ(from.size(), to.size());
  auto it = std::search(b.begin(), b.end(), from.begin(), from.end());
  ASSERT_NE(it, b.end()) << from;
  std::copy(to.begin(), to.end(), it);
}

void write_with(const std::string& path, const EventBuffer& ev, int compression,
                size_t chunk = 5000) {
  auto w = io::make_aedat4_writer_with_compression(path, ev.geometry, compression);
  for (size_t i = 0; i < ev.size(); i += chunk)
    w->write(ev.slice(i, std::min(ev.size(), i + chunk)));
  w->close();
}

const std::string kReal = "dvxplorer_320x240.aedat4";

}  // namespace

// Reference numbers for dvxplorer_320x240.aedat4, established outside this code base by a small
// Python script (standard library only, every packet body piped through the `lz4 -d` command-line
// tool, the flatbuffer tables read by hand from their vtables): IOHeader compression 1 (LZ4),
// dataTablePosition 945243, 118 packets (59 of stream 0 "EVTS", 59 of stream 2 "IMUS"; stream 3
// "TRIG" is declared in the infoNode but has no packets), 111954 events, 55023 ON and 56931 OFF,
// first event (t 1605537493718345, x 154, y 204, OFF), last (t 1605537494308262, x 88, y 237, ON),
// time-sorted, sum of x 18342405, sum of y 15105898; the data table ("FTAB") has 118 entries.
TEST(Aedat4Real, DecodesDvxplorerRecording) {
  ASSERT_TRUE(std::filesystem::exists(real_data(kReal)))
      << "missing shared data " << real_data(kReal);
  EXPECT_EQ(detect_format(real_data(kReal)), Format::Aedat4);
  const EventBuffer ev = read_events(real_data(kReal));
  EXPECT_EQ(ev.geometry, (Geometry{320, 240}));
  ASSERT_EQ(ev.size(), 111954u);
  EventStats st;
  st.add(ev);
  EXPECT_EQ(st.on, 55023u);
  EXPECT_EQ(st.off, 56931u);
  EXPECT_EQ(st.t_first, 1605537493718345);
  EXPECT_EQ(st.t_last, 1605537494308262);
  EXPECT_TRUE(st.time_sorted);
  EXPECT_EQ(ev.x.front(), 154);
  EXPECT_EQ(ev.y.front(), 204);
  EXPECT_EQ(ev.p.front(), 0);
  EXPECT_EQ(ev.x.back(), 88);
  EXPECT_EQ(ev.y.back(), 237);
  EXPECT_EQ(ev.p.back(), 1);
  uint64_t sx = 0, sy = 0;
  for (size_t i = 0; i < ev.size(); ++i) {
    sx += ev.x[i];
    sy += ev.y[i];
  }
  EXPECT_EQ(sx, 18342405u);
  EXPECT_EQ(sy, 15105898u);
  EXPECT_FALSE(ev.has_labels());
  // Every event, in order (issue 14, item 24: aggregates alone miss a swapped or shifted event):
  // FNV-1a 64 over the packed records (t <i8, x <i2, y <i2, p u1) of the EVTS packets, and a few
  // events by index, from a second hand-written decoder (Python standard library + the `lz4`
  // tool, flatbuffer vtables read by hand; the script is described in docs/hostile_input.md).
  uint64_t fnv = 0xcbf29ce484222325ull;
  for (size_t i = 0; i < ev.size(); ++i) {
    uint8_t rec[13];
    const int16_t x = int16_t(ev.x[i]), y = int16_t(ev.y[i]);
    std::memcpy(rec, &ev.t[i], 8);
    std::memcpy(rec + 8, &x, 2);
    std::memcpy(rec + 10, &y, 2);
    rec[12] = ev.p[i];
    for (uint8_t c : rec) fnv = (fnv ^ c) * 0x100000001b3ull;
  }
  EXPECT_EQ(fnv, 0x6aa4096c070f0559ull);
  const struct {
    size_t i;
    int64_t t;
    uint16_t x, y;
    uint8_t p;
  } spots[] = {{1, 1605537493718348, 149, 206, 0},
               {1000, 1605537493728966, 208, 221, 0},
               {50000, 1605537493968065, 222, 62, 1}};
  for (const auto& s : spots) {
    EXPECT_EQ(ev.t[s.i], s.t) << s.i;
    EXPECT_EQ(ev.x[s.i], s.x) << s.i;
    EXPECT_EQ(ev.y[s.i], s.y) << s.i;
    EXPECT_EQ(ev.p[s.i], s.p) << s.i;
  }
}

TEST(Aedat4Real, StreamInfoAndMetadata) {
  auto r = open_reader(real_data(kReal));
  const StreamInfo& info = r->info();
  EXPECT_EQ(info.format, Format::Aedat4);
  EXPECT_EQ(info.geometry, (Geometry{320, 240}));
  EXPECT_EQ(info.metadata.at("source"), "DVXplorer_DXB00010");
  EXPECT_EQ(info.metadata.at("tsOffset"), "1605507430438338");
  EXPECT_EQ(info.metadata.at("compression"), "LZ4");
  EXPECT_EQ(info.metadata.at("stream_id"), "0");
  EXPECT_EQ(info.metadata.at("streams"), "0:EVTS(events) 2:IMUS(imu) 3:TRIG(triggers)");
  EXPECT_EQ(info.metadata.at("geometry_source"), "header");
}

TEST(Aedat4Real, PacketWalkMatchesTheReference) {
  // The C++ twin of the Python walk: the IMUS packets interleave with the events and must be
  // skipped by their size; the walk ends exactly at the data table.
  const auto b = file_bytes(real_data(kReal));
  const Layout l = walk(b);
  EXPECT_EQ(l.header_size, 2316u);
  EXPECT_EQ(l.compression, kLz4);
  EXPECT_EQ(l.data_table, 945243);
  EXPECT_EQ(l.packets_end, 945243u);
  EXPECT_EQ(l.packets, (std::map<int32_t, size_t>{{0, 59}, {2, 59}}));
  EXPECT_EQ(l.headers.at(0), (std::pair<uint64_t, int32_t>{2334, 0}));
  EXPECT_EQ(l.headers.at(1), (std::pair<uint64_t, int32_t>{10291, 2}));
}

TEST(Aedat4Real, ChunkedReadEqualsWholeRead) {
  const EventBuffer whole = read_events(real_data(kReal));
  for (size_t max : {size_t(1), size_t(777), size_t(20000)}) {
    auto r = open_reader(real_data(kReal));
    EventBuffer all, chunk;
    size_t chunks = 0;
    while (r->read_chunk(chunk, max)) {
      ASSERT_LE(chunk.size(), max);
      ASSERT_EQ(chunk.geometry, (Geometry{320, 240}));
      all.append(chunk);
      ++chunks;
    }
    EXPECT_TRUE(chunk.empty());
    EXPECT_FALSE(r->read_chunk(chunk, max));
    EXPECT_GE(chunks, (whole.size() + max - 1) / max);
    expect_same_events(all, whole);
  }
}

TEST(Aedat4Real, GeometryOverride) {
  ReadOptions o;
  o.geometry = {640, 480};
  const EventBuffer ev = read_events(real_data(kReal), o);
  EXPECT_EQ(ev.geometry, (Geometry{640, 480}));
  EXPECT_EQ(ev.size(), 111954u);
  o.geometry = {100, 100};  // smaller than the events: an error naming the packet
  const std::string err = [&] {
    try {
      read_events(real_data(kReal), o);
    } catch (const FormatError& e) {
      return std::string(e.what());
    }
    return std::string();
  }();
  EXPECT_NE(err.find("outside the 100x100 geometry"), std::string::npos) << err;
  EXPECT_NE(err.find("byte 2342"), std::string::npos) << err;
}

class Aedat4RoundTrip : public ::testing::TestWithParam<int> {};

TEST_P(Aedat4RoundTrip, WriterOutputDecodesToTheSameEvents) {
  TempDir dir;
  const int compression = GetParam();
  EventBuffer ev = random_events(70000, 346, 260, 11);
  ev.t[100] = -5;  // int64 timestamps, kept as they are (not necessarily sorted)
  ev.t[50000] += int64_t(1) << 40;
  const std::string path = dir.file("out.aedat4");
  write_with(path, ev, compression);
  EXPECT_EQ(detect_format(path), Format::Aedat4);
  auto r = open_reader(path);
  const char* names[] = {"NONE", "LZ4", "LZ4_HIGH", "ZSTD", "ZSTD_HIGH"};
  EXPECT_EQ(r->info().metadata.at("compression"), names[compression]);
  EXPECT_EQ(r->info().geometry, (Geometry{346, 260}));
  const EventBuffer back = read_events(path);
  EXPECT_EQ(back.geometry, ev.geometry);
  expect_same_events(back, ev);

  // Layout: the header names the data table, which follows packets of at most 16384 events.
  const auto b = file_bytes(path);
  const Layout l = walk(b);
  EXPECT_EQ(l.compression, compression);
  ASSERT_GT(l.data_table, int64_t(l.first_packet));
  EXPECT_EQ(l.packets_end, uint64_t(l.data_table));
  EXPECT_LT(uint64_t(l.data_table), b.size());
  EXPECT_EQ(l.packets, (std::map<int32_t, size_t>{{0, (70000 + 16383) / 16384}}));
  if (compression == kNone) {
    for (const auto& h : l.headers) {
      const uint64_t body = h.first + 8;
      EXPECT_EQ(std::string(b.begin() + body + 8, b.begin() + body + 12), "EVTS");
      EXPECT_EQ(uint64_t(get<uint32_t>(b, body)) + 4, uint64_t(get<int32_t>(b, h.first + 4)));
    }
    EXPECT_EQ(std::string(b.begin() + l.data_table + 8, b.begin() + l.data_table + 12), "FTAB");
  }
}

namespace {
std::string compression_test_name(const ::testing::TestParamInfo<int>& i) {
  static const char* const names[] = {"None", "Lz4", "Lz4High", "Zstd", "ZstdHigh"};
  return names[i.param];
}
}  // namespace

INSTANTIATE_TEST_SUITE_P(Aedat4Compressions, Aedat4RoundTrip,
                         ::testing::Values(kNone, kLz4, kLz4High, kZstd, kZstdHigh),
                         compression_test_name);

TEST(Aedat4Write, DefaultWriterIsLz4ViaExtension) {
  TempDir dir;
  const EventBuffer ev = random_events(20000, 640, 480, 3);
  write_events(dir.file("a.aedat4"), ev);
  auto r = open_reader(dir.file("a.aedat4"));
  EXPECT_EQ(r->info().metadata.at("compression"), "LZ4");
  EXPECT_EQ(r->info().metadata.at("streams"), "0:EVTS(events)");
  expect_same_events(read_events(dir.file("a.aedat4")), ev);
  EXPECT_EQ(walk(file_bytes(dir.file("a.aedat4"))).compression, kLz4);
}

TEST(Aedat4Write, EmptyStreamKeepsGeometry) {
  TempDir dir;
  auto w = open_writer(dir.file("e.aedat4"), {128, 64});
  w->close();
  const EventBuffer ev = read_events(dir.file("e.aedat4"));
  EXPECT_EQ(ev.size(), 0u);
  EXPECT_EQ(ev.geometry, (Geometry{128, 64}));
}

TEST(Aedat4Write, NeedsAKnownGeometry) {
  TempDir dir;
  EXPECT_THROW(open_writer(dir.file("g.aedat4"), Geometry{}), std::invalid_argument);
  EXPECT_THROW(open_writer(dir.file("g.aedat4"), Geometry{40000, 10}), std::invalid_argument);
  EXPECT_TRUE(std::filesystem::is_empty(dir.path()));
}

TEST(Aedat4Write, FailedWriteLeavesNoFile) {
  TempDir dir;
  const std::string path = dir.file("f.aedat4");
  {
    auto w = open_writer(path, {100, 100});
    EventBuffer ev = random_events(40000, 100, 100, 5);
    w->write(ev);  // two full packets are on disk (in the temporary) by now
    ev.x[10] = 100;
    EXPECT_THROW(w->write(ev), std::invalid_argument);
  }  // destroyed without close()
  EXPECT_FALSE(std::filesystem::exists(path));
  EXPECT_TRUE(std::filesystem::is_empty(dir.path()));
  {
    auto w = open_writer(path, {100, 100});
    w->write(random_events(100, 100, 100, 5));
  }
  EXPECT_TRUE(std::filesystem::is_empty(dir.path()));
}

TEST(Aedat4Malformed, WrongMagic) {
  TempDir dir;
  auto b = file_bytes(real_data(kReal));
  b[9] = '3';  // "#!AER-DAT3.0"
  put_bytes(dir.file("m.aedat4"), b);
  ReadOptions o;
  o.format = Format::Aedat4;
  try {
    read_events(dir.file("m.aedat4"), o);
    FAIL() << "no error";
  } catch (const FormatError& e) {
    EXPECT_EQ(e.where(), "byte 0");
    EXPECT_NE(e.message().find("magic"), std::string::npos) << e.what();
  }
}

TEST(Aedat4Malformed, TruncatedFile) {
  TempDir dir;
  const auto b = file_bytes(real_data(kReal));
  struct Cut {
    size_t at;
    const char* where;
  };
  // In the IOHeader, in the first EVTS packet's body, in an IMUS packet (skipped, but its size
  // runs past the end), in an EVTS packet header.
  for (const Cut& c : {Cut{200, "byte 14"}, Cut{2334 + 8 + 1000, "byte 2334"},
                       Cut{10291 + 100, "byte 10291"}, Cut{10682 + 4, "byte 10682"}}) {
    put_bytes(dir.file("t.aedat4"), std::vector<uint8_t>(b.begin(), b.begin() + c.at));
    const std::string err = chunked_read_error(dir.file("t.aedat4"));
    EXPECT_NE(err.find(c.where), std::string::npos) << c.at << ": " << err;
    EXPECT_NE(err.find("truncated"), std::string::npos) << c.at << ": " << err;
  }
  // Cut right before the data table: every packet is complete, the table is missing.
  put_bytes(dir.file("t.aedat4"), std::vector<uint8_t>(b.begin(), b.begin() + 945243));
  const std::string err = chunked_read_error(dir.file("t.aedat4"));
  EXPECT_NE(err.find("byte 945243"), std::string::npos) << err;
}

TEST(Aedat4Malformed, CorruptedCompressedPacket) {
  TempDir dir;
  {
    // The third packet (stream 0) of the real file: its LZ4 frame magic.
    auto b = file_bytes(real_data(kReal));
    b[10690] ^= 0xFF;
    put_bytes(dir.file("c.aedat4"), b);
    const std::string err = chunked_read_error(dir.file("c.aedat4"));
    EXPECT_NE(err.find("byte 10690"), std::string::npos) << err;
    EXPECT_NE(err.find("LZ4 decompression failed"), std::string::npos) << err;
  }
  // The middle of a frame of our own files (the writer enables the frames' content checksums).
  const EventBuffer ev = random_events(30000, 320, 240, 9);
  for (int c : {kLz4, kZstd}) {
    write_with(dir.file("w.aedat4"), ev, c);
    auto b = file_bytes(dir.file("w.aedat4"));
    const Layout l = walk(b);
    const uint64_t body = l.headers.at(0).first + 8;
    const int32_t size = get<int32_t>(b, l.headers.at(0).first + 4);
    for (int k = 0; k < 16; ++k) b[body + size_t(size) / 2 + k] ^= 0x5A;
    put_bytes(dir.file("w.aedat4"), b);
    const std::string err = chunked_read_error(dir.file("w.aedat4"));
    EXPECT_NE(err.find(c == kLz4 ? "LZ4 decompression failed" : "ZSTD decompression failed"),
              std::string::npos)
        << err;
    EXPECT_NE(err.find("byte "), std::string::npos) << err;
  }
}

TEST(Aedat4Malformed, WrongIdentifierAndBadFlatbuffer) {
  TempDir dir;
  const EventBuffer ev = random_events(20000, 320, 240, 4);
  write_with(dir.file("n.aedat4"), ev, kNone);
  const auto good = file_bytes(dir.file("n.aedat4"));
  const Layout l = walk(good);
  const uint64_t body2 = l.headers.at(1).first + 8;  // second packet's body
  {
    auto b = good;
    std::memcpy(b.data() + body2 + 8, "IMUS", 4);
    put_bytes(dir.file("id.aedat4"), b);
    const std::string err = chunked_read_error(dir.file("id.aedat4"));
    EXPECT_NE(err.find("byte " + std::to_string(body2)), std::string::npos) << err;
    EXPECT_NE(err.find("identifier 'IMUS', expected 'EVTS'"), std::string::npos) << err;
  }
  {
    auto b = good;
    put<uint32_t>(b, body2 + 4, 0x7FFFFFF0u);  // root offset far outside the buffer
    put_bytes(dir.file("v.aedat4"), b);
    const std::string err = chunked_read_error(dir.file("v.aedat4"));
    EXPECT_NE(err.find("byte " + std::to_string(body2)), std::string::npos) << err;
    EXPECT_NE(err.find("verification failed"), std::string::npos) << err;
  }
  {
    auto b = good;
    put<uint32_t>(b, body2, 5);  // size prefix too small
    put_bytes(dir.file("s.aedat4"), b);
    EXPECT_NE(chunked_read_error(dir.file("s.aedat4")).find("size prefix"), std::string::npos);
  }
  {
    auto b = good;
    put<int32_t>(b, l.headers.at(1).first + 4, -3);  // negative packet size
    put_bytes(dir.file("ns.aedat4"), b);
    const std::string err = chunked_read_error(dir.file("ns.aedat4"));
    EXPECT_NE(err.find("negative packet size"), std::string::npos) << err;
  }
  {
    auto b = good;
    std::memcpy(b.data() + 22, "IOHX", 4);  // IOHeader identifier
    put_bytes(dir.file("h.aedat4"), b);
    const std::string err = chunked_read_error(dir.file("h.aedat4"));
    EXPECT_NE(err.find("byte 14"), std::string::npos) << err;
    EXPECT_NE(err.find("expected 'IOHE'"), std::string::npos) << err;
  }
}

TEST(Aedat4Malformed, UnknownCompression) {
  TempDir dir;
  write_with(dir.file("n.aedat4"), random_events(100, 320, 240, 4), kNone);
  auto b = file_bytes(dir.file("n.aedat4"));
  const Layout l = walk(b);
  ASSERT_NE(l.compression_at, 0u);  // stored even though NONE is the default
  put<int32_t>(b, l.compression_at, 9);
  put_bytes(dir.file("u.aedat4"), b);
  const std::string err = chunked_read_error(dir.file("u.aedat4"));
  EXPECT_NE(err.find("unknown compression 9"), std::string::npos) << err;
  EXPECT_NE(err.find("byte 14"), std::string::npos) << err;
}

TEST(Aedat4Malformed, EventsOutsideTheGeometry) {
  TempDir dir;
  EventBuffer ev = random_events(1000, 640, 480, 4);
  ev.x[700] = 500;
  write_with(dir.file("n.aedat4"), ev, kLz4);
  auto b = file_bytes(dir.file("n.aedat4"));
  replace_once(b, ">640<", ">320<");  // sizeX in the infoNode
  put_bytes(dir.file("g.aedat4"), b);
  const std::string err = chunked_read_error(dir.file("g.aedat4"));
  EXPECT_NE(err.find("outside the 320x480 geometry"), std::string::npos) << err;
  EXPECT_NE(err.find("byte " + std::to_string(walk(b).headers.at(0).first + 8)), std::string::npos)
      << err;
}

TEST(Aedat4Malformed, InfoNodeProblems) {
  TempDir dir;
  write_with(dir.file("n.aedat4"), random_events(100, 320, 240, 4), kLz4);
  const auto good = file_bytes(dir.file("n.aedat4"));
  {
    // Attribute order and quoting may vary.
    auto b = good;
    replace_once(b, "<attr key=\"sizeX\" type=\"int\">", "<attr type='int' key='sizeX'>");
    put_bytes(dir.file("o.aedat4"), b);
    EXPECT_EQ(read_events(dir.file("o.aedat4")).geometry, (Geometry{320, 240}));
  }
  {
    auto b = good;
    replace_once(b, "EVTS</attr>", "EVTX</attr>");
    put_bytes(dir.file("x.aedat4"), b);
    const std::string err = chunked_read_error(dir.file("x.aedat4"));
    EXPECT_NE(err.find("no event stream"), std::string::npos) << err;
    EXPECT_NE(err.find("0:EVTX(events)"), std::string::npos) << err;
  }
  {
    auto b = good;
    replace_once(b, "</dv>", "</dx>");
    put_bytes(dir.file("d.aedat4"), b);
    const std::string err = chunked_read_error(dir.file("d.aedat4"));
    EXPECT_NE(err.find("malformed infoNode XML"), std::string::npos) << err;
    EXPECT_NE(err.find("byte "), std::string::npos) << err;
  }
  {
    auto b = good;
    replace_once(b, "\">320<", "\">3x0<");
    put_bytes(dir.file("s.aedat4"), b);
    EXPECT_NE(chunked_read_error(dir.file("s.aedat4")).find("sizeX = '3x0'"), std::string::npos);
  }
  {
    // Without sizeX/sizeY the geometry is unknown and read_events falls back to the extent.
    auto b = good;
    replace_once(b, "key=\"sizeX\"", "key=\"sizeQ\"");
    put_bytes(dir.file("q.aedat4"), b);
    auto r = open_reader(dir.file("q.aedat4"));
    EXPECT_FALSE(r->info().geometry.known());
    EXPECT_EQ(r->info().metadata.at("geometry_source"), "unknown");
  }
}

TEST(Aedat4Malformed, MemorySourceAndFuzzishInputsDoNotCrash) {
  // Every prefix of a small file and a sweep of single-byte corruptions: either events or a
  // FormatError, never anything else.
  TempDir dir;
  write_with(dir.file("n.aedat4"), random_events(300, 64, 64, 2), kLz4, 100);
  const auto good = file_bytes(dir.file("n.aedat4"));
  ReadOptions o;
  o.format = Format::Aedat4;
  auto try_read = [&](std::vector<uint8_t> bytes) {
    try {
      auto r = open_reader(memory_source("mem.aedat4", std::move(bytes)), o);
      EventBuffer chunk;
      while (r->read_chunk(chunk, 64)) {
      }
    } catch (const FormatError&) {
    }
  };
  for (size_t n = 0; n < good.size(); n += 7) try_read({good.begin(), good.begin() + n});
  for (size_t i = 0; i < good.size(); i += 3) {
    auto b = good;
    b[i] ^= 0xA5;
    try_read(b);
  }
}

namespace {
/// A zstd frame of `bytes` zeros (a few KB), without a content size in its header unless
/// `pledged`, padded with a skippable frame to exactly `size` bytes.
std::vector<uint8_t> zstd_bomb(size_t bytes, bool pledged, size_t size) {
  ZSTD_CCtx* c = ZSTD_createCCtx();
  ZSTD_CCtx_setParameter(c, ZSTD_c_compressionLevel, 1);
  ZSTD_CCtx_setParameter(c, ZSTD_c_contentSizeFlag, pledged ? 1 : 0);
  if (pledged) ZSTD_CCtx_setPledgedSrcSize(c, bytes);
  std::vector<uint8_t> zeros(1 << 20, 0), out(ZSTD_compressBound(1 << 20)), frame;
  for (size_t done = 0; done < bytes;) {
    const size_t n = std::min(zeros.size(), bytes - done);
    done += n;
    ZSTD_inBuffer in{zeros.data(), n, 0};
    const ZSTD_EndDirective mode = done == bytes ? ZSTD_e_end : ZSTD_e_continue;
    for (size_t left = 1; left != 0 && (in.pos < in.size || mode == ZSTD_e_end);) {
      ZSTD_outBuffer ob{out.data(), out.size(), 0};
      left = ZSTD_compressStream2(c, &ob, &in, mode);
      frame.insert(frame.end(), out.data(), out.data() + ob.pos);
      if (mode == ZSTD_e_continue && in.pos == in.size) break;
    }
  }
  ZSTD_freeCCtx(c);
  EXPECT_LE(frame.size() + 8, size) << "the packet is too small for the bomb";
  const uint32_t magic = 0x184D2A50, skip = uint32_t(size - frame.size() - 8);
  frame.resize(frame.size() + 8);
  std::memcpy(frame.data() + frame.size() - 8, &magic, 4);
  std::memcpy(frame.data() + frame.size() - 4, &skip, 4);
  frame.resize(size, 0);
  return frame;
}
}  // namespace

// Issue 14, item 1: a 133 KB zstd packet reached 3.3 GB of memory before its "more than 2 GiB"
// error, one without a content size 1.8 GB. Now a packet may decode to 256 MiB at most, checked
// while inflating, and a frame whose header says more is refused before anything is allocated.
TEST(Aedat4Malformed, DecompressionBombsStopAtTheDecodedPacketBound) {
  TempDir dir;
  const EventBuffer ev = random_events(16000, 320, 240, 12);  // one packet (16384 at most)
  write_with(dir.file("z.aedat4"), ev, kZstd, ev.size());
  const std::vector<uint8_t> clean = file_bytes(dir.file("z.aedat4"));
  const Layout l = walk(clean);
  ASSERT_EQ(l.headers.size(), 1u);
  const uint64_t body = l.headers[0].first + 8;
  const size_t size = size_t(get<int32_t>(clean, l.headers[0].first + 4));
  for (const bool pledged : {false, true}) {
    std::vector<uint8_t> b = clean;
    const std::vector<uint8_t> bomb = zstd_bomb(size_t(300) << 20, pledged, size);
    std::copy(bomb.begin(), bomb.end(), b.begin() + long(body));
    put_bytes(dir.file("bomb.aedat4"), b);
    const std::string err = read_error(dir.file("bomb.aedat4"));
    EXPECT_NE(err.find("more than 256 MiB"), std::string::npos) << err;
    EXPECT_NE(err.find("byte " + std::to_string(body)), std::string::npos) << err;
  }
}

// Item 13: a packet of a stream the infoNode does not declare was skipped: 0 events, exit 0.
TEST(Aedat4Malformed, APacketOfAnUndeclaredStreamIsAnError) {
  TempDir dir;
  const EventBuffer ev = random_events(3000, 320, 240, 13);
  write_with(dir.file("s.aedat4"), ev, kLz4);
  std::vector<uint8_t> b = file_bytes(dir.file("s.aedat4"));
  const Layout l = walk(b);
  ASSERT_FALSE(l.headers.empty());
  put<int32_t>(b, l.headers[0].first, 7);
  put_bytes(dir.file("s.aedat4"), b);
  const std::string err = read_error(dir.file("s.aedat4"));
  EXPECT_NE(err.find("packet of stream 7, which the infoNode does not declare"), std::string::npos)
      << err;
}
