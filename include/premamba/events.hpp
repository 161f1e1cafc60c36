// Event data model: a structure-of-arrays buffer of DVS events with sensor geometry and
// optional per-event label and rain probability.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace premamba {

/// Sensor size in pixels. 0 x 0 means "unknown" (a format that does not store it).
struct Geometry {
  int width = 0;
  int height = 0;
  bool known() const { return width > 0 && height > 0; }
  bool operator==(const Geometry& o) const { return width == o.width && height == o.height; }
  bool operator!=(const Geometry& o) const { return !(*this == o); }
};

/// Per-event label values (the official `segment`): -1 unknown / ignored, 0 background, 1 rain.
constexpr int8_t kLabelUnknown = -1, kLabelBackground = 0, kLabelRain = 1;

/// Events as parallel arrays (structure of arrays), time-ordered by convention (readers keep file
/// order; `is_time_sorted` tells). Optional columns are empty when absent, else of size().
struct EventBuffer {
  std::vector<uint16_t> x;    // [N] column, 0 <= x < width
  std::vector<uint16_t> y;    // [N] row, 0 <= y < height
  std::vector<int64_t> t;     // [N] microseconds
  std::vector<uint8_t> p;     // [N] polarity: 1 = ON (brighter), 0 = OFF
  std::vector<int8_t> label;  // [N] or empty: kLabelUnknown / kLabelBackground / kLabelRain
  std::vector<float> prob;    // [N] or empty: rain probability in [0, 1]
  Geometry geometry;

  size_t size() const { return t.size(); }
  bool empty() const { return t.empty(); }
  bool has_labels() const { return !label.empty(); }
  bool has_probability() const { return !prob.empty(); }

  void clear();  // drops events and optional columns, keeps geometry
  void reserve(size_t n);
  /// Resizes the four event columns (decoders fill them through data()); optional columns
  /// untouched.
  void resize_events(size_t n) {
    x.resize(n);
    y.resize(n);
    t.resize(n);
    p.resize(n);
  }
  void push_back(uint16_t xx, uint16_t yy, int64_t tt, uint8_t pp) {
    x.push_back(xx);
    y.push_back(yy);
    t.push_back(tt);
    p.push_back(pp);
  }
  /// Appends `other`'s events. Optional columns are kept only if both sides have them (or this is
  /// empty); otherwise they are filled with unknown (-1) / dropped consistently.
  void append(const EventBuffer& other);
  void append(const EventBuffer& other, size_t begin, size_t end);
  /// Events [begin, end) as a new buffer (same geometry and optional columns).
  EventBuffer slice(size_t begin, size_t end) const;
  /// Keeps the events whose mask entry is non-zero. mask: [N]
  EventBuffer select(const std::vector<uint8_t>& mask) const;

  /// Events at `rows`, in that order (same geometry and optional columns).
  EventBuffer gather(const std::vector<size_t>& rows) const;
  /// Stable sort by timestamp: events with equal t keep their order.
  void sort_by_time();

  bool is_time_sorted() const;
  /// Throws std::invalid_argument naming the first bad event: column sizes differ, p not 0/1,
  /// label not in {-1,0,1}, coordinates outside a known geometry.
  void validate() const;
  /// Smallest geometry that holds every event (max + 1), or `geometry` if known.
  Geometry geometry_or_extent() const;
};

/// Summary statistics of a buffer (what `premamba info` prints).
struct EventStats {
  size_t count = 0;
  int64_t t_first = 0, t_last = 0;  // first/last timestamp in file order
  int64_t t_min = 0, t_max = 0;
  size_t on = 0, off = 0;
  size_t rain = 0, background = 0, unknown = 0;  // labels (all unknown without labels)
  uint16_t x_max = 0, y_max = 0;
  bool time_sorted = true;
  void add(const EventBuffer& chunk);  // accumulates; chunks must come in stream order
  double duration_s() const { return count > 1 ? double(t_max - t_min) * 1e-6 : 0.0; }
  double rate_eps() const { return duration_s() > 0 ? double(count) / duration_s() : 0.0; }

 private:
  bool have_last_ = false;
};

}  // namespace premamba
