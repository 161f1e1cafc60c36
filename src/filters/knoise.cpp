// Knoise: O(W + H) row and column memories of the last event; support from the adjacent ones.
// See filters.hpp.
#include "filters/filter_common.hpp"

namespace premamba::filters::detail {

namespace {

class Knoise final : public EventFilter {
 public:
  Knoise(const Geometry& g, const FilterOptions& o)
      : EventFilter(g, o),
        w_(g.width),
        h_(g.height),
        dt_(*o.dt_us),
        k_(*o.k),
        match_(*o.match_polarity),
        col_cell_(size_t(w_), kNever),
        row_cell_(size_t(h_), kNever),
        col_y_(size_t(w_), 0),
        row_x_(size_t(h_), 0) {}
  std::string name() const override { return "knoise"; }
  double score_cut() const override { return double(k_); }
  void reset() override {
    std::fill(col_cell_.begin(), col_cell_.end(), kNever);
    std::fill(row_cell_.begin(), row_cell_.end(), kNever);
    clock_.reset();
  }

 protected:
  void run(const EventBuffer& ev, uint8_t* keep, float* score) override {
    match_ ? loop<true>(ev, keep, score) : loop<false>(ev, keep, score);
  }

 private:
  int32_t now(int64_t t) {
    return clock_.rel(t, [this](int64_t delta) {
      if (delta > 0) {
        shift_cells(col_cell_.data(), col_cell_.size(), delta);
        shift_cells(row_cell_.data(), row_cell_.size(), delta);
      } else {
        std::fill(col_cell_.begin(), col_cell_.end(), kNever);
        std::fill(row_cell_.begin(), row_cell_.end(), kNever);
      }
    });
  }

  template <bool kMatch>
  void loop(const EventBuffer& ev, uint8_t* keep, float* score) {
    const Columns c(ev);
    for (size_t i = 0, n = ev.size(); i < n; ++i) {
      const int x = c.x[i], y = c.y[i];
      if (x >= w_ || y >= h_) {
        keep[i] = 0;
        if (score) score[i] = 0;
        continue;
      }
      const int32_t t = now(c.t[i]);
      const uint32_t p = c.p[i] & 1u;
      const int64_t oldest = int64_t(t) - dt_;
      // A memory supports when recent, of the same polarity (if matching), and its event is an
      // 8-neighbour: |offset along the line| <= 1 for the adjacent lines, == 1 for the event's
      // own line (its own pixel is not support).
      auto recent = [&](int32_t v) {
        return cell_time(v) >= oldest && (!kMatch || cell_pol(v) == p);
      };
      int support = 0;
      const int xa = std::max(x - 1, 0), xb = std::min(x + 1, w_ - 1);
      for (int xx = xa; xx <= xb; ++xx) {
        const int d = std::abs(int(col_y_[size_t(xx)]) - y);
        support += recent(col_cell_[size_t(xx)]) && (xx == x ? d == 1 : d <= 1);
      }
      const int ya = std::max(y - 1, 0), yb = std::min(y + 1, h_ - 1);
      for (int yy = ya; yy <= yb; ++yy) {
        const int d = std::abs(int(row_x_[size_t(yy)]) - x);
        support += recent(row_cell_[size_t(yy)]) && (yy == y ? d == 1 : d <= 1);
      }
      keep[i] = support >= k_;
      if (score) score[i] = float(support);
      const int32_t v = cell(t, p);
      col_cell_[size_t(x)] = v;
      col_y_[size_t(x)] = uint16_t(y);
      row_cell_[size_t(y)] = v;
      row_x_[size_t(y)] = uint16_t(x);
    }
  }

  int w_, h_;
  int64_t dt_;
  int k_;
  bool match_;
  std::vector<int32_t> col_cell_, row_cell_;  // last event of each column / row (time, p)
  std::vector<uint16_t> col_y_, row_x_;       // ... and its row / column
  RelativeClock clock_;
};

}  // namespace

std::unique_ptr<EventFilter> make_knoise(const Geometry& g, const FilterOptions& o) {
  return std::make_unique<Knoise>(g, o);
}

}  // namespace premamba::filters::detail
