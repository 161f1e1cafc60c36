// Prophesee RAW EVT 3.0: 16-bit little-endian words, type in bits 15..12.
//   0x0 ADDR_Y      y = b10..0 (b11: system type, ignored)
//   0x2 ADDR_X      x = b10..0, polarity = b11 -> one event at (x, y, t)
//   0x3 VECT_BASE_X base x = b10..0, polarity = b11 (no event)
//   0x4 VECT_12     12-bit mask b11..0: events at base x + i, then base x += 12
//   0x5 VECT_8      8-bit mask b7..0: events at base x + i, then base x += 8
//   0x6 TIME_LOW    t bits 11..0          0x8 TIME_HIGH  t bits 23..12
//   0x7 CONTINUED_4, 0xA EXT_TRIGGER, 0xD IMU, 0xE OTHERS, 0xF CONTINUED_12: skipped
//   0x1, 0x9, 0xB, 0xC: undefined -> error.
// As OpenEB's decoder does: words before the first TIME_HIGH are dropped, an event needs an
// ADDR_Y seen after it, the 24-bit time wraps when TIME_HIGH falls by at least half its range
// (2048 steps), and TIME_LOW is reset when TIME_HIGH changes. No time shifting: timestamps are
// the sensor's (as Metavision with do_time_shifting=false). Evt3TimeRule::Expelliarmus
// reproduces that tool's timestamps instead (see io.hpp).
#include <algorithm>
#include <cstring>

#include "prophesee_header.hpp"

namespace premamba::io {
namespace {

enum : uint16_t {
  kAddrY = 0x0,
  kAddrX = 0x2,
  kVectBaseX = 0x3,
  kVect12 = 0x4,
  kVect8 = 0x5,
  kTimeLow = 0x6,
  kContinued4 = 0x7,
  kTimeHigh = 0x8,
  kExtTrigger = 0xA,
  kImu = 0xD,
  kOthers = 0xE,
  kContinued12 = 0xF,
};

class Evt3Reader final : public PercentHeaderReader {
 public:
  Evt3Reader(std::unique_ptr<ByteSource> src, const ReadOptions& o)
      : PercentHeaderReader(std::move(src), o, Format::Evt3, 2048),  // 11-bit coordinate fields
        expelliarmus_(o.evt3_time_rule == Evt3TimeRule::Expelliarmus) {
    have_time_high_ = expelliarmus_;  // expelliarmus decodes from the first word
  }

