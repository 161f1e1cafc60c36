// DWF / FWF: FIFOs of recent event addresses; support = stored events within L1 distance.
// See filters.hpp.
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "filters/filter_common.hpp"

namespace premamba::filters::detail {

namespace {

class WindowFilter final : public EventFilter {
 public:
  WindowFilter(const Geometry& g, const FilterOptions& o, bool doubled)
      : EventFilter(g, o),
        doubled_(doubled),
        w_(g.width),
        h_(g.height),
        len_(*o.window),
        stride_((len_ + 7) / 8 * 8),
        radius_(*o.radius),
        k_(*o.k),
        // DWF: signal FIFO at [0, L), noise FIFO at [stride, stride + L); FWF: one FIFO.
        xs_(size_t(stride_) * 2, 0),
        ys_(xs_.size(), 0) {}
  std::string name() const override { return doubled_ ? "dwf" : "fwf"; }
  double score_cut() const override { return double(k_); }
  void reset() override { head_[0] = head_[1] = filled_[0] = filled_[1] = 0; }

 protected:
  void run(const EventBuffer& ev, uint8_t* keep, float* score) override {
    const Columns c(ev);
    for (size_t i = 0, n = ev.size(); i < n; ++i) {
      const int x = c.x[i], y = c.y[i];
      if (x >= w_ || y >= h_) {
        keep[i] = 0;
        if (score) score[i] = 0;
        continue;
      }
      // Every stored event is counted (no early exit at k): only count >= k matters.
      const int count = near(0, x, y) + (doubled_ ? near(1, x, y) : 0);
      const bool signal = count >= k_;
      keep[i] = signal;
      if (score) score[i] = float(count);
      const int fifo = doubled_ && !signal ? 1 : 0;
      const size_t slot = size_t(fifo) * size_t(stride_) + size_t(head_[fifo]);
      xs_[slot] = uint16_t(x);
      ys_[slot] = uint16_t(y);
      if (++head_[fifo] == len_) head_[fifo] = 0;
      if (filled_[fifo] < len_) ++filled_[fifo];
    }
  }

 private:
  /// Stored events of FIFO j within L1 distance radius of (x, y). Slots fill from 0 up, so the
  /// valid ones are [0, filled).
  int near(int j, int x, int y) const {
    const uint16_t* xs = xs_.data() + size_t(j) * size_t(stride_);
    const uint16_t* ys = ys_.data() + size_t(j) * size_t(stride_);
    const int n = filled_[j];
    int count = 0;
#if defined(__SSE2__)
    // Unsigned 16-bit lanes: |a - b| = sat(a - b) | sat(b - a); the sum saturates at 65535,
    // which exceeds every allowed radius (<= 65534).
    const __m128i vx = _mm_set1_epi16(int16_t(x)), vy = _mm_set1_epi16(int16_t(y));
    const __m128i vr = _mm_set1_epi16(int16_t(uint16_t(radius_)));
    const __m128i lane = _mm_setr_epi16(0, 1, 2, 3, 4, 5, 6, 7), zero = _mm_setzero_si128();
    for (int g = 0; g < n; g += 8) {
      const __m128i a = _mm_loadu_si128(reinterpret_cast<const __m128i*>(xs + g));
      const __m128i b = _mm_loadu_si128(reinterpret_cast<const __m128i*>(ys + g));
      const __m128i dx = _mm_or_si128(_mm_subs_epu16(a, vx), _mm_subs_epu16(vx, a));
      const __m128i dy = _mm_or_si128(_mm_subs_epu16(b, vy), _mm_subs_epu16(vy, b));
      const __m128i d = _mm_adds_epu16(dx, dy);
      const __m128i within = _mm_cmpeq_epi16(_mm_subs_epu16(d, vr), zero);
      const __m128i valid = _mm_cmpgt_epi16(_mm_set1_epi16(int16_t(n - g)), lane);
      count += __builtin_popcount(unsigned(_mm_movemask_epi8(_mm_and_si128(within, valid))));
    }
    return count / 2;  // two mask bits per 16-bit lane
#else
    for (int s = 0; s < n; ++s)
      count += std::abs(int(xs[s]) - x) + std::abs(int(ys[s]) - y) <= radius_;
    return count;
#endif
  }

  bool doubled_;
  int w_, h_, len_, stride_, radius_, k_;
  std::vector<uint16_t> xs_, ys_;
  int head_[2] = {0, 0}, filled_[2] = {0, 0};
};

}  // namespace

std::unique_ptr<EventFilter> make_dwf(const Geometry& g, const FilterOptions& o, bool doubled) {
  return std::make_unique<WindowFilter>(g, o, doubled);
}

}  // namespace premamba::filters::detail
