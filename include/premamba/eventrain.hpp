// EventRain-27K dataset layouts, as the official loaders read them:
//
// Synthetic (pointcept/datasets/synthetic_multi_scans.py):
//   <root>/sythetic/merge_data/<R>mm/<10-digit index>.npz   rainy windows (x, y, t, p)
//   <root>/sythetic/raw_data/<10-digit index>.npz           the same windows without rain
//   (the official folder name is misspelled "sythetic"; "synthetic" is accepted too).
//   Label of a merge_data event: background (0) when its exact (x, y, t) occurs in the raw_data
//   window of the same index, else rain (1).
//   Splits by intensity R: train 1 10 15 17 25 30 40 60 75 100 175 200, val 50, test 5.
// EVK4 (pointcept/datasets/EVK4_multi_scans.py):
//   <root>/scene<S>/merge_data/rain_<N>/<10-digit index>.npz
//   <root>/scene<S>/labels/labels_<N>/labels_<10-digit index>.npy   per-event labels
//   Splits per scene (scene1: train 1, val 4, test 2 3; scene2: train 3 9, val 4 6, test 1 2 5 10;
//   scene3: train 4 10, val 6 8, test 2 9; scene4: train 1 3, val 4 9, test 2 6 13).
// Samples gather windows max(0, k - i), i = 0..n-1, of the same folder; a missing or empty window
// is skipped (its tn = i is simply absent), as the official loaders do.
#pragma once

#include <cstddef>
#include <functional>
#include <list>
#include <memory>
#include <mutex>
#include <string>
#include <unordered_map>
#include <vector>

#include "premamba/events.hpp"
#include "premamba/windows.hpp"

namespace premamba {

enum class EventRainLayout { Auto, Synthetic, Evk4 };

struct EventRainWindowRef {
  std::string events_path;  // merge_data .npz
  std::string label_path;   // raw_data .npz (synthetic) or labels .npy (EVK4)
  std::string group;        // "50mm" or "scene2/rain_4": the rain intensity / sequence
  int64_t index = 0;        // the 10-digit window index
};

/// Decoded, labelled windows kept in memory between samples and epochs (tonic's
/// MemoryCachedDataset, bounded): a sample gathers num_windows windows, so every window is read
/// by that many samples an epoch, and again every epoch. Least recently used out first beyond
/// `capacity_bytes` (0 keeps nothing). Thread-safe; a window that two threads miss at once is
/// decoded by both and kept once. Files are assumed not to change while the cache lives.
class WindowCache {
 public:
  explicit WindowCache(size_t capacity_bytes) : capacity_(capacity_bytes) {}
  /// The window stored under `key`, else `load()`'s result (kept when it fits). Exceptions of
  /// `load` pass through and nothing is kept.
  std::shared_ptr<const EventBuffer> get(const std::string& key,
                                         const std::function<EventBuffer()>& load);
  size_t capacity_bytes() const { return capacity_; }
  size_t bytes() const;   // held now
  size_t hits() const;    // get() answered from memory
  size_t misses() const;  // get() that called load()

 private:
  using Entry = std::pair<std::string, std::shared_ptr<const EventBuffer>>;
  const size_t capacity_;
  mutable std::mutex mutex_;
  std::list<Entry> lru_;  // most recent first
  std::unordered_map<std::string, std::list<Entry>::iterator> index_;
  size_t bytes_ = 0, hits_ = 0, misses_ = 0;
};

/// Bytes an event buffer holds (its columns' capacities).
size_t event_buffer_bytes(const EventBuffer& e);

class EventRainDataset {
 public:
  /// `split`: "train", "val", "test", "all" (every folder found), or a comma-separated list of
  /// groups ("5mm,50mm" or "scene2/rain_4"). Throws std::invalid_argument when the root does not
  /// hold the layout, naming what was looked for.
  EventRainDataset(const std::string& root, const std::string& split = "all",
                   EventRainLayout layout = EventRainLayout::Auto);
  EventRainLayout layout() const { return layout_; }
  size_t size() const { return refs_.size(); }
  const EventRainWindowRef& ref(size_t i) const { return refs_.at(i); }
  const std::vector<EventRainWindowRef>& refs() const { return refs_; }
  /// Events of one window with their labels.
  EventBuffer load_window(size_t i) const;
  /// The 4D sample of window i with its n - 1 predecessors (the official get_multi_data).
  Sample load_sample(size_t i, int num_windows = 5) const;
  /// Windows are then read through `cache` (shareable between datasets; null: read every time).
  void set_cache(std::shared_ptr<WindowCache> cache) { cache_ = std::move(cache); }

 private:
  EventBuffer load_file(const std::string& events_path, const std::string& label_path) const;
  std::shared_ptr<const EventBuffer> load_shared(const std::string& events_path,
                                                 const std::string& label_path) const;
  std::shared_ptr<WindowCache> cache_;
  EventRainLayout layout_;
  std::string root_;
  std::vector<EventRainWindowRef> refs_;
};

/// Synthetic labels by exact (x, y, t) membership: 0 where the merged event occurs in `clean`,
/// else 1. A hash set over the clean events, O(N + M).
std::vector<int8_t> label_by_membership(const EventBuffer& merged, const EventBuffer& clean);

/// Reads a label file (.npy plain array, or a .npz holding one array) as int8 -1/0/1.
std::vector<int8_t> read_label_file(const std::string& path);

}  // namespace premamba
