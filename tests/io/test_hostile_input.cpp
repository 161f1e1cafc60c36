// Hostile and malformed input (issue 14): each case is a small generated reproducer of a
// blow-up, a crash or a silent wrong result, and must give a clear FormatError naming the
// file and the place, quickly and without large allocations.
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <limits>
#include <string>

#include "premamba/error.hpp"
#include "premamba/io.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::testing;

namespace {

/// A RAW file: the header lines, "% end", then `payload` bytes.
std::string raw_file(const TempDir& dir, const std::string& header, const std::string& payload,
                     const std::string& name = "x.raw") {
  put_text(dir.file(name), header + "% end\n" + payload);
  return dir.file(name);
}

void expect_error_has(const std::string& path, const std::string& needle) {
  const std::string err = read_error(path);
  EXPECT_NE(err.find(needle), std::string::npos) << "error: '" << err << "'";
  EXPECT_NE(err.find(path), std::string::npos) << "error does not name the file: '" << err << "'";
}

}  // namespace

// Item 18: header values too large for an int were a bare "stoi" error (and a libFuzzer abort).
TEST(HostileHeader, HugeOrNonNumericSizesNameTheField) {
  TempDir dir;
  expect_error_has(raw_file(dir, "% evt 3.0\n% format EVT3;height=4294968016;width=640\n", ""),
                   "% format height");
  expect_error_has(raw_file(dir, "% evt 3.0\n% geometry 99999999999999999999x10\n", ""),
                   "% geometry");
  const std::string dat = dir.file("x.dat");
  put_text(dat, "% Version 2\n% Width 12x\n% Height 10\n");
  expect_error_has(dat, "% Width");
}

// Item 21: a NUL byte quoted from the input cut the message there (what() is a C string);
// control bytes are written as \xNN and the message goes on to its end.
TEST(HostileHeader, ControlBytesInQuotedInputDoNotCutTheMessage) {
  TempDir dir;
  const std::string dat = dir.file("nul.dat");
  put_text(dat, std::string("% Version 2\n% Width 1\0\x1b"
                            "2\n% Height 10\n",
                            37));
  const std::string err = read_error(dat);
  EXPECT_NE(err.find("'1\\x00\\x1b2'"), std::string::npos) << err;
  EXPECT_NE(err.find("the format's address range"), std::string::npos) << err;
  EXPECT_EQ(err.find('\0'), std::string::npos);
}

// Item 3: a 65535x65535 header made render and the filters allocate gigabytes; the EVT
// formats address 2048 columns and rows (11-bit fields), DAT 16384.
TEST(HostileHeader, SizesBeyondTheFormatsAddressRangeAreRefused) {
  TempDir dir;
  const std::string err =
      read_error(raw_file(dir, "% evt 3.0\n% format EVT3;height=65535;width=65535\n", ""));
  EXPECT_NE(err.find("1..2048"), std::string::npos) << err;
  EXPECT_NE(
      read_error(raw_file(dir, "% evt 2.0\n% geometry 4096x4096\n", "", "b.raw")).find("1..2048"),
      std::string::npos);
  const std::string dat = dir.file("x.dat");
  put_text(dat, "% Version 2\n% Width 20000\n% Height 10\n");
  EXPECT_NE(read_error(dat).find("1..16384"), std::string::npos);
  // The largest legal sizes still read.
  EXPECT_EQ(read_error(raw_file(dir, "% evt 3.0\n% geometry 2048x2048\n", "", "ok.raw")), "");
}

// Item 14: `% evt 2` was decoded as EVT 3.0, and so were EVT 2.1 and 4.0 files.
TEST(HostileHeader, EvtVersionsAreReadOrRefusedByName) {
  TempDir dir;
  EventBuffer ev = random_events(50, 64, 48, 5);
  WriteOptions wo;
  wo.format = Format::Evt2;
  write_events(dir.file("a.raw"), ev, wo);
  // Rewrite "% evt 2.0" as "% evt 2": still EVT 2.0.
  std::vector<uint8_t> b = file_bytes(dir.file("a.raw"));
  std::string text(b.begin(), b.end());
  const size_t at = text.find("% evt 2.0\n");
  ASSERT_NE(at, std::string::npos);
  text.replace(at, 10, "% evt 2\n");
  put_text(dir.file("b.raw"), text);
  EXPECT_EQ(detect_format(dir.file("b.raw")), Format::Evt2);
  expect_same_events(read_events(dir.file("b.raw")), ev);
  for (const char* v : {"4.0", "2.1", "21"}) {
    const std::string p = raw_file(dir, std::string("% evt ") + v + "\n", "", "v.raw");
    try {
      detect_format(p);
      ADD_FAILURE() << "evt " << v << " accepted";
    } catch (const FormatError& e) {
      EXPECT_NE(std::string(e.what()).find(std::string("% evt ") + v + " is not supported"),
                std::string::npos)
          << e.what();
    }
  }
  EXPECT_THROW(detect_format(raw_file(dir, "% format EVT21;height=10;width=10\n", "", "f.raw")),
               FormatError);
}

