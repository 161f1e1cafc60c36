// Streams (issue 34, item 3): the formats that stream, read through a real pipe as the bytes
// arrive, cut in the middle of a record, and the limits of a forward-only source.
#include <unistd.h>

#include <csignal>

#include <atomic>
#include <chrono>
#include <thread>

#include "premamba/error.hpp"
#include "premamba/io.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::testing;

namespace {

/// A pipe whose write end is fed `bytes` by a thread: in pieces of `piece` bytes; after
/// `pause_at` bytes it waits (up to 10 s) until `resume` is set.
class FedPipe {
 public:
  FedPipe(std::vector<uint8_t> bytes, size_t piece, size_t pause_at = SIZE_MAX)
      : bytes_(std::move(bytes)) {
    int fds[2];
    if (::pipe(fds) != 0) throw std::runtime_error("pipe");
    read_fd_ = fds[0];
    const int w = fds[1];
    feeder_ = std::thread([this, w, piece, pause_at] {
      size_t done = 0;
      bool paused = false;
      while (done < bytes_.size()) {
        if (!paused && done >= pause_at) {
          paused = true;
          const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(10);
          while (!resume && std::chrono::steady_clock::now() < until)
            std::this_thread::sleep_for(std::chrono::milliseconds(2));
          waited_out = !resume;
        }
        size_t n = std::min(piece, bytes_.size() - done);
        if (!paused) n = std::min(n, pause_at - done);
        const ssize_t r = ::write(w, bytes_.data() + done, n);
        if (r <= 0) break;  // the reader closed its end
        done += size_t(r);
      }
      ::close(w);
    });
  }
  ~FedPipe() {
    resume = true;
    ::close(read_fd_);  // a feeder blocked in write() gets EPIPE (SIGPIPE is ignored below)
    feeder_.join();
  }
  int fd() const { return read_fd_; }
  std::atomic<bool> resume{false}, waited_out{false};

 private:
  std::vector<uint8_t> bytes_;
  int read_fd_ = -1;
  std::thread feeder_;
};

struct IgnoreSigpipe {
  IgnoreSigpipe() { std::signal(SIGPIPE, SIG_IGN); }
};
const IgnoreSigpipe ignore_sigpipe;

EventBuffer sample_events() {
  EventBuffer ev = random_events(20000, 346, 260, 7);
  ev.label.clear();
  return ev;
}

std::vector<uint8_t> encoded(const EventBuffer& ev, const std::string& ext) {
  TempDir dir;
  const std::string path = dir.file("events." + ext);
  write_events(path, ev);
  return file_bytes(path);
}

std::unique_ptr<EventReader> pipe_reader(const FedPipe& p, Format f = Format::Auto) {
  ReadOptions o;
  o.format = f;
  return open_reader(open_stream_source(p.fd(), "the pipe"), o);
}

EventBuffer read_all(EventReader& r, size_t chunk = 4096) {
  EventBuffer all, part;
  while (r.read_chunk(part, chunk)) all.append(part);
  all.geometry = r.info().geometry;
  return all;
}

}  // namespace

// Every format that streams, told by its first bytes, fed through a pipe in 997-byte pieces:
// the events of the file itself.
TEST(Streams, EveryStreamingFormatReadsThroughAPipe) {
  const EventBuffer ev = sample_events();
  for (const std::string ext : {"raw", "dat", "aedat4", "txt"}) {
    for (const Format f : {Format::Evt2, Format::Evt3}) {
      if (ext != "raw" && f == Format::Evt2) continue;
      TempDir dir;
      const std::string path = dir.file("e." + ext);
      WriteOptions wo;
      if (ext == "raw") wo.format = f;
      write_events(path, ev, wo);
      const EventBuffer want = read_events(path);
      FedPipe p(file_bytes(path), 997);
      auto r = pipe_reader(p);
      EXPECT_EQ(r->info().format, ext == "raw" ? f : detect_format(path)) << ext;
      if (ext != "aedat4")  // (AEDAT 4 with a data table: its position bounds the packets)
        EXPECT_LT(r->progress(), 0) << ext << ": a stream's share read is unknown";
      const EventBuffer got = read_all(*r);
      ASSERT_EQ(got.size(), ev.size()) << ext;
      expect_same_events(got, want);
    }
  }
}

