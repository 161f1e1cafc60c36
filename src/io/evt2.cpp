// Prophesee RAW EVT 2.0: 32-bit little-endian words, type in bits 31..28.
//   0x0 CD_OFF, 0x1 CD_ON   t low = b27..22 (6 bits), x = b21..11, y = b10..0
//   0x8 TIME_HIGH           t bits 33..6 in b27..0
//   0xA EXT_TRIGGER, 0xD IMU, 0xE OTHERS, 0xF CONTINUED: skipped
//   others: undefined -> error.
// As OpenEB: words before the first TIME_HIGH are dropped; the 34-bit time wraps when TIME_HIGH
// falls by at least half its range. No time shifting.
#include <algorithm>
#include <cstring>

#include "prophesee_header.hpp"

namespace premamba::io {
namespace {

enum : uint32_t {
  kCdOff = 0x0,
  kCdOn = 0x1,
  kTimeHigh = 0x8,
  kExtTrigger = 0xA,
  kImu = 0xD,
  kOthers = 0xE,
  kContinued = 0xF
};
constexpr uint32_t kHighMask = (1u << 28) - 1;

class Evt2Reader final : public PercentHeaderReader {
 public:
  Evt2Reader(std::unique_ptr<ByteSource> src, const ReadOptions& o)
      : PercentHeaderReader(std::move(src), o, Format::Evt2, 2048) {}

  void decode(EventBuffer& out, size_t max_events) override {
    out.resize_events(max_events);
    uint16_t* ox = out.x.data();
    uint16_t* oy = out.y.data();
    int64_t* ot = out.t.data();
    uint8_t* op = out.p.data();
    size_t n = 0;
    while (n < max_events) {
      const size_t avail = cursor_->fill(4);
      if (avail < 4) {
        if (avail)
          throw FormatError(src_->name(), at_byte(cursor_->offset()),
                            "truncated EVT2 stream: " + std::to_string(avail) +
                                " trailing bytes (expected 32-bit words)");
        break;
      }
      const size_t words = avail / 4;
      const uint8_t* base = cursor_->data();
      size_t i = 0;
      for (; i < words && n < max_events; ++i) {
        uint32_t w;
        std::memcpy(&w, base + 4 * i, 4);
        const uint32_t type = w >> 28;
        switch (type) {
          case kCdOff:
          case kCdOn: {
            if (!have_high_) break;
            const unsigned x = (w >> 11) & 0x7FF, y = w & 0x7FF;
            if (x >= w_ || y >= h_)
              throw_outside_geometry(src_->name(), cursor_->offset() + 4 * i, x, y,
                                     {int(w_), int(h_)});
            ox[n] = uint16_t(x);
            oy[n] = uint16_t(y);
            ot[n] = base_time_ | ((w >> 22) & 0x3F);
            op[n] = uint8_t(type);
            ++n;
            break;
          }
          case kTimeHigh: {
            const uint32_t th = w & kHighMask;
            if (have_high_ && high_ >= th + (1u << 27)) ++loops_;  // 34-bit wrap
            high_ = th;
            have_high_ = true;
            base_time_ = (loops_ << 34) | (int64_t(th) << 6);
            break;
          }
          case kExtTrigger:
          case kImu:
          case kOthers:
          case kContinued: break;
          default: {
            char buf[80];
            std::snprintf(buf, sizeof buf, "unknown EVT2 word type 0x%X (word 0x%08X)", type, w);
            throw FormatError(src_->name(), at_byte(cursor_->offset() + 4 * i),
                              std::string(buf) + "; expected 0x0, 0x1, 0x8, 0xA, 0xD, 0xE or 0xF");
          }
        }
      }
      cursor_->advance(4 * i);
    }
    out.resize_events(n);
  }

 private:
  bool have_high_ = false;
  uint32_t high_ = 0;
  int64_t loops_ = 0, base_time_ = 0;
};

/// Encoder: one TIME_HIGH whenever t >> 6 changes (OpenEB's encoder emits one every 64 us),
/// stepping by less than half the 28-bit range so that large gaps are not read as wraps.
class Evt2Writer final : public EventWriter {
 public:
  Evt2Writer(const std::string& path, const Geometry& g) : out_(path), g_(g) {
    if (!g.known() || g.width > 2048 || g.height > 2048)
      throw std::invalid_argument(path +
                                  ": EVT2 needs a known geometry of at most 2048x2048, got " +
                                  std::to_string(g.width) + "x" + std::to_string(g.height));
    out_.write(prophesee_raw_header("2.0", "EVT2", g));
  }
  void write(const EventBuffer& ev) override {
    words_.clear();
    words_.reserve(ev.size() + ev.size() / 8 + 4);
    for (size_t i = 0; i < ev.size(); ++i) {
      const int64_t t = ev.t[i];
      if (t < 0)
        throw std::invalid_argument(out_.path() + ": EVT2 cannot store negative time " +
                                    std::to_string(t) + " (event " + std::to_string(written_ + i) +
                                    ")");
      if (ev.x[i] >= g_.width || ev.y[i] >= g_.height)
        throw std::invalid_argument(out_.path() + ": event " + std::to_string(written_ + i) +
                                    " outside the geometry");
      const int64_t high = t >> 6;
      if (!have_high_) {
        words_.push_back(kTimeHigh << 28);  // count every loop from 0, as the EVT3 writer does
        have_high_ = true;
        cur_high_ = 0;
      }
      if (high != cur_high_) {
        constexpr int64_t kStep = (int64_t(1) << 27) - 1;
        if (high - cur_high_ > kStep)
          padding_.take(uint64_t((high - cur_high_ - 1) / kStep), out_.path(), "EVT2", written_ + i,
                        t);
        while (high - cur_high_ > kStep) {
          cur_high_ += kStep;
          words_.push_back((kTimeHigh << 28) | uint32_t(cur_high_ & kHighMask));
        }
        if (high < cur_high_ && cur_high_ - high >= kStep)
          throw std::invalid_argument(out_.path() + ": EVT2 time goes back by more than 2^33 us");
        cur_high_ = high;
        words_.push_back((kTimeHigh << 28) | uint32_t(high & kHighMask));
      }
      words_.push_back((uint32_t(ev.p[i] & 1) << 28) | (uint32_t(t & 0x3F) << 22) |
                       (uint32_t(ev.x[i]) << 11) | ev.y[i]);
    }
    written_ += ev.size();
    out_.write(words_.data(), words_.size() * 4);
  }
  void close() override { out_.commit(); }

 private:
  AtomicFile out_;
  Geometry g_;
  std::vector<uint32_t> words_;
  bool have_high_ = false;
  int64_t cur_high_ = 0;
  TimePaddingBudget padding_;
  size_t written_ = 0;
};

}  // namespace

std::unique_ptr<EventReader> make_evt2_reader(std::unique_ptr<ByteSource> src,
                                              const ReadOptions& o) {
  return std::make_unique<Evt2Reader>(std::move(src), o);
}
std::unique_ptr<EventWriter> make_evt2_writer(const std::string& path, const Geometry& g,
                                              const WriteOptions&) {
  return std::make_unique<Evt2Writer>(path, g);
}

}  // namespace premamba::io
