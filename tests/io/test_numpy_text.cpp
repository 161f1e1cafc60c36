// .npy, .npz (EventRain windows) and text events: round trips, dtypes numpy writes, malformed
// input.
#include <malloc.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>
#include <zlib.h>

#include <cstring>
#include <filesystem>
#include <fstream>

#include "io/npy.hpp"
#include "io/zip.hpp"
#include "premamba/error.hpp"
#include "premamba/io.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::testing;

namespace {
template <typename T>
std::vector<uint8_t> column(std::vector<T> v) {
  return io::make_npy_column(v);
}
/// A "Name:   123 kB" line of /proc/self/status, in kB (-1 if missing).
long proc_status_kb(const std::string& name) {
  std::ifstream f("/proc/self/status");
  std::string line;
  while (std::getline(f, line))
    if (line.compare(0, name.size() + 1, name + ":") == 0)
      return std::stol(line.substr(name.size() + 1));
  return -1;
}
}  // namespace

TEST(Npz, RoundTripCompressedAndStored) {
  TempDir dir;
  const EventBuffer ev = random_events(3000, 460, 352, 5, /*labels=*/true);
  for (bool compress : {true, false}) {
    WriteOptions wo;
    wo.compress = compress;
    write_events(dir.file("w.npz"), ev, wo);
    const EventBuffer back = read_events(dir.file("w.npz"), {Format::Auto, {460, 352}});
    expect_same_events(back, ev, /*labels=*/true);
  }
}

TEST(Npz, ReadsEveryDtypeNumpyWrites) {
  // x as int64, y as uint32, t as float64 (whole microseconds), p as int8 -1/+1: EventRain files
  // come from many tools.
  TempDir dir;
  io::ZipBuilder z;
  z.add("x.npy", column<int64_t>({1, 2, 3}), true);
  z.add("y.npy", column<uint32_t>({4, 5, 6}), false);
  z.add("t.npy", column<double>({100.0, 200.0, 300.0}), true);
  z.add("p.npy", column<int8_t>({-1, 1, -1}), true);
  put_bytes(dir.file("a.npz"), z.finish());
  const EventBuffer e = read_events(dir.file("a.npz"));
  ASSERT_EQ(e.size(), 3u);
  EXPECT_EQ(e.x[2], 3);
  EXPECT_EQ(e.y[0], 4);
  EXPECT_EQ(e.t[1], 200);
  EXPECT_EQ(e.p, (std::vector<uint8_t>{0, 1, 0}));
}

TEST(Npz, MalformedInputNamesTheProblem) {
  TempDir dir;
  io::ZipBuilder z;
  z.add("x.npy", column<int64_t>({1, 2, 3}), true);
  z.add("y.npy", column<int64_t>({1, 2, 3}), true);
  z.add("t.npy", column<double>({1.5, 2, 3}), true);  // not whole microseconds
  z.add("p.npy", column<int64_t>({0, 1, 0}), true);
  auto bytes = z.finish();
  put_bytes(dir.file("frac.npz"), bytes);
  EXPECT_NE(read_error(dir.file("frac.npz")).find("t.npy: element 0"), std::string::npos)
      << read_error(dir.file("frac.npz"));
  // Truncated archive: the end record is gone.
  put_bytes(dir.file("cut.npz"),
            std::vector<uint8_t>(bytes.begin(), bytes.begin() + long(bytes.size() / 2)));
  EXPECT_NE(read_error(dir.file("cut.npz")).find("end of central directory"), std::string::npos);
  // Corrupted deflate data of the first member.
  auto bad = bytes;
  bad[40] ^= 0xFF;
  bad[41] ^= 0xFF;
  put_bytes(dir.file("bad.npz"), bad);
  const std::string err = read_error(dir.file("bad.npz"));
  EXPECT_NE(err.find("x.npy"), std::string::npos) << err;
  // Missing member.
  io::ZipBuilder z2;
  z2.add("x.npy", column<int64_t>({1}), true);
  put_bytes(dir.file("missing.npz"), z2.finish());
  EXPECT_NE(read_error(dir.file("missing.npz")).find("member y.npy"), std::string::npos);
}

