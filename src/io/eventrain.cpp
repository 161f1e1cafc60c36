#include "premamba/eventrain.hpp"

#include <algorithm>
#include <filesystem>
#include <map>
#include <regex>
#include <set>
#include <sstream>
#include <stdexcept>
#include <unordered_set>

#include "io_internal.hpp"
#include "premamba/io.hpp"

namespace fs = std::filesystem;

namespace premamba {
namespace {

std::string index_name(int64_t idx) {
  char b[32];
  std::snprintf(b, sizeof b, "%010lld", (long long)idx);
  return b;
}

std::vector<std::string> split_list(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ','))
    if (!item.empty()) out.push_back(item);
  return out;
}

fs::path synthetic_dir(const fs::path& root) {
  for (const char* name : {"sythetic", "synthetic"})
    if (fs::is_directory(root / name / "merge_data")) return root / name;
  return {};
}

// Official splits (synthetic_multi_scans.py, EVK4_multi_scans.py).
const std::map<std::string, std::vector<int>> kSyntheticSplits = {
    {"train", {1, 10, 15, 17, 25, 30, 40, 60, 75, 100, 175, 200}}, {"val", {50}}, {"test", {5}}};
const std::map<std::string, std::map<std::string, std::vector<int>>> kEvk4Splits = {
    {"scene1", {{"train", {1}}, {"val", {4}}, {"test", {2, 3}}}},
    {"scene2", {{"train", {3, 9}}, {"val", {4, 6}}, {"test", {1, 2, 5, 10}}}},
    {"scene3", {{"train", {4, 10}}, {"val", {6, 8}}, {"test", {2, 9}}}},
    {"scene4", {{"train", {1, 3}}, {"val", {4, 9}}, {"test", {2, 6, 13}}}},
};

std::vector<std::pair<int64_t, fs::path>> indexed_npz(const fs::path& dir) {
  static const std::regex kName(R"((\d+)\.npz)");
  std::vector<std::pair<int64_t, fs::path>> out;
  for (const auto& e : fs::directory_iterator(dir)) {
    std::smatch m;
    const std::string name = e.path().filename().string();
    if (e.is_regular_file() && std::regex_match(name, m, kName))
      out.emplace_back(std::stoll(m[1]), e.path());
  }
  std::sort(out.begin(), out.end());
  return out;
}

struct XytKey {
  int64_t t;
  uint16_t x, y;
  bool operator==(const XytKey& o) const { return t == o.t && x == o.x && y == o.y; }
};
struct XytHash {
  size_t operator()(const XytKey& k) const {
    uint64_t h = uint64_t(k.t) * 0x9E3779B97F4A7C15ull ^ (uint64_t(k.x) << 16 | k.y);
    h ^= h >> 31;
    h *= 0xBF58476D1CE4E5B9ull;
    return size_t(h ^ (h >> 29));
  }
};

}  // namespace

size_t event_buffer_bytes(const EventBuffer& e) {
  return e.x.capacity() * sizeof(uint16_t) + e.y.capacity() * sizeof(uint16_t) +
         e.t.capacity() * sizeof(int64_t) + e.p.capacity() * sizeof(uint8_t) +
         e.label.capacity() * sizeof(int8_t) + e.prob.capacity() * sizeof(float) +
         sizeof(EventBuffer);
}

std::shared_ptr<const EventBuffer> WindowCache::get(const std::string& key,
                                                    const std::function<EventBuffer()>& load) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (auto it = index_.find(key); it != index_.end()) {
      lru_.splice(lru_.begin(), lru_, it->second);
      ++hits_;
      return it->second->second;
    }
    ++misses_;
  }
  auto loaded = std::make_shared<const EventBuffer>(load());  // decoded outside the lock
  const size_t size = event_buffer_bytes(*loaded) + key.size();
  std::lock_guard<std::mutex> lock(mutex_);
  if (auto it = index_.find(key); it != index_.end()) return it->second->second;  // raced
  if (size > capacity_) return loaded;
  while (bytes_ + size > capacity_) {
    const Entry& old = lru_.back();
    bytes_ -= event_buffer_bytes(*old.second) + old.first.size();
    index_.erase(old.first);
    lru_.pop_back();
  }
  lru_.emplace_front(key, loaded);
  index_[key] = lru_.begin();
  bytes_ += size;
  return loaded;
}