  void decode(EventBuffer& out, size_t max_events) override {
    // Room for one vector word past the limit; trimmed at the end.
    const size_t cap = max_events + 12;
    out.resize_events(cap);
    uint16_t* ox = out.x.data();
    uint16_t* oy = out.y.data();
    int64_t* ot = out.t.data();
    uint8_t* op = out.p.data();
    size_t n = 0;
    // Events of a vector word that did not fit the previous chunk come first.
    for (; n < pending_.size() && n < max_events; ++n) {
      ox[n] = pending_.x[n];
      oy[n] = pending_.y[n];
      ot[n] = pending_.t[n];
      op[n] = pending_.p[n];
    }
    pending_ = pending_.slice(n, pending_.size());
    while (n < max_events && pending_.empty()) {
      if (cursor_->fill(2) < 2) {
        if (cursor_->available() == 1)
          throw FormatError(src_->name(), at_byte(cursor_->offset()),
                            "truncated EVT3 stream: odd number of bytes (expected 16-bit words)");
        break;
      }
      const size_t words = cursor_->available() / 2;
      const uint8_t* base = cursor_->data();
      size_t i = 0;
      for (; i < words && n < max_events; ++i) {
        uint16_t w;
        std::memcpy(&w, base + 2 * i, 2);
        const uint16_t type = w >> 12;
        if (!have_time_high_) {  // OpenEB drops everything before the first TIME_HIGH
          if (type == kTimeHigh) {
            have_time_high_ = true;
            time_high_ = w & 0xFFF;
            time_low_ = 0;
            time_ = int64_t(time_high_) << 12;
          } else if (!known_type(type)) {
            bad_word(cursor_->offset() + 2 * i, w);
          }
          continue;
        }
        switch (type) {
          case kAddrY:
            y_ = w & 0x7FF;
            have_y_ = true;
            break;
          case kAddrX: {
            if (!have_y_) break;
            const unsigned x = w & 0x7FF;
            if (x >= w_ || y_ >= h_) outside(cursor_->offset() + 2 * i, x);
            ox[n] = uint16_t(x);
            oy[n] = uint16_t(y_);
            ot[n] = time_;
            op[n] = uint8_t((w >> 11) & 1);
            ++n;
            break;
          }
          case kVectBaseX:
            base_x_ = w & 0x7FF;
            vect_pol_ = uint8_t((w >> 11) & 1);
            break;
          case kVect12:
          case kVect8: {
            const unsigned width = type == kVect12 ? 12 : 8;
            unsigned mask = w & (type == kVect12 ? 0xFFFu : 0xFFu);
            if (have_y_ && mask) {
              const unsigned top = base_x_ + 31 - unsigned(__builtin_clz(mask));
              if (top >= w_ || y_ >= h_) outside(cursor_->offset() + 2 * i, top);
              const uint16_t yy = uint16_t(y_);
              while (mask) {
                const unsigned b = unsigned(__builtin_ctz(mask));
                mask &= mask - 1;
                ox[n] = uint16_t(base_x_ + b);
                oy[n] = yy;
                ot[n] = time_;
                op[n] = vect_pol_;
                ++n;
              }
            }
            base_x_ += width;
            break;
          }
          case kTimeLow:
            if (expelliarmus_) {
              const unsigned tl = w & 0xFFF;
              if (tl < time_low_) ++low_loops_;
              time_low_ = tl;
              time_ = (loops_ << 24) + (int64_t(time_high_ + low_loops_) << 12) + time_low_;
              break;
            }
            time_low_ = w & 0xFFF;
            time_ = (loops_ << 24) | (int64_t(time_high_) << 12) | time_low_;
            break;
          case kTimeHigh: {
            const unsigned th = w & 0xFFF;
            if (expelliarmus_) {
              if (th < time_high_) ++loops_;
              time_high_ = th;
              time_ = (loops_ << 24) + (int64_t(time_high_ + low_loops_) << 12) + time_low_;
              break;
            }
            if (time_high_ >= th + 2048) ++loops_;  // 24-bit wrap
            if (th != time_high_) time_low_ = 0;
            time_high_ = th;
            time_ = (loops_ << 24) | (int64_t(time_high_) << 12) | time_low_;
            break;
          }
          case kContinued4:
          case kExtTrigger:
          case kImu:
          case kOthers:
          case kContinued12: break;
          default: bad_word(cursor_->offset() + 2 * i, w);
        }
      }
      cursor_->advance(2 * i);
    }
    if (n > max_events) {  // the last vector word overshot: keep its tail for the next chunk
      pending_.append(out, max_events, n);
      n = max_events;
    }
    out.resize_events(n);
  }

 private:
  static bool known_type(uint16_t type) {
    return type != 0x1 && type != 0x9 && type != 0xB && type != 0xC;
  }
  [[noreturn]] void bad_word(uint64_t offset, uint16_t w) const {
    char buf[96];
    std::snprintf(buf, sizeof buf, "unknown EVT3 word type 0x%X (word 0x%04X)", unsigned(w >> 12),
                  unsigned(w));
    throw FormatError(src_->name(), at_byte(offset),
                      std::string(buf) + "; expected 0x0, 0x2-0x8, 0xA or 0xD-0xF");
  }
  [[noreturn]] void outside(uint64_t offset, unsigned x) const {
    throw_outside_geometry(src_->name(), offset, x, y_, {int(w_), int(h_)});
  }

  bool expelliarmus_;
  bool have_time_high_ = false, have_y_ = false;
  int64_t low_loops_ = 0;  // Expelliarmus rule only
  EventBuffer pending_;    // at most 11 events decoded past the last chunk's limit
  unsigned time_high_ = 0, time_low_ = 0, y_ = 0, base_x_ = 0;
  uint8_t vect_pol_ = 0;
  int64_t loops_ = 0, time_ = 0;
};

/// Encoder: TIME_HIGH / TIME_LOW / ADDR_Y only when they change; runs of >= 3 events with the
/// same (t, y, p) and ascending x inside 32 columns become VECT_BASE_X + VECT_12 + VECT_12 +
/// VECT_8 (the 32-bit group that both OpenEB's HAL and the word-by-word decoders read alike).
class Evt3Writer final : public EventWriter {
 public:
  Evt3Writer(const std::string& path, const Geometry& g) : out_(path), g_(g) {
    if (!g.known() || g.width > 2048 || g.height > 2048)
      throw std::invalid_argument(path +
                                  ": EVT3 needs a known geometry of at most 2048x2048, got " +
                                  std::to_string(g.width) + "x" + std::to_string(g.height));
    out_.write(prophesee_raw_header("3.0", "EVT3", g));
  }
  ~Evt3Writer() override = default;