TEST(Npy, StructuredRoundTripAndForeignLayouts) {
  TempDir dir;
  const EventBuffer ev = random_events(1000, 346, 260, 9, true);
  write_events(dir.file("e.npy"), ev);
  expect_same_events(read_events(dir.file("e.npy")), ev, true);
  // OpenEB's EventCD layout: x u2, y u2, p i2, t i8 with 2 padding bytes (16-byte records).
  std::vector<uint8_t> data(16 * 2, 0);
  const uint16_t x0 = 7, y0 = 8;
  const int16_t p0 = 1;
  const int64_t t0 = 123456789;
  std::memcpy(&data[0], &x0, 2);
  std::memcpy(&data[2], &y0, 2);
  std::memcpy(&data[4], &p0, 2);
  std::memcpy(&data[8], &t0, 8);
  put_bytes(dir.file("cd.npy"),
            io::make_npy("[('x', '<u2'), ('y', '<u2'), ('p', '<i2'), ('', '|V2'), ('t', '<i8')]",
                         {2}, data.data(), data.size()));
  const EventBuffer cd = read_events(dir.file("cd.npy"));
  ASSERT_EQ(cd.size(), 2u);
  EXPECT_EQ(cd.t[0], t0);
  EXPECT_EQ(cd.x[0], 7);
  EXPECT_EQ(cd.y[0], 8);
  EXPECT_EQ(cd.p[0], 1);
}

TEST(Npy, StreamsRecordsInChunks) {
  TempDir dir;
  const EventBuffer ev = random_events(10000, 346, 260, 12, true);
  write_events(dir.file("e.npy"), ev);
  auto r = open_reader(dir.file("e.npy"));
  EXPECT_TRUE(r->info().has_labels);
  EventBuffer all, chunk;
  while (r->read_chunk(chunk, 999)) {
    EXPECT_LE(chunk.size(), 999u);
    all.append(chunk);
  }
  EXPECT_DOUBLE_EQ(r->progress(), 1.0);
  expect_same_events(all, ev, true);
  ReadOptions small;
  small.geometry = {100, 100};
  size_t first_outside = 0;
  while (ev.x[first_outside] < 100 && ev.y[first_outside] < 100) ++first_outside;
  try {
    read_events(dir.file("e.npy"), small);
    FAIL() << "expected an error";
  } catch (const FormatError& e) {
    EXPECT_EQ(e.where(), "record " + std::to_string(first_outside)) << e.what();
  }
}

TEST(Npy, MalformedHeaderAndTruncation) {
  TempDir dir;
  const EventBuffer ev = random_events(10, 64, 64, 1);
  write_events(dir.file("e.npy"), ev);
  std::ifstream f(dir.file("e.npy"), std::ios::binary);
  std::string s((std::istreambuf_iterator<char>(f)), {});
  put_text(dir.file("cut.npy"), s.substr(0, s.size() - 5));
  EXPECT_NE(read_error(dir.file("cut.npy")).find("truncated .npy data"), std::string::npos);
  std::string big = s;
  big.replace(big.find("'<i8'"), 5, "'>i8'");
  put_text(dir.file("be.npy"), big);
  EXPECT_NE(read_error(dir.file("be.npy")).find("big-endian"), std::string::npos);
  put_text(dir.file("magic.npy"), "\x93NUMPZ" + s.substr(6));
  EXPECT_NE(read_error(dir.file("magic.npy")).find("byte 0: not a .npy array"), std::string::npos)
      << read_error(dir.file("magic.npy"));
  // A second 'descr' (found by the fuzzer: its fields were added to the first one's, whose
  // offsets lie past the second one's records, and the reader read beyond the buffer).
  std::string twice = s;
  const size_t at = twice.find("'fortran_order': False");
  ASSERT_NE(at, std::string::npos);
  twice.replace(at, 22, "'descr': '|u1'        ");
  put_text(dir.file("twice.npy"), twice);
  EXPECT_NE(read_error(dir.file("twice.npy")).find("each key once, got a second 'descr'"),
            std::string::npos)
      << read_error(dir.file("twice.npy"));
}

TEST(Text, SecondsAndMicrosecondsAutoDetectedWithHeaderAndLabels) {
  TempDir dir;
  put_text(dir.file("s.txt"),
           "# v2e dvs events\nt x y p\n0.000001 1 2 1\n0.5 3 4 0 1\n1e-6 5 6 -1\n");
  const EventBuffer s = read_events(dir.file("s.txt"));
  ASSERT_EQ(s.size(), 3u);
  EXPECT_EQ(s.t, (std::vector<int64_t>{1, 500000, 1}));
  EXPECT_EQ(s.p, (std::vector<uint8_t>{1, 0, 0}));
  EXPECT_EQ(s.label, (std::vector<int8_t>{-1, 1, -1}));
  put_text(dir.file("us.csv"), "t,x,y,p\n10,1,2,1\n20,3,4,0\n");
  const EventBuffer u = read_events(dir.file("us.csv"));
  EXPECT_EQ(u.t, (std::vector<int64_t>{10, 20}));
  ReadOptions ms;
  ms.text_time_unit = TimeUnit::Milliseconds;
  EXPECT_EQ(read_events(dir.file("us.csv"), ms).t, (std::vector<int64_t>{10000, 20000}));
}

