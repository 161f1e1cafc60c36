#include "premamba/windows.hpp"

#include <algorithm>
#include <cassert>
#include <limits>
#include <stdexcept>
#include <string>

namespace premamba {

Windower::Windower(int64_t window_us, std::optional<int64_t> origin_us, int64_t gap_period)
    : window_us_(window_us), gap_period_(gap_period), origin_(origin_us) {
  if (window_us <= 0)
    throw std::invalid_argument("window length must be positive, got " + std::to_string(window_us) +
                                " us");
  if (gap_period < 1)
    throw std::invalid_argument("gap period must be at least 1 window, got " +
                                std::to_string(gap_period));
}

namespace {
int64_t saturate(__int128 v) {
  constexpr int64_t lo = std::numeric_limits<int64_t>::min(),
                    hi = std::numeric_limits<int64_t>::max();
  return v < lo ? lo : v > hi ? hi : int64_t(v);
}
}  // namespace

int64_t Windower::index_of(int64_t t) const {
  const __int128 d = __int128(t) - *origin_;  // >= 0, < 2^64
  if (d / window_us_ > std::numeric_limits<int64_t>::max())
    throw std::invalid_argument("event at t = " + std::to_string(t) + " us is more than 2^63 " +
                                "windows after the window origin " + std::to_string(*origin_));
  return int64_t(d / window_us_);
}

void Windower::open(int64_t k) {
  const Geometry g = current_.events.geometry;
  current_ = Window{};
  current_.events.geometry = g;
  current_.index = k;
  const __int128 begin = __int128(*origin_) + __int128(k) * window_us_;
  current_.t_begin = saturate(begin);
  current_.t_end = saturate(begin + window_us_);
  last_in_current_ = saturate(begin + window_us_ - 1);
}

void Windower::advance_to(int64_t k) {
  assert(k > current_.index);
  const int64_t empties = k - current_.index - 1;
  int64_t next = current_.index + 1;
  // The first and the last kGapContext empty windows are produced (the samples that still
  // see the events before the gap, and the context of the ones after it); whole periods of
  // the windows between them are skipped.
  const int64_t skip = empties > 2 * kGapContext + gap_period_
                           ? (empties - 2 * kGapContext) / gap_period_ * gap_period_
                           : 0;
  const int64_t skip_from = next + kGapContext;
  const Geometry g = current_.events.geometry;
  ready_.push_back(std::move(current_));
  current_.events.geometry = g;
  for (; next < k; ++next) {
    if (skip && next == skip_from) next += skip;
    open(next);
    ready_.push_back(current_);
  }
  open(k);
}

void Windower::push(const EventBuffer& c) {
  if (finished_) throw std::logic_error("Windower::push after finish()");
  if (c.empty()) return;
  if (!started_) {
    if (!origin_) origin_ = c.t[0];
    if (c.t[0] < *origin_)
      throw std::invalid_argument("event at t = " + std::to_string(c.t[0]) +
                                  " us before the window origin " + std::to_string(*origin_));
    current_.events.geometry = c.geometry;
    open(index_of(c.t[0]));
    started_ = true;
    last_t_ = c.t[0];
  }
  if (!current_.events.geometry.known()) current_.events.geometry = c.geometry;
  size_t i = 0;
  while (i < c.size()) {
    if (c.t[i] < last_t_)
      throw std::invalid_argument(
          "events must be time-ordered to cut windows: t = " + std::to_string(c.t[i]) +
          " us after " + std::to_string(last_t_) + " us");
    if (c.t[i] > last_in_current_) advance_to(index_of(c.t[i]));
    // The run of events inside the current window.
    size_t j = i;
    while (j < c.size() && c.t[j] <= last_in_current_ && c.t[j] >= last_t_) last_t_ = c.t[j++];
    current_.events.append(c, i, j);
    i = j;
  }
}

void Windower::finish() {
  if (finished_) return;
  finished_ = true;
  if (started_) ready_.push_back(std::move(current_));
}

bool Windower::pop(Window& out) {
  if (ready_.empty()) return false;
  out = std::move(ready_.front());
  ready_.pop_front();
  return true;
}

std::vector<Window> split_windows(const EventBuffer& events, int64_t window_us,
                                  std::optional<int64_t> origin_us) {
  Windower w(window_us, origin_us);
  w.push(events);
  w.finish();
  std::vector<Window> out;
  Window win;
  while (w.pop(win)) out.push_back(std::move(win));
  return out;
}

namespace {
// z of a window's events: (t - t_min) / (t_max - t_min) in double precision, as the official
// float64 arithmetic; a window of one timestamp gets z = 0.
struct TimeScale {
  int64_t t_min;
  double inv;
  TimeScale(int64_t lo, int64_t hi) : t_min(lo), inv(hi > lo ? 1.0 / double(hi - lo) : 0.0) {}
  double operator()(int64_t t) const { return double(t - t_min) * inv; }
};
}  // namespace

Sample make_sample(const std::vector<const Window*>& ws) {
  std::vector<const EventBuffer*> events;
  std::vector<int64_t> indices;
  for (const Window* w : ws) {
    events.push_back(&w->events);
    indices.push_back(w->index);
  }
  return make_sample(events, indices);
}

Sample make_sample(const std::vector<const EventBuffer*>& ws,
                   const std::vector<int64_t>& window_indices) {
  if (ws.empty()) throw std::invalid_argument("make_sample: no windows");
  if (window_indices.size() != ws.size())
    throw std::invalid_argument("make_sample: " + std::to_string(ws.size()) + " windows but " +
                                std::to_string(window_indices.size()) + " window indices");
  Sample s;
  s.window_index = window_indices[0];
  s.geometry = ws[0]->geometry;
  size_t total = 0;
  for (const EventBuffer* e : ws) total += e->size();
  // Sized once and filled in place (a push_back per column and event cost a third of the time).
  s.x.resize(total);
  s.y.resize(total);
  s.z.resize(total);
  s.p.resize(total);
  s.tn.resize(total);
  s.label.resize(total);
  s.t.resize(total);
  s.offsets.push_back(0);
  size_t o = 0;
  for (size_t i = 0; i < ws.size(); ++i) {
    const EventBuffer& e = *ws[i];
    s.source_window.push_back(window_indices[i]);
    if (!e.empty()) {
      const auto [lo, hi] = std::minmax_element(e.t.begin(), e.t.end());
      const TimeScale z_of(*lo, *hi);
      const size_t n = e.size();
      std::copy(e.t.begin(), e.t.end(), s.t.begin() + std::ptrdiff_t(o));
      std::copy(e.p.begin(), e.p.end(), s.p.begin() + std::ptrdiff_t(o));
      std::fill_n(s.tn.begin() + std::ptrdiff_t(o), n, int32_t(i));
      if (e.has_labels())
        std::copy(e.label.begin(), e.label.end(), s.label.begin() + std::ptrdiff_t(o));
      else
        std::fill_n(s.label.begin() + std::ptrdiff_t(o), n, kLabelUnknown);
      for (size_t j = 0; j < n; ++j) {
        s.x[o + j] = float(e.x[j]);
        s.y[o + j] = float(e.y[j]);
        s.z[o + j] = z_of(e.t[j]);
      }
      o += n;
    }
    s.offsets.push_back(int64_t(o));
  }
  return s;
}

Sample without_rain(const Sample& s) {
  assert(s.offsets.size() == s.source_window.size() + 1);
  Sample out;
  out.window_index = s.window_index;
  out.geometry = s.geometry;
  out.source_window = s.source_window;
  out.offsets.push_back(0);
  for (size_t w = 0; w + 1 < s.offsets.size(); ++w) {
    const size_t lo = size_t(s.offsets[w]), hi = size_t(s.offsets[w + 1]);
    int64_t t_min = std::numeric_limits<int64_t>::max();
    int64_t t_max = std::numeric_limits<int64_t>::min();
    for (size_t j = lo; j < hi; ++j) {
      if (s.label[j] == kLabelRain) continue;
      t_min = std::min(t_min, s.t[j]);
      t_max = std::max(t_max, s.t[j]);
    }
    const TimeScale z_of(t_min, t_max);  // unused when the window keeps no event
    for (size_t j = lo; j < hi; ++j) {
      if (s.label[j] == kLabelRain) continue;
      out.x.push_back(s.x[j]);
      out.y.push_back(s.y[j]);
      out.z.push_back(z_of(s.t[j]));
      out.p.push_back(s.p[j]);
      out.tn.push_back(s.tn[j]);
      out.label.push_back(s.label[j]);
      out.t.push_back(s.t[j]);
    }
    out.offsets.push_back(int64_t(out.x.size()));
  }
  return out;
}

SampleBuilder::SampleBuilder(int num_windows) : n_(num_windows) {
  if (num_windows < 1)
    throw std::invalid_argument("number of windows must be at least 1, got " +
                                std::to_string(num_windows));
}

Sample SampleBuilder::push(Window w) {
  if (!history_.empty() && w.index <= history_.front().index)
    throw std::invalid_argument("SampleBuilder: window " + std::to_string(w.index) +
                                " after window " + std::to_string(history_.front().index));
  if (!first_) first_ = w;  // the clamp target: max(0, k - i) in the official loader
  history_.push_front(std::move(w));
  if (int(history_.size()) > n_) history_.pop_back();
  std::vector<const Window*> ws;
  std::vector<Window> skipped;  // windows of a gap the Windower skipped: empty
  skipped.reserve(size_t(n_));
  const int64_t k = history_.front().index, k0 = first_->index;
  for (int i = 0; i < n_; ++i) {
    const int64_t want = std::max(k0, k - i);
    const Window* found = want == k0 ? &*first_ : nullptr;
    for (const Window& h : history_)
      if (h.index == want) found = &h;
    if (!found) {
      skipped.emplace_back();
      skipped.back().index = want;
      skipped.back().events.geometry = history_.front().events.geometry;
      found = &skipped.back();
    }
    ws.push_back(found);
  }
  return make_sample(ws);
}

}  // namespace premamba
