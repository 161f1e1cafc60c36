// The point-cloud geometry on plain arrays (geometry.hpp): GridSample (transform.py:1160-1297 of
// the official code), the serialization (pointcept/models/utils/serialization: default.py,
// z_order.py, hilbert.py; structure.py:61-117), the kernel map, the MS3M window layout.
#include "premamba/geometry.hpp"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <limits>
#include <numeric>
#include <stdexcept>
#include <string>
#include <utility>

#include "engine/parallel.hpp"

namespace premamba {

CurveOrder parse_curve_order(const std::string& s) {
  if (s == "z") return CurveOrder::Z;
  if (s == "z-trans") return CurveOrder::ZTrans;
  if (s == "hilbert") return CurveOrder::Hilbert;
  if (s == "hilbert-trans") return CurveOrder::HilbertTrans;
  throw std::invalid_argument("unknown serialization order '" + s +
                              "' (expected z, z-trans, hilbert or hilbert-trans)");
}

std::string curve_order_name(CurveOrder o) {
  switch (o) {
    case CurveOrder::Z: return "z";
    case CurveOrder::ZTrans: return "z-trans";
    case CurveOrder::Hilbert: return "hilbert";
    case CurveOrder::HilbertTrans: return "hilbert-trans";
  }
  return "?";
}

const std::vector<CurveOrder>& default_curve_orders() {
  static const std::vector<CurveOrder> o = {CurveOrder::Z, CurveOrder::ZTrans, CurveOrder::Hilbert,
                                            CurveOrder::HilbertTrans};
  return o;
}

uint64_t z_order_key(uint64_t x, uint64_t y, uint64_t t, int depth) {
  uint64_t key = 0;
  for (int i = 0; i < depth; ++i)
    key |=
        ((x >> i) & 1) << (3 * i + 2) | ((y >> i) & 1) << (3 * i + 1) | ((t >> i) & 1) << (3 * i);
  return key;
}

uint64_t hilbert_key(uint64_t x, uint64_t y, uint64_t t, int depth) {
  // Skilling's inverse undo on whole words: for each bit plane q (MSB first) and dimension d,
  // invert the lower bits of x where bit q of d is set, else exchange the lower bits of x and
  // of d where they differ.
  uint64_t X[3] = {x, y, t};
  for (int j = depth - 1; j > 0; --j) {
    const uint64_t q = uint64_t(1) << j, lower = q - 1;
    for (int d = 0; d < 3; ++d) {
      if (X[d] & q) {
        X[0] ^= lower;
      } else {
        const uint64_t f = (X[0] ^ X[d]) & lower;
        X[0] ^= f;
        X[d] ^= f;
      }
    }
  }
  // Interleave MSB first (x, y, t per plane: the z-order layout), then Gray -> binary: every
  // bit becomes the XOR of itself and all bits above it.
  uint64_t key = z_order_key(X[0], X[1], X[2], depth);
  for (int s = 1; s < 64; s <<= 1) key ^= key >> s;
  return key;
}

uint64_t fnv_hash(int64_t gx, int64_t gy, int64_t gt) {
  uint64_t h = 14695981039346656037ull;
  for (int64_t v : {gx, gy, gt}) {
    h *= 1099511628211ull;
    h ^= uint64_t(v);
  }
  return h;
}

std::vector<int64_t> OrderPermutation::draw() {
  if (fixed) return *fixed;
  if (!sequence.empty()) return sequence[next++ % sequence.size()];
  std::vector<int64_t> perm = {0, 1, 2, 3};
  if (rng) std::shuffle(perm.begin(), perm.end(), *rng);
  return perm;
}

namespace geometry {

void grid_coordinates(const double* pc, int64_t n, double grid_size, int64_t* pg) {
  if (!(grid_size > 0))
    throw std::invalid_argument("grid size must be positive, got " + std::to_string(grid_size));
  // Division as the official code (coord / [1, 1, grid_size]): x / 1 is x exactly, and
  // multiplying t by 1 / grid_size would move points that sit on bin edges.
  const auto scaled = [&](int64_t i, int d) {
    return d == 2 ? pc[3 * i + 2] / grid_size : pc[3 * i + d];
  };
  // floor() by truncation and a step down (the build's baseline ISA has no rounding instruction,
  // and a libm call per coordinate was a tenth of the augmentation); exact for |v| < 2^63, the
  // range the cell indices need anyway.
  constexpr double kLimit = 9223372036854775808.0;  // 2^63
  int64_t lo[3] = {INT64_MAX, INT64_MAX, INT64_MAX};
  bool in_range = true;
  for (int64_t i = 0; i < n; ++i)
    for (int d = 0; d < 3; ++d) {
      const double v = scaled(i, d);
      const bool ok = v > -kLimit && v < kLimit;  // false for NaN too
      in_range &= ok;
      int64_t k = ok ? int64_t(v) : 0;
      k -= double(k) > v;
      pg[3 * i + d] = k;
      lo[d] = std::min(lo[d], k);
    }
  if (!in_range)  // the first bad coordinate named, found again outside the hot loop
    for (int64_t i = 0; i < n; ++i)
      for (int d = 0; d < 3; ++d) {
        const double v = scaled(i, d);
        if (!(v > -kLimit && v < kLimit))
          throw std::invalid_argument(
              "coordinate " + std::to_string(pc[3 * i + d]) + " of point " + std::to_string(i) +
              (std::isfinite(v) ? " is beyond the grid's int64 range" : " is not finite"));
      }
  for (int64_t i = 0; i < n; ++i)
    for (int d = 0; d < 3; ++d) pg[3 * i + d] -= lo[d];
}

int64_t Cells::max_count() const {
  return count.empty() ? 0 : *std::max_element(count.begin(), count.end());
}

namespace {

/// Sorts `key` ascending (unsigned) and returns the input rows in that order, ties by row: a
/// stable LSD radix sort (6 passes of 11 bits; a pass whose digit is the same for every key is
/// skipped), the order of a stable comparison sort in O(n) (4x faster on 500 K rows). The six
/// digit histograms come from one read of the keys; rows as uint32 (callers check n < 2^32).
std::vector<uint32_t> stable_radix_order(std::vector<uint64_t>& key) {
  const int64_t n = int64_t(key.size());
  constexpr int kBits = 11, kPasses = (64 + kBits - 1) / kBits;
  constexpr size_t kBuckets = size_t(1) << kBits;
  std::vector<int64_t> hist(kPasses * (kBuckets + 1), 0);  // [pass, bucket + 1]
  for (int64_t i = 0; i < n; ++i)
    for (int p = 0; p < kPasses; ++p)
      ++hist[size_t(p) * (kBuckets + 1) + ((key[size_t(i)] >> (p * kBits)) & (kBuckets - 1)) + 1];
  std::vector<uint64_t> key_tmp(static_cast<size_t>(n));
  std::vector<uint32_t> idx(static_cast<size_t>(n)), idx_tmp(static_cast<size_t>(n));
  std::iota(idx.begin(), idx.end(), 0u);
  for (int p = 0; p < kPasses; ++p) {
    int64_t* pos = hist.data() + size_t(p) * (kBuckets + 1);
    if (n == 0 || *std::max_element(pos, pos + kBuckets + 1) == n) continue;  // one digit value
    for (size_t b = 0; b < kBuckets; ++b) pos[b + 1] += pos[b];
    const int shift = p * kBits;
    for (int64_t i = 0; i < n; ++i) {
      const int64_t d = pos[(key[size_t(i)] >> shift) & (kBuckets - 1)]++;
      key_tmp[size_t(d)] = key[size_t(i)];
      idx_tmp[size_t(d)] = idx[size_t(i)];
    }
    key.swap(key_tmp);
    idx.swap(idx_tmp);
  }
  return idx;
}

}  // namespace

Cells voxel_cells(const int64_t* pg, int64_t n) {
  if (n >= (int64_t(1) << 32))
    throw std::invalid_argument("voxel_cells: " + std::to_string(n) + " points (at most 2^32 - 1)");
  std::vector<uint64_t> key(static_cast<size_t>(n));
  for (int64_t i = 0; i < n; ++i)
    key[size_t(i)] = fnv_hash(pg[3 * i], pg[3 * i + 1], pg[3 * i + 2]);
  // Unsigned hash order (numpy sorts the uint64 keys), ties by input row.
  const std::vector<uint32_t> idx = stable_radix_order(key);
  Cells c;
  c.sorted.assign(idx.begin(), idx.end());
  c.inverse.resize(static_cast<size_t>(n));
  for (int64_t k = 0; k < n; ++k) {
    if (k == 0 || key[size_t(k)] != key[size_t(k - 1)]) {  // key: the sorted hashes
      c.start.push_back(k);
      c.count.push_back(0);
    }
    ++c.count.back();
    c.inverse[size_t(idx[size_t(k)])] = int64_t(c.start.size()) - 1;
  }
  return c;
}

int serialization_depth(const int64_t* grid, int64_t n) {
  int64_t gmax = 0;
  for (int64_t i = 0; i < 3 * n; ++i) {
    if (grid[i] < 0)
      throw std::invalid_argument("grid coordinates must be non-negative, got " +
                                  std::to_string(grid[i]) + " at point " + std::to_string(i / 3));
    gmax = std::max(gmax, grid[i]);
  }
  int depth = 0;
  while ((gmax >> depth) != 0) ++depth;  // int.bit_length()
  if (depth > 16)
    throw std::invalid_argument("serialization depth " + std::to_string(depth) + " > 16");
  return depth;
}

void curve_codes(CurveOrder o, const int64_t* pg, const int64_t* pb, int64_t n, int depth,
                 int64_t* pc) {
  const bool trans = o == CurveOrder::ZTrans || o == CurveOrder::HilbertTrans;
  const bool hil = o == CurveOrder::Hilbert || o == CurveOrder::HilbertTrans;
  for (int64_t i = 0; i < n; ++i) {
    const uint64_t x = uint64_t(pg[3 * i + (trans ? 1 : 0)]),
                   y = uint64_t(pg[3 * i + (trans ? 0 : 1)]), t = uint64_t(pg[3 * i + 2]);
    const uint64_t key = hil ? hilbert_key(x, y, t, depth) : z_order_key(x, y, t, depth);
    pc[i] = int64_t(uint64_t(pb ? pb[i] : 0) << (3 * depth) | key);
  }
}

void sort_codes(const int64_t* pc, int64_t n, int64_t* po, int64_t* pi) {
  // The stable argsort: codes are non-negative (batch << 3 depth | key), so their unsigned
  // order is theirs. Callers check n < 2^32 (this runs inside their parallel loops).
  assert(n < (int64_t(1) << 32));
  std::vector<uint64_t> key(static_cast<size_t>(n));
  for (int64_t i = 0; i < n; ++i) {
    assert(pc[i] >= 0);
    key[size_t(i)] = uint64_t(pc[i]);
  }
  const std::vector<uint32_t> idx = stable_radix_order(key);
  for (int64_t j = 0; j < n; ++j) {
    po[j] = int64_t(idx[size_t(j)]);
    if (pi) pi[idx[size_t(j)]] = j;
  }
}

namespace {

constexpr int kShiftB = 48, kShiftX = 32, kShiftY = 16;
constexpr int64_t kMaxCoord = 0xFFFF;
constexpr int kVolume = 27, kCenter = 13;

inline uint64_t pack(uint64_t b, uint64_t x, uint64_t y, uint64_t t) {
  return (b << kShiftB) | (x << kShiftX) | (y << kShiftY) | t;
}

// splitmix64 finaliser: the packed keys of neighbouring sites differ only in a few low bits of
// each field, so they must be scattered before masking.
inline uint64_t mix(uint64_t k) {
  k ^= k >> 30;
  k *= 0xbf58476d1ce4e5b9ULL;
  k ^= k >> 27;
  k *= 0x94d049bb133111ebULL;
  k ^= k >> 31;
  return k;
}

/// Open addressing (linear probing, load <= 1/4: most queries are misses) keyed on (batch, x,
/// y, t) packed 16 bits each.
class SiteTable {
 public:
  explicit SiteTable(int64_t n) {
    size_t cap = 64;
    while (cap < size_t(4 * n)) cap <<= 1;
    mask_ = cap - 1;
    slots_.assign(cap, Slot{0, -1});  // row -1 marks an empty slot (every key value is valid)
  }
  /// Inserts key -> row; returns -1, or the row already holding the key.
  int32_t insert(uint64_t key, int32_t row) {
    for (size_t s = home(key);; s = (s + 1) & mask_) {
      Slot& e = slots_[s];
      if (e.row < 0) {
        e = Slot{key, row};
        return -1;
      }
      if (e.key == key) return e.row;
    }
  }
  /// First slot probed for a key.
  size_t home(uint64_t key) const { return mix(key) & mask_; }
  void prefetch(size_t slot) const { __builtin_prefetch(&slots_[slot]); }
  /// The row of key, or -1; probing starts at home(key).
  int32_t find(uint64_t key, size_t slot) const {
    for (;; slot = (slot + 1) & mask_) {
      const Slot& e = slots_[slot];
      if (e.row < 0) return -1;
      if (e.key == key) return e.row;
    }
  }