size_t WindowCache::bytes() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return bytes_;
}
size_t WindowCache::hits() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return hits_;
}
size_t WindowCache::misses() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return misses_;
}

std::vector<int8_t> label_by_membership(const EventBuffer& merged, const EventBuffer& clean) {
  const auto sorted = [](const EventBuffer& e) { return std::is_sorted(e.t.begin(), e.t.end()); };
  if (sorted(merged) && sorted(clean)) {
    // Both in time order (as recordings are): a merge by t, then (x, y) among the clean events
    // of that timestamp. The same labels as the set below, without hashing every event.
    std::vector<int8_t> label(merged.size());
    size_t lo = 0;
    for (size_t i = 0; i < merged.size(); ++i) {
      const int64_t t = merged.t[i];
      while (lo < clean.size() && clean.t[lo] < t) ++lo;
      bool found = false;
      for (size_t k = lo; k < clean.size() && clean.t[k] == t && !found; ++k)
        found = clean.x[k] == merged.x[i] && clean.y[k] == merged.y[i];
      label[i] = found ? kLabelBackground : kLabelRain;
    }
    return label;
  }
  std::unordered_set<XytKey, XytHash> set;
  set.reserve(clean.size() * 2);
  for (size_t i = 0; i < clean.size(); ++i) set.insert({clean.t[i], clean.x[i], clean.y[i]});
  std::vector<int8_t> label(merged.size());
  for (size_t i = 0; i < merged.size(); ++i)
    label[i] = set.count({merged.t[i], merged.x[i], merged.y[i]}) ? kLabelBackground : kLabelRain;
  return label;
}

std::vector<int8_t> read_label_file(const std::string& path) {
  auto src = open_file_source(path);
  return io::parse_label_file(*src);
}

EventRainDataset::EventRainDataset(const std::string& root, const std::string& split,
                                   EventRainLayout layout)
    : layout_(layout), root_(root) {
  const fs::path r(root);
  if (!fs::is_directory(r)) throw std::invalid_argument(root + ": not a directory");
  const fs::path syn = synthetic_dir(r);
  std::vector<fs::path> scenes;
  for (const auto& e : fs::directory_iterator(r))
    if (e.is_directory() && e.path().filename().string().rfind("scene", 0) == 0 &&
        fs::is_directory(e.path() / "merge_data"))
      scenes.push_back(e.path());
  std::sort(scenes.begin(), scenes.end());
  if (layout_ == EventRainLayout::Auto)
    layout_ = !syn.empty() ? EventRainLayout::Synthetic
              : !scenes.empty()
                  ? EventRainLayout::Evk4
                  : throw std::invalid_argument(
                        root +
                        ": no EventRain-27K layout found (expected "
                        "sythetic/merge_data/<R>mm/ or scene<S>/merge_data/rain_<N>/)");
  const bool named_split = split == "train" || split == "val" || split == "test" || split == "all";
  const std::vector<std::string> wanted =
      named_split ? std::vector<std::string>{} : split_list(split);

  if (layout_ == EventRainLayout::Synthetic) {
    if (syn.empty()) throw std::invalid_argument(root + ": no sythetic/merge_data directory");
    std::vector<std::string> groups;
    if (split == "all") {
      for (const auto& e : fs::directory_iterator(syn / "merge_data"))
        if (e.is_directory()) groups.push_back(e.path().filename().string());
    } else if (named_split) {
      for (int mm : kSyntheticSplits.at(split)) groups.push_back(std::to_string(mm) + "mm");
    } else {
      groups = wanted;
    }
    std::sort(groups.begin(), groups.end(), [](const std::string& a, const std::string& b) {
      return std::atoi(a.c_str()) < std::atoi(b.c_str());
    });
    for (const auto& g : groups) {
      const fs::path dir = syn / "merge_data" / g;
      if (!fs::is_directory(dir)) {
        if (named_split) continue;  // the official loader skips intensities that are absent
        throw std::invalid_argument(dir.string() + ": no such intensity folder");
      }
      for (const auto& [idx, path] : indexed_npz(dir))
        refs_.push_back(
            {path.string(), (syn / "raw_data" / (index_name(idx) + ".npz")).string(), g, idx});
    }
  } else {
    for (const auto& scene : scenes) {
      const std::string sname = scene.filename().string();
      std::vector<int> seqs;
      if (split == "all" || !named_split) {
        static const std::regex kRain(R"(rain_(\d+))");
        for (const auto& e : fs::directory_iterator(scene / "merge_data")) {
          std::smatch m;
          const std::string n = e.path().filename().string();
          if (e.is_directory() && std::regex_match(n, m, kRain)) seqs.push_back(std::stoi(m[1]));
        }
      } else if (auto it = kEvk4Splits.find(sname); it != kEvk4Splits.end()) {
        seqs = it->second.at(split);
      }
      std::sort(seqs.begin(), seqs.end());
      for (int seq : seqs) {
        const std::string group = sname + "/rain_" + std::to_string(seq);
        if (!named_split && std::find(wanted.begin(), wanted.end(), group) == wanted.end())
          continue;
        const fs::path dir = scene / "merge_data" / ("rain_" + std::to_string(seq));
        if (!fs::is_directory(dir)) continue;
        for (const auto& [idx, path] : indexed_npz(dir))
          refs_.push_back({path.string(),
                           (scene / "labels" / ("labels_" + std::to_string(seq)) /
                            ("labels_" + index_name(idx) + ".npy"))
                               .string(),
                           group, idx});
      }
    }
  }
  if (refs_.empty()) throw std::invalid_argument(root + ": no windows for split '" + split + "'");
}