// A live stream: the events of the bytes that have arrived come out before the rest is sent
// (the decoder does not wait for a 4 MiB block to fill).
TEST(Streams, EventsComeOutAsTheirBytesArrive) {
  // 60 K events: AEDAT 4's first packet (16 K events) lies in the first half.
  EventBuffer ev = random_events(60000, 346, 260, 8);
  ev.label.clear();
  for (const std::string ext : {"raw", "dat", "aedat4", "txt"}) {
    TempDir dir;
    const std::string path = dir.file("e." + ext);
    WriteOptions wo;
    wo.aedat4_compression = 0;
    write_events(path, ev, wo);
    const std::vector<uint8_t> bytes = file_bytes(path);
    FedPipe p(bytes, 4096, bytes.size() / 2);
    auto r = pipe_reader(p);
    EventBuffer first;
    ASSERT_TRUE(r->read_chunk(first, 100)) << ext;
    EXPECT_EQ(first.size(), 100u) << ext;
    EXPECT_FALSE(p.waited_out) << ext << ": the first 100 events waited for the second half";
    p.resume = true;
    EventBuffer rest = read_all(*r);
    EXPECT_EQ(first.size() + rest.size(), ev.size()) << ext;
  }
}

// A stream that stops in the middle of a record: an error naming the stream and the byte.
TEST(Streams, AStreamCutInARecordIsAnErrorNamingTheByte) {
  const EventBuffer ev = sample_events();
  struct Case {
    std::string ext;
    size_t keep;  // bytes of the file the stream brings
  };
  const size_t raw = encoded(ev, "raw").size(), dat = encoded(ev, "dat").size(),
               aedat = encoded(ev, "aedat4").size();
  // EVT 3.0: half a 16-bit word; DAT: 5 bytes of an 8-byte record; AEDAT 4: half way through,
  // inside a packet.
  for (const Case& c : {Case{"raw", raw - 1}, Case{"dat", dat - 3}, Case{"aedat4", aedat / 2}}) {
    std::vector<uint8_t> bytes = encoded(ev, c.ext);
    bytes.resize(c.keep);
    FedPipe p(bytes, 65536);
    auto r = pipe_reader(p);
    try {
      read_all(*r, 1 << 20);
      ADD_FAILURE() << c.ext << ": no error for a stream cut in a record";
    } catch (const FormatError& e) {
      const std::string what = e.what();
      EXPECT_NE(what.find("the pipe"), std::string::npos) << what;
      EXPECT_NE(what.find("byte"), std::string::npos) << what;
      EXPECT_NE(what.find("truncated"), std::string::npos) << what;
    }
  }
}

// Forward only: a byte well behind the furthest read (more than kStreamKeepBack) is an IoError,
// not a wrong answer.
TEST(Streams, AStreamCannotGoBackFurtherThanItKeeps) {
  std::vector<uint8_t> bytes(ByteSource::kStreamKeepBack * 4 + 12345);
  for (size_t i = 0; i < bytes.size(); ++i) bytes[i] = uint8_t(i * 131);
  FedPipe p(bytes, 65536);
  auto src = open_stream_source(p.fd(), "the pipe");
  EXPECT_TRUE(src->is_stream());
  EXPECT_EQ(src->size(), ByteSource::kUnknownSize);
  uint8_t b[16];
  ASSERT_EQ(src->read_at(100, b, 16), 16u);
  EXPECT_EQ(b[0], uint8_t(100 * 131));
  ASSERT_EQ(src->read_at(0, b, 16), 16u);  // within what it keeps
  EXPECT_EQ(b[1], uint8_t(131));
  const uint64_t far = ByteSource::kStreamKeepBack * 3;
  ASSERT_EQ(src->read_at(far, b, 16), 16u);
  EXPECT_EQ(b[3], uint8_t((far + 3) * 131));
  EXPECT_THROW(src->read_at(0, b, 16), IoError);
  EXPECT_EQ(src->read_at(bytes.size() - 5, b, 16), 5u);  // the end: short
  EXPECT_EQ(src->size(), bytes.size());                  // known once the end is read
}