 private:
  struct Slot {
    uint64_t key;
    int32_t row;
  };
  size_t mask_ = 0;
  std::vector<Slot> slots_;
};

}  // namespace

std::array<int64_t, 27> kernel_neighbours(const int64_t* bp, const int64_t* gp, int64_t n,
                                          int32_t* out) {
  if (n > std::numeric_limits<int32_t>::max())
    throw std::invalid_argument("KernelMap: n = " + std::to_string(n) +
                                " sites do not fit the int32 table");
  const auto b_of = [&](int64_t i) { return bp ? bp[i] : 0; };
  for (int64_t i = 0; i < n; ++i) {
    if (b_of(i) < 0 || b_of(i) > kMaxCoord)
      throw std::invalid_argument("KernelMap: batch[" + std::to_string(i) + "] = " +
                                  std::to_string(b_of(i)) + " is outside [0, 65535] (16 bits)");
    for (int c = 0; c < 3; ++c) {
      const int64_t v = gp[3 * i + c];
      if (v < 0 || v > kMaxCoord)
        throw std::invalid_argument("KernelMap: grid_coord[" + std::to_string(i) + ", " +
                                    std::to_string(c) + "] = " + std::to_string(v) +
                                    " is outside [0, 65535] (16 bits per coordinate)");
    }
  }
  // Filled serially (so that a duplicate is reported with both rows), then queried for the 27
  // neighbours of every site in parallel.
  SiteTable table(n);
  for (int64_t i = 0; i < n; ++i) {
    const int32_t prev = table.insert(pack(uint64_t(b_of(i)), uint64_t(gp[3 * i]),
                                           uint64_t(gp[3 * i + 1]), uint64_t(gp[3 * i + 2])),
                                      int32_t(i));
    if (prev >= 0)
      throw std::invalid_argument("KernelMap: rows " + std::to_string(prev) + " and " +
                                  std::to_string(i) + " are the same site (batch " +
                                  std::to_string(b_of(i)) + ", grid_coord " +
                                  std::to_string(gp[3 * i]) + ", " + std::to_string(gp[3 * i + 1]) +
                                  ", " + std::to_string(gp[3 * i + 2]) + ")");
  }
  // No exceptions inside: lookups cannot fail. Per site, the 26 home slots are computed and
  // prefetched first so that the table reads overlap (the loop is bound by memory latency).
  engine::parallel_for(0, n, 256, [&](int64_t begin, int64_t end) {
    uint64_t keys[kVolume];
    size_t slots[kVolume];
    bool inside[kVolume];
    for (int64_t p = begin; p < end; ++p) {
      const int64_t b = b_of(p), x = gp[3 * p], y = gp[3 * p + 1], t = gp[3 * p + 2];
      for (int k = 0; k < kVolume; ++k) {
        const int64_t nx = x + k / 9 - 1, ny = y + k / 3 % 3 - 1, nt = t + k % 3 - 1;
        inside[k] = k != kCenter && nx >= 0 && ny >= 0 && nt >= 0 && nx <= kMaxCoord &&
                    ny <= kMaxCoord && nt <= kMaxCoord;
        if (!inside[k]) continue;
        keys[k] = pack(uint64_t(b), uint64_t(nx), uint64_t(ny), uint64_t(nt));
        slots[k] = table.home(keys[k]);
        table.prefetch(slots[k]);
      }
      int32_t* row = out + p * kVolume;
      for (int k = 0; k < kVolume; ++k) row[k] = inside[k] ? table.find(keys[k], slots[k]) : -1;
      row[kCenter] = int32_t(p);
    }
  });
  std::array<int64_t, 27> counts{};
  for (int64_t p = 0; p < n; ++p)
    for (int k = 0; k < kVolume; ++k) counts[size_t(k)] += out[p * kVolume + k] >= 0;
  return counts;
}

int64_t WindowLayout::B() const {
  return int64_t(batch_begin.size()) - 1;
}

WindowLayout window_layout(const int64_t* order, const int64_t* tn, int64_t n, int64_t windows) {
  WindowLayout l;
  l.n = n;
  l.L = n;
  l.BT = windows;
  l.order = order;
  l.batch_begin = {0, n};
  // PRE_Mamba.py:135-142: sptn_inds = the positions whose point is in window w, ascending, for
  // w = 0 .. BT-1 (a stable counting sort of tn[order]).
  std::vector<int64_t> count(size_t(windows), 0);
  for (int64_t i = 0; i < n; ++i) {
    if (tn[i] < 0 || tn[i] >= windows)
      throw std::invalid_argument("window_layout: tn[" + std::to_string(i) +
                                  "] = " + std::to_string(tn[i]) + " is outside [0, " +
                                  std::to_string(windows) + ")");
    ++count[size_t(tn[i])];
  }
  l.BT_L = windows ? *std::max_element(count.begin(), count.end()) : 0;
  l.window_begin.assign(size_t(windows) + 1, 0);
  for (int64_t w = 0; w < windows; ++w)
    l.window_begin[size_t(w) + 1] = l.window_begin[size_t(w)] + count[size_t(w)];
  l.sptn.resize(size_t(n));
  std::vector<int64_t> next(l.window_begin.begin(), l.window_begin.end() - 1);
  for (int64_t j = 0; j < n; ++j) l.sptn[size_t(next[size_t(tn[order[j]])]++)] = j;
  return l;
}

}  // namespace geometry
}  // namespace premamba