TEST(Text, LastLineWithoutNewlineAndEmptyFile) {
  TempDir dir;
  put_text(dir.file("n.txt"), "1 2 3 1\n2 3 4 0");
  EXPECT_EQ(read_events(dir.file("n.txt")).t, (std::vector<int64_t>{1, 2}));
  put_text(dir.file("e.txt"), "");
  EXPECT_EQ(read_events(dir.file("e.txt")).size(), 0u);
}

TEST(Text, GarbageAndNaNNameTheLine) {
  TempDir dir;
  put_text(dir.file("nan.txt"), "0.1 1 2 1\nnan 1 2 1\n");
  EXPECT_NE(read_error(dir.file("nan.txt")).find("line 2: timestamp 'nan'"), std::string::npos)
      << read_error(dir.file("nan.txt"));
  put_text(dir.file("g.txt"), "1 1 2 1\n2 1 zz 1\n");
  EXPECT_NE(read_error(dir.file("g.txt")).find("line 2: y 'zz'"), std::string::npos);
  put_text(dir.file("p.txt"), "1 1 2 1\n2 1 2 3\n");
  EXPECT_NE(read_error(dir.file("p.txt")).find("line 2: polarity"), std::string::npos);
}

TEST(Text, RoundTripBothUnits) {
  TempDir dir;
  const EventBuffer ev = random_events(2000, 640, 480, 4, true);
  for (TimeUnit u : {TimeUnit::Microseconds, TimeUnit::Seconds}) {
    WriteOptions wo;
    wo.text_time_unit = u;
    write_events(dir.file("r.txt"), ev, wo);
    expect_same_events(read_events(dir.file("r.txt")), ev, true);
  }
}

namespace {
/// Sets the uncompressed size that the central directory gives for every member.
void claim_size(std::vector<uint8_t>& zip, uint32_t size) {
  for (size_t i = 0; i + 46 <= zip.size(); ++i)
    if (zip[i] == 'P' && zip[i + 1] == 'K' && zip[i + 2] == 1 && zip[i + 3] == 2)
      std::memcpy(zip.data() + i + 24, &size, 4);
}
}  // namespace

// Issue 14, item 2: a 1 MB member reached 2.26 GB of memory before a length mismatch that its
// zip headers already showed. A size beyond deflate's 1032:1 is refused up front; a size the
// data does not reach costs only what the data gives.
TEST(Npz, DeflateBombsAreRefusedFromTheHeadersOrAsTheyInflate) {
  TempDir dir;
  io::ZipBuilder z;
  z.add("x.npy", std::vector<uint8_t>(size_t(4) << 20, 0), true);  // 4 MiB of zeros: ~4 KB
  for (const char* m : {"y.npy", "t.npy", "p.npy"}) z.add(m, column<int64_t>({1}), true);
  std::vector<uint8_t> bytes = z.finish();
  ASSERT_LT(bytes.size(), 64u << 10);
  claim_size(bytes, 0xFFFFFFF0u);
  put_bytes(dir.file("bomb.npz"), bytes);
  const std::string err = read_error(dir.file("bomb.npz"));
  EXPECT_NE(err.find("more than deflate's 1032:1 maximum"), std::string::npos) << err;
  // Incompressible data that claims 16x its size: inflated, then the shortfall named.
  std::vector<uint8_t> noise(1 << 20);
  uint32_t r = 1;
  for (uint8_t& b : noise) b = uint8_t((r = r * 1664525u + 1013904223u) >> 24);
  io::ZipBuilder z2;
  z2.add("x.npy", noise, true);
  for (const char* m : {"y.npy", "t.npy", "p.npy"}) z2.add(m, column<int64_t>({1}), true);
  std::vector<uint8_t> short_zip = z2.finish();
  claim_size(short_zip, 16u << 20);
  put_bytes(dir.file("short.npz"), short_zip);
  const std::string err2 = read_error(dir.file("short.npz"));
  EXPECT_NE(err2.find("got 1048576"), std::string::npos) << err2;
}

