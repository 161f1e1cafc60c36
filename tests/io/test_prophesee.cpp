// Prophesee RAW (EVT2, EVT3) and DAT: decoding the real recordings of ../shared/data/real against
// their decoded references, round trips through our writers, and malformed input.
#include <algorithm>
#include <filesystem>
#include <fstream>

#include "io/io_internal.hpp"
#include "premamba/error.hpp"
#include "premamba/io.hpp"
#include "test_support.hpp"

namespace premamba {
EventBuffer load_reference_npy(const std::string& path);
}

namespace premamba::io {
EventBuffer parse_npy_events(const std::vector<uint8_t>& bytes, const std::string& file);
}

namespace premamba {
EventBuffer load_reference_npy(const std::string& path) {
  auto src = open_file_source(path);
  return io::parse_npy_events(io::slurp(*src), path);
}
}  // namespace premamba

using namespace premamba;
using namespace premamba::testing;

namespace {

void expect_matches_reference(const std::string& file, const std::string& ref, Geometry expect_geom,
                              Format expect_format, ReadOptions ro = {}) {
  ASSERT_TRUE(std::filesystem::exists(real_data(file)))
      << "missing shared data " << real_data(file);
  EXPECT_EQ(detect_format(real_data(file)), expect_format);
  const EventBuffer got = read_events(real_data(file), ro);
  const EventBuffer want = load_reference_npy(real_data(ref));
  EXPECT_EQ(got.geometry, expect_geom);
  ASSERT_GT(want.size(), 0u);
  expect_same_events(got, want);
}

}  // namespace

// The reference .npy files were decoded by expelliarmus (its dtype t<i8, x<i2, y<i2, p|u1 and its
// timestamps): with that time rule every field of every event matches.
ReadOptions expelliarmus_rule() {
  ReadOptions ro;
  ro.evt3_time_rule = Evt3TimeRule::Expelliarmus;
  return ro;
}

TEST(Evt3, MatchesReferencePedestrians) {
  expect_matches_reference("evt3_pedestrians.raw", "evt3_pedestrians.npy", {1280, 720},
                           Format::Evt3, expelliarmus_rule());
}

TEST(Evt3, MatchesReference1280x720) {
  expect_matches_reference("evt3_1280x720.raw", "evt3_1280x720.npy", {1280, 720}, Format::Evt3,
                           expelliarmus_rule());
}

// With Prophesee's own rule (the default) x, y, p and order are the same, and the timestamps
// differ from the reference by exactly 4096 us per backwards step of TIME_LOW (the double count
// of expelliarmus). Time then runs continuously across TIME_HIGH steps: no event is more than
// 4096 us after its predecessor, whereas the reference jumps by ~4096 us at every step.
TEST(Evt3, OpenEbRuleDiffersFromReferenceOnlyByTheDoubleCount) {
  for (const char* name : {"evt3_pedestrians", "evt3_1280x720"}) {
    const EventBuffer spec = read_events(real_data(std::string(name) + ".raw"));
    const EventBuffer ref = load_reference_npy(real_data(std::string(name) + ".npy"));
    ASSERT_EQ(spec.size(), ref.size());
    int64_t max_gap_spec = 0, max_gap_ref = 0;
    for (size_t i = 0; i < spec.size(); ++i) {
      ASSERT_EQ(spec.x[i], ref.x[i]);
      ASSERT_EQ(spec.y[i], ref.y[i]);
      ASSERT_EQ(spec.p[i], ref.p[i]);
      ASSERT_EQ((ref.t[i] - spec.t[i]) % 4096, 0) << name << " event " << i;
      ASSERT_GE(ref.t[i], spec.t[i]);
      if (i) {
        max_gap_spec = std::max(max_gap_spec, spec.t[i] - spec.t[i - 1]);
        max_gap_ref = std::max(max_gap_ref, ref.t[i] - ref.t[i - 1]);
      }
    }
    EXPECT_EQ(spec.t.front(), ref.t.front());
    EXPECT_GT(ref.t.back() - spec.t.back(), 4096 * 10);
    EXPECT_TRUE(spec.is_time_sorted());
    EXPECT_LT(max_gap_spec, max_gap_ref) << name;
  }
}

TEST(Dat, MatchesReferenceNcars) {
  // N-Cars .dat has no geometry in its header: the events' extent stands in.
  expect_matches_reference("ncars_sample.dat", "ncars_sample.npy", {54, 61}, Format::Dat);
}

TEST(Evt3, ChunkedReadEqualsWholeRead) {
  const EventBuffer whole = read_events(real_data("evt3_1280x720.raw"));
  auto r = open_reader(real_data("evt3_1280x720.raw"));
  EventBuffer all, chunk;
  size_t chunks = 0;
  while (r->read_chunk(chunk, 777)) {
    EXPECT_LE(chunk.size(), 777u);
    all.append(chunk);
    ++chunks;
  }
  EXPECT_GT(chunks, whole.size() / 777);
  expect_same_events(all, whole);
}

class RawRoundTrip : public ::testing::TestWithParam<std::string> {};