EventBuffer EventRainDataset::load_file(const std::string& events_path,
                                        const std::string& label_path) const {
  ReadOptions o;
  o.format = Format::Npz;
  EventBuffer ev = read_events(events_path, o);
  if (layout_ == EventRainLayout::Synthetic) {
    if (!fs::exists(label_path))
      throw std::invalid_argument(events_path + ": clean window " + label_path + " missing");
    ev.label = label_by_membership(ev, read_events(label_path, o));
  } else {
    auto l = read_label_file(label_path);
    if (l.size() != ev.size())
      throw FormatError(label_path, "",
                        "has " + std::to_string(l.size()) + " labels, " + events_path + " has " +
                            std::to_string(ev.size()) + " events");
    ev.label = std::move(l);
  }
  return ev;
}

std::shared_ptr<const EventBuffer> EventRainDataset::load_shared(
    const std::string& events_path, const std::string& label_path) const {
  const auto load = [&] { return load_file(events_path, label_path); };
  if (!cache_) return std::make_shared<const EventBuffer>(load());
  // The pair names the window: the same merge_data file may be labelled by another file.
  return cache_->get(events_path + '\n' + label_path, load);
}

EventBuffer EventRainDataset::load_window(size_t i) const {
  const auto& r = ref(i);
  return *load_shared(r.events_path, r.label_path);
}

Sample EventRainDataset::load_sample(size_t i, int num_windows) const {
  const auto& cur = ref(i);
  const fs::path dir = fs::path(cur.events_path).parent_path();
  std::vector<std::shared_ptr<const EventBuffer>> windows;  // kept alive while the sample is made
  std::vector<const EventBuffer*> events;
  std::vector<int64_t> indices;
  std::vector<int> tns;
  for (int k = 0; k < num_windows; ++k) {
    const int64_t idx = std::max<int64_t>(0, cur.index - k);
    const fs::path ev_path = dir / (index_name(idx) + ".npz");
    if (!fs::exists(ev_path)) continue;  // official: skipped
    std::string label_path = cur.label_path;
    const std::string from = index_name(cur.index), to = index_name(idx);
    label_path.replace(label_path.rfind(from), from.size(), to);
    if (layout_ == EventRainLayout::Evk4 && !fs::exists(label_path)) continue;  // official: skipped
    windows.push_back(load_shared(ev_path.string(), label_path));
    events.push_back(windows.back().get());
    indices.push_back(idx);
    tns.push_back(k);
  }
  if (events.empty()) throw std::invalid_argument(cur.events_path + ": window missing");
  // make_sample numbers windows by position; rebuild with the official tn = k of each window.
  Sample s = make_sample(events, indices);
  for (size_t w = 0; w < events.size(); ++w)
    for (int64_t j = s.offsets[w]; j < s.offsets[w + 1]; ++j) s.tn[size_t(j)] = tns[w];
  return s;
}

}  // namespace premamba
