// Fixed-length time windows and the 4D multi-window samples PRE-Mamba consumes.
//
// A stream is cut into consecutive windows [origin + k T, origin + (k+1) T) (T = 100 ms by
// default, origin = the first event's time). The sample of window k gathers windows
// k, k-1, ..., k-n+1 (n = 5 by default) as the official loaders do
// (pointcept/datasets/synthetic_multi_scans.py: the file index is max(0, k - i)), so the first
// windows of a stream repeat window 0. Each gathered window i contributes its events with
//   z  = (t - t_min) / (t_max - t_min)  (per window, in [0, 1])
//   tn = i                              (0 = current window, i = i-th previous)
// concatenated current window first.
//
// Defined where the official code is not (it divides 0/0 and skips empty files):
//  * an empty window contributes no points; the other windows keep their tn = i;
//  * a window whose events share one timestamp (t_max == t_min) gets z = 0 for all of them.
// So a sample never holds NaN, and an all-empty sample has zero points.
#pragma once

#include <cstdint>
#include <deque>
#include <optional>
#include <vector>

#include "premamba/events.hpp"

namespace premamba {

struct Window {
  int64_t index = 0;    // k
  int64_t t_begin = 0;  // inclusive, us
  int64_t t_end = 0;    // exclusive, us
  EventBuffer events;   // time-ordered events of [t_begin, t_end)
};

/// Cuts a stream of chunks into windows. Events must come in time order (a chunk that goes back
/// in time throws std::invalid_argument naming the event). Empty windows inside gaps are
/// produced too, but not all of them: of a run of empty windows between two events, the first
/// and the last kGapContext (more than any sample looks back) are produced and the ones between
/// are skipped in whole multiples of `gap_period` (window indices then jump; SampleBuilder
/// reads a skipped window as the empty window it was). A consumer that looks
/// back at most kGapContext windows and counts windows in a divisor of gap_period (the
/// Derainer: n windows per group, passes every stride) sees what it would see without the
/// skip, and a one-day gap costs nothing. Time arithmetic is overflow-free: windows near
/// INT64_MAX end there (t_end saturates).
class Windower {
 public:
  static constexpr int64_t kGapContext = 64;
  explicit Windower(int64_t window_us = 100000, std::optional<int64_t> origin_us = std::nullopt,
                    int64_t gap_period = 1);
  void push(const EventBuffer& chunk);
  /// Marks the end of the stream: the last, partial window becomes available.
  void finish();
  /// Next complete window, if any.
  bool pop(Window& out);
  int64_t window_us() const { return window_us_; }

 private:
  int64_t index_of(int64_t t) const;  // window of t >= origin
  void open(int64_t k);               // current_ = window k (empty)
  void advance_to(int64_t k);         // closes current_, the empty windows before k, opens k
  int64_t window_us_, gap_period_;
  std::optional<int64_t> origin_;
  Window current_;
  int64_t last_in_current_ = 0;  // the latest time in current_'s range (inclusive)
  bool started_ = false, finished_ = false;
  int64_t last_t_ = 0;
  std::deque<Window> ready_;
};

/// Splits a whole buffer into windows (convenience over Windower).
std::vector<Window> split_windows(const EventBuffer& events, int64_t window_us = 100000,
                                  std::optional<int64_t> origin_us = std::nullopt);

/// One 4D sample: points of n windows, current window first. Columns are [N] unless noted.
struct Sample {
  int64_t window_index = 0;            // k, the current window
  std::vector<float> x, y;             // pixel coordinates
  std::vector<double> z;               // normalised time in [0, 1], float64 as the official loader
  std::vector<uint8_t> p;              // polarity 0/1 (the official `strength`)
  std::vector<int32_t> tn;             // 0 = current window, i = i-th previous
  std::vector<int8_t> label;           // -1 unknown, 0 background, 1 rain (the official `segment`)
  std::vector<int64_t> t;              // original timestamps, us
  std::vector<int64_t> source_window;  // [n] window index gathered for tn = i (max(0, k - i))
  std::vector<int64_t> offsets;        // [n + 1] points of tn = i are [offsets[i], offsets[i+1])
  Geometry geometry;

  size_t size() const { return x.size(); }
  size_t current_size() const { return size_t(offsets.size() > 1 ? offsets[1] : 0); }
};

/// Builds the sample of `windows[0]` from windows newest first (windows[i] is gathered with
/// tn = i). Entries may repeat (clamping at the stream start).
Sample make_sample(const std::vector<const Window*>& windows_newest_first);
/// The same from each window's events and its index k (for windows that are not Window objects,
/// e.g. shared from a WindowCache). `window_indices` has one entry per window.
Sample make_sample(const std::vector<const EventBuffer*>& events_newest_first,
                   const std::vector<int64_t>& window_indices);

/// The sample as its windows would be without rain: every event labelled rain (1) is dropped and
/// each window's z is normalised again over the events left, as make_sample does. Under the
/// official membership rule the rest is exactly the background recording; under the composite
/// rule it is the composite video's background, with the holes the rain occluded.
Sample without_rain(const Sample& s);

/// Streams samples: push windows in order; each pushed window yields its sample, with the
/// n - 1 predecessors (repeating window 0 at the start, as the official loader does).
class SampleBuilder {
 public:
  explicit SampleBuilder(int num_windows = 5);
  Sample push(Window w);
  int num_windows() const { return n_; }

 private:
  int n_;
  std::deque<Window> history_;  // newest first, at most n
  std::optional<Window> first_;
};

}  // namespace premamba