  void write(const EventBuffer& ev) override {
    words_.clear();
    const size_t n = ev.size();
    for (size_t i = 0; i < n;) {
      const int64_t t = ev.t[i];
      if (t < 0 || t < last_t_)
        throw std::invalid_argument(out_.path() +
                                    ": EVT3 needs non-negative, time-ordered events; event " +
                                    std::to_string(written_ + i) + " has t = " + std::to_string(t) +
                                    " after " + std::to_string(last_t_));
      if (ev.x[i] >= g_.width || ev.y[i] >= g_.height)
        throw std::invalid_argument(out_.path() + ": event " + std::to_string(written_ + i) +
                                    " outside the geometry");
      set_time(t, written_ + i);
      if (!have_y_ || ev.y[i] != y_) {
        y_ = ev.y[i];
        have_y_ = true;
        words_.push_back(uint16_t((kAddrY << 12) | y_));
      }
      // Longest run sharing (t, y, p) with strictly ascending x within [x0, x0 + 32).
      const unsigned x0 = ev.x[i];
      size_t j = i + 1;
      uint32_t mask = 1;
      if (x0 + 32 <= unsigned(g_.width)) {
        unsigned prev = x0;
        while (j < n && ev.t[j] == t && ev.y[j] == y_ && ev.p[j] == ev.p[i] && ev.x[j] > prev &&
               ev.x[j] < x0 + 32) {
          prev = ev.x[j];
          mask |= 1u << (prev - x0);
          ++j;
        }
      }
      const uint16_t pol = uint16_t(ev.p[i] & 1) << 11;
      if (j - i >= 3) {
        words_.push_back(uint16_t((kVectBaseX << 12) | pol | x0));
        words_.push_back(uint16_t((kVect12 << 12) | (mask & 0xFFF)));
        words_.push_back(uint16_t((kVect12 << 12) | ((mask >> 12) & 0xFFF)));
        words_.push_back(uint16_t((kVect8 << 12) | ((mask >> 24) & 0xFF)));
        i = j;
      } else {
        words_.push_back(uint16_t((kAddrX << 12) | pol | x0));
        ++i;
      }
      last_t_ = t;
    }
    written_ += n;
    out_.write(words_.data(), words_.size() * 2);
  }

  void close() override { out_.commit(); }

 private:
  void set_time(int64_t t, uint64_t index) {
    const int64_t high = t >> 12;  // includes the loop count
    if (!have_time_) {
      // Start from TIME_HIGH 0 so that the decoder counts every 24-bit loop up to the first event.
      words_.push_back(uint16_t(kTimeHigh << 12));
      have_time_ = true;
      cur_high_ = 0;
      cur_low_ = -1;
    }
    if (high != cur_high_) {
      // Steps of at most 2047 so that the decoder never mistakes a jump for a wrap.
      if (high - cur_high_ > 2047)
        padding_.take(uint64_t((high - cur_high_ - 1) / 2047), out_.path(), "EVT3", index, t);
      while (high - cur_high_ > 2047) {
        cur_high_ += 2047;
        words_.push_back(uint16_t((kTimeHigh << 12) | (cur_high_ & 0xFFF)));
      }
      cur_high_ = high;
      words_.push_back(uint16_t((kTimeHigh << 12) | (high & 0xFFF)));
      cur_low_ = -1;
    }
    const int64_t low = t & 0xFFF;
    if (low != cur_low_) {
      words_.push_back(uint16_t((kTimeLow << 12) | low));
      cur_low_ = low;
    }
  }

  AtomicFile out_;
  Geometry g_;
  std::vector<uint16_t> words_;
  bool have_time_ = false, have_y_ = false;
  int64_t cur_high_ = 0, cur_low_ = -1, last_t_ = 0;
  TimePaddingBudget padding_;
  unsigned y_ = 0;
  size_t written_ = 0;
};

}  // namespace

std::unique_ptr<EventReader> make_evt3_reader(std::unique_ptr<ByteSource> src,
                                              const ReadOptions& o) {
  return std::make_unique<Evt3Reader>(std::move(src), o);
}
std::unique_ptr<EventWriter> make_evt3_writer(const std::string& path, const Geometry& g,
                                              const WriteOptions&) {
  return std::make_unique<Evt3Writer>(path, g);
}

}  // namespace premamba::io