// Issue 14, item 8: the npy / npz writers held the whole output in memory (20.5 M events: about
// 1 GB). They stream through a spool now: written chunk by chunk, the result equals the events
// appended in memory (optional columns appearing or missing in later chunks padded with
// unknown / 0 as EventBuffer::append does), and nothing is left next to the output.
TEST(NpyNpz, StreamingWritersEqualTheWholeBufferAndLeaveNothingBehind) {
  TempDir dir;
  const EventBuffer a = random_events(3000, 640, 480, 31);
  EventBuffer b = random_events(2500, 640, 480, 32);
  b.label.assign(b.size(), kLabelRain);
  for (size_t i = 0; i < b.size(); i += 3) b.label[i] = kLabelBackground;
  EventBuffer c = random_events(1200, 640, 480, 33);
  c.prob.assign(c.size(), 0.25f);
  EventBuffer whole;
  for (const EventBuffer* e : std::initializer_list<const EventBuffer*>{&a, &b, &c})
    whole.append(*e);
  for (const char* name : {"s.npz", "c.npz", "r.npy"}) {
    WriteOptions o;
    o.compress = std::string(name) != "s.npz";
    {
      auto w = open_writer(dir.file(name), {640, 480}, o);
      for (const EventBuffer* e : std::initializer_list<const EventBuffer*>{&a, &b, &c})
        w->write(*e);
      w->close();
    }
    const EventBuffer back = read_events(dir.file(name));
    expect_same_events(back, whole);
    EXPECT_EQ(back.label, whole.label) << name;
    EXPECT_EQ(back.prob, whole.prob) << name;
  }
  {  // a writer dropped before close() leaves no file, no temporary, no spool
    auto w = open_writer(dir.file("dropped.npz"), {640, 480});
    w->write(a);
  }
  size_t files = 0;
  for (auto& e : std::filesystem::directory_iterator(dir.path())) (void)e, ++files;
  EXPECT_EQ(files, 3u);
}

// Memory: a child process writes 8 M events in chunks of 256 K to each format; the growth of
// its peak RSS over what it inherited stays far below what the whole stream takes in memory
// (8 M x 14 bytes = 112 MB of columns, and the old writers built the whole file image on top).
TEST(NpyNpz, StreamingWritersKeepMemoryAtAChunk) {
  TempDir dir;
  for (const char* name : {"big.npz", "big.npy"}) {
    int fds[2];
    ASSERT_EQ(::pipe(fds), 0);
    const pid_t pid = ::fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) {
      try {
        // The peak RSS (VmHWM) is reset to the current RSS (clear_refs 5), so that what the
        // parent used before does not hide the writer's own peak.
        ::malloc_trim(0);  // free heap kept from before the fork would hide new allocations
        std::ofstream("/proc/self/clear_refs") << "5";
        const long start_kb = proc_status_kb("VmRSS");
        WriteOptions o;
        o.compress = false;
        auto w = open_writer(dir.file(name), {640, 480}, o);
        EventBuffer chunk = random_events(size_t(1) << 18, 640, 480, 5);
        for (int k = 0; k < 32; ++k) {
          for (auto& t : chunk.t) t += 1'000'000;
          w->write(chunk);
        }
        w->close();
        const long grown_kb = proc_status_kb("VmHWM") - start_kb;
        if (::write(fds[1], &grown_kb, sizeof grown_kb) != sizeof grown_kb) std::_Exit(4);
        std::_Exit(0);
      } catch (...) {
        std::_Exit(3);
      }
    }
    ::close(fds[1]);
    int status = 0;
    ASSERT_EQ(::waitpid(pid, &status, 0), pid);
    ASSERT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << name;
    long grown_kb = -1;
    ASSERT_EQ(::read(fds[0], &grown_kb, sizeof grown_kb), ssize_t(sizeof grown_kb));
    ::close(fds[0]);
    RecordProperty(std::string("peak_rss_growth_mb_") + name, int(grown_kb / 1024));
    EXPECT_LT(grown_kb / 1024, 80) << name << ": growth of the writer's peak RSS (MB)";
    // (Read back elsewhere: reading 8 M events here would leave heap the next child reuses.)
    EXPECT_GT(std::filesystem::file_size(dir.file(name)), (size_t(8) << 20) * 13) << name;
    std::filesystem::remove(dir.file(name));
  }
}