TEST_P(RawRoundTrip, WriterOutputDecodesToTheSameEvents) {
  TempDir dir;
  const std::string ext = GetParam();
  EventBuffer ev = random_events(50000, 1280, 720, 7);
  // Large gaps (beyond the 24-bit EVT3 and 32-bit DAT wraps) must survive.
  for (size_t i = 20000; i < ev.size(); ++i) ev.t[i] += int64_t(40) * 1000000;
  // .dat stores 32-bit time: a wrap is recovered when one step is below 2^31 us (35 min).
  const int64_t big = ext == ".dat" ? 2000 : 5000;
  for (size_t i = 30000; i < ev.size(); ++i) ev.t[i] += big * 1000000;
  for (size_t i = 40000; i < ev.size(); ++i) ev.t[i] += big * 1000000;
  const std::string path = dir.file("out" + ext);
  WriteOptions wo;
  if (ext == ".evt2.raw") wo.format = Format::Evt2;
  write_events(path, ev, wo);
  EXPECT_EQ(detect_format(path), ext == ".evt2.raw" ? Format::Evt2
                                 : ext == ".raw"    ? Format::Evt3
                                                    : Format::Dat);
  const EventBuffer back = read_events(path);
  EXPECT_EQ(back.geometry, ev.geometry);
  expect_same_events(back, ev);
}

INSTANTIATE_TEST_SUITE_P(Formats, RawRoundTrip, ::testing::Values(".raw", ".evt2.raw", ".dat"));

TEST(Evt3, EncoderUsesVectorWords) {
  TempDir dir;
  EventBuffer ev;
  ev.geometry = {640, 480};
  for (uint16_t x = 100; x < 140; x += 2) ev.push_back(x, 5, 1000, 1);
  write_events(dir.file("v.raw"), ev);
  const auto size = std::filesystem::file_size(dir.file("v.raw"));
  auto src = open_file_source(dir.file("v.raw"));
  const auto h = io::read_percent_header(*src);
  // 20 events as single ADDR_X words would take 40 bytes; two vector groups take 16.
  EXPECT_LT(size - h.end_offset, 30u);
  expect_same_events(read_events(dir.file("v.raw")), ev);
}

namespace {}  // namespace

TEST(Evt3, UnknownWordTypeNamesTheOffset) {
  TempDir dir;
  auto b = file_bytes(real_data("evt3_pedestrians.raw"));
  auto src = open_file_source(real_data("evt3_pedestrians.raw"));
  const uint64_t start = io::read_percent_header(*src).end_offset;
  const uint64_t off = start + 2 * 100;
  b[off] = 0x34;
  b[off + 1] = 0xB2;  // type 0xB is undefined
  put_bytes(dir.file("bad.raw"), b);
  const std::string err = read_error(dir.file("bad.raw"));
  EXPECT_NE(err.find("byte " + std::to_string(off)), std::string::npos) << err;
  EXPECT_NE(err.find("unknown EVT3 word type 0xB"), std::string::npos) << err;
}

TEST(Evt3, TruncatedOddByteIsAnError) {
  TempDir dir;
  auto b = file_bytes(real_data("evt3_pedestrians.raw"));
  b.push_back(0x12);
  put_bytes(dir.file("odd.raw"), b);
  EXPECT_NE(read_error(dir.file("odd.raw")).find("truncated"), std::string::npos);
}

TEST(Evt3, CoordinatesBeyondHeaderGeometryAreAnError) {
  TempDir dir;
  EventBuffer ev;
  ev.geometry = {1280, 720};
  ev.push_back(1000, 700, 10, 1);
  write_events(dir.file("big.raw"), ev);
  ReadOptions small;
  small.geometry = {640, 480};
  try {
    read_events(dir.file("big.raw"), small);
    FAIL() << "expected an error";
  } catch (const FormatError& e) {
    EXPECT_NE(std::string(e.what()).find("outside the 640x480"), std::string::npos) << e.what();
  }
}

TEST(Dat, TruncatedRecordIsAnError) {
  TempDir dir;
  auto b = file_bytes(real_data("ncars_sample.dat"));
  b.resize(b.size() - 3);
  put_bytes(dir.file("cut.dat"), b);
  const std::string err = read_error(dir.file("cut.dat"));
  EXPECT_NE(err.find("truncated .dat"), std::string::npos) << err;
}

TEST(Evt2, UnknownWordTypeIsAnError) {
  TempDir dir;
  EventBuffer ev = random_events(100, 640, 480, 3);
  WriteOptions wo;
  wo.format = Format::Evt2;
  write_events(dir.file("a.raw"), ev, wo);
  auto b = file_bytes(dir.file("a.raw"));
  b[b.size() - 1] = 0x30;  // last word type 0x3
  put_bytes(dir.file("a.raw"), b);
  EXPECT_NE(read_error(dir.file("a.raw")).find("unknown EVT2 word type 0x3"), std::string::npos);
}

TEST(Writers, FailedWriteLeavesNoFile) {
  TempDir dir;
  EventBuffer ev = random_events(10, 640, 480, 3);
  ev.t[5] = ev.t[4] - 100;  // EVT3 needs time order
  EXPECT_THROW(write_events(dir.file("x.raw"), ev), std::invalid_argument);
  EXPECT_TRUE(std::filesystem::is_empty(dir.path())) << "temporary or partial output left behind";
}