// Item 7: a 50 MB '%' line took a minute and then read as 0 events with exit 0.
TEST(HostileHeader, AnUnterminatedHeaderLineIsAnErrorNotAnEmptyRecording) {
  TempDir dir;
  const std::string p = dir.file("long.raw");
  put_text(p, "% evt 3.0\n% " + std::string(3u << 20, 'a'));
  expect_error_has(p, "without an end of line");
  // A file that is all header ends there: no events, no error (a valid empty recording).
  put_text(dir.file("empty.raw"), "% evt 3.0\n% geometry 64x48\n% end\n");
  EXPECT_EQ(read_events(dir.file("empty.raw")).size(), 0u);
}

// Item 9: the .dat writer cut epoch times (DVXplorer's 1605537493718345 us came back as
// 1409062217 us). Times it can represent (wrapping every 2^32 us) still round-trip exactly.
TEST(HostileWrite, DatRefusesTimesItWouldCutAndKeepsTheOnesItCanStore) {
  TempDir dir;
  EventBuffer ev;
  ev.geometry = {64, 48};
  ev.push_back(1, 2, 1605537493718345, 1);
  try {
    write_events(dir.file("a.dat"), ev);
    ADD_FAILURE() << "an epoch time was written to .dat";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("2^32"), std::string::npos) << e.what();
  }
  EXPECT_TRUE(std::filesystem::is_empty(dir.path()));
  EventBuffer gap;
  gap.geometry = {64, 48};
  gap.push_back(1, 2, 10, 1);
  gap.push_back(1, 2, 10 + (int64_t(1) << 31), 0);  // a step the reader cannot unwrap
  EXPECT_THROW(write_events(dir.file("b.dat"), gap), std::invalid_argument);
  EventBuffer wraps;
  wraps.geometry = {64, 48};
  for (int64_t t = 0; t < 3 * (int64_t(1) << 32); t += int64_t(1) << 30)
    wraps.push_back(uint16_t(t % 64), 3, t, 1);
  write_events(dir.file("c.dat"), wraps);
  expect_same_events(read_events(dir.file("c.dat")), wraps);
}

// Item 4b: `convert --to evt2` of times near INT64_MAX wrote 4.3 GB (EVT 3 would have written
// terabytes): the padding that counts time up from 0 is bounded. Times that real recordings have
// (camera clocks, a few days) still round-trip, and the error points at --rebase.
TEST(HostileWrite, RawWritersBoundTheirTimePadding) {
  TempDir dir;
  for (const char* ext : {"evt2.raw", "evt3.raw"}) {
    const std::string path = dir.file(std::string("huge.") + ext);
    const Format f = std::string(ext) == "evt2.raw" ? Format::Evt2 : Format::Evt3;
    WriteOptions wo;
    wo.format = f;
    for (const int64_t t :
         {std::numeric_limits<int64_t>::max() / 2, std::numeric_limits<int64_t>::max()}) {
      EventBuffer ev;
      ev.geometry = {64, 48};
      ev.push_back(1, 2, 5, 1);
      ev.push_back(3, 4, t, 0);
      try {
        write_events(path, ev, wo);
        ADD_FAILURE() << ext << ": wrote t = " << t;
      } catch (const std::invalid_argument& e) {
        const std::string what = e.what();
        EXPECT_NE(what.find("event 1 at t = " + std::to_string(t)), std::string::npos) << what;
        EXPECT_NE(what.find("--rebase"), std::string::npos) << what;
      }
      EXPECT_TRUE(std::filesystem::is_empty(dir.path())) << "partial output left";
    }
    // Twelve days of camera clock with a one-day gap: within the bound, exact.
    EventBuffer ok;
    ok.geometry = {64, 48};
    for (int64_t k = 0; k < 12; ++k) ok.push_back(uint16_t(k), 5, k * 86'400'000'000 + 17, k & 1);
    const std::string good = dir.file(std::string("days.") + ext);
    write_events(good, ok, wo);
    expect_same_events(read_events(good), ok);
    EXPECT_LT(std::filesystem::file_size(good), 4u << 20) << "padding of a 12-day file";
    std::filesystem::remove(good);
  }
}

// Item 10: a CSV header "x,y,t,p" was skipped and the columns still read as t x y p.
// Item 11: a UTF-8 byte-order mark made the first event a "header" (one event lost).
// Item 21: .csv output was space-separated.
TEST(HostileText, HeaderColumnOrderByteOrderMarkAndCsvOutput) {
  TempDir dir;
  put_text(dir.file("a.csv"), "x,y,t,p\n1,2,100,1\n3,4,200,0\n");
  const EventBuffer a = read_events(dir.file("a.csv"));
  ASSERT_EQ(a.size(), 2u);
  EXPECT_EQ(a.x, (std::vector<uint16_t>{1, 3}));
  EXPECT_EQ(a.y, (std::vector<uint16_t>{2, 4}));
  EXPECT_EQ(a.t, (std::vector<int64_t>{100, 200}));
  // Names in any case, with a unit, and a label column first.
  put_text(dir.file("b.csv"), "Label;Timestamp(ms);Polarity;X;Y\n1;1.5;1;7;8\n");
  const EventBuffer b = read_events(dir.file("b.csv"));
  ASSERT_EQ(b.size(), 1u);
  EXPECT_EQ(b.t[0], 1500);
  EXPECT_EQ(b.x[0], 7);
  EXPECT_EQ(b.label[0], 1);
  // A header that names columns but misses one is an error, not a silent reorder.
  put_text(dir.file("c.csv"), "x,y,t,brightness\n1,2,3,4\n");
  EXPECT_NE(read_error(dir.file("c.csv")).find("line 1: header"), std::string::npos)
      << read_error(dir.file("c.csv"));
  // A byte-order mark before headerless data.
  put_text(dir.file("bom.txt"),
           "\xEF\xBB\xBF"
           "10 1 2 1\n20 3 4 0\n");
  EXPECT_EQ(read_events(dir.file("bom.txt")).size(), 2u);
  put_text(dir.file("bomh.csv"),
           "\xEF\xBB\xBF"
           "y,x,t,p\n5,6,10,1\n");
  EXPECT_EQ(read_events(dir.file("bomh.csv")).x, (std::vector<uint16_t>{6}));
  // .csv output: commas and a header row; the round trip is exact.
  const EventBuffer ev = random_events(300, 64, 48, 9, true);
  write_events(dir.file("out.csv"), ev);
  const std::vector<uint8_t> bytes = file_bytes(dir.file("out.csv"));
  const std::string text(bytes.begin(), bytes.end());
  EXPECT_EQ(text.rfind("t[us],x,y,p,label\n", 0), 0u) << text.substr(0, 40);
  EXPECT_EQ(text.find(' '), std::string::npos);
  expect_same_events(read_events(dir.file("out.csv")), ev, true);
}

// Item 17: a headerless random .dat decoded as 8192 garbage events with a 16383x16384 geometry.
TEST(HostileHeader, AHeaderlessDatMustLookLikeCdEvents) {
  TempDir dir;
  std::vector<uint8_t> noise(64 << 10);
  uint32_t r = 7;
  for (uint8_t& b : noise) b = uint8_t((r = r * 1664525u + 1013904223u) >> 24);
  noise[0] = 0x11;  // not '%'
  put_bytes(dir.file("noise.dat"), noise);
  expect_error_has(dir.file("noise.dat"), "not a Prophesee .dat file");
  // A real .dat stripped of its header (as Metavision's dat_tools reads such files) still reads.
  const EventBuffer ev = random_events(500, 64, 48, 3);
  write_events(dir.file("a.dat"), ev);
  std::vector<uint8_t> b = file_bytes(dir.file("a.dat"));
  size_t body = 0;  // past the '%' lines
  while (body < b.size() && b[body] == '%')
    body = size_t(std::find(b.begin() + long(body), b.end(), uint8_t('\n')) - b.begin()) + 1;
  ASSERT_GT(body, 0u);
  put_bytes(dir.file("bare.dat"), std::vector<uint8_t>(b.begin() + long(body) + 2, b.end()));
  const EventBuffer back = read_events(dir.file("bare.dat"));
  ASSERT_EQ(back.size(), ev.size());
  EXPECT_EQ(back.t, ev.t);
  EXPECT_EQ(back.x, ev.x);
}
