// Kernel map: an open-addressing hash table (linear probing, load <= 1/4) keyed on
// (batch, x, y, t) packed 16 bits each into 64 bits, filled serially (so that duplicates are
// reported with both rows), then queried for the 27 neighbours of every site in parallel.
#include "premamba/kernel_map.hpp"

#include <ATen/Parallel.h>

#include <limits>
#include <vector>

namespace premamba {
namespace {

constexpr int kShiftB = 48, kShiftX = 32, kShiftY = 16;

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

class SiteTable {
 public:
  explicit SiteTable(int64_t n) {
    size_t cap = 64;
    while (cap < size_t(4 * n)) cap <<= 1;  // load <= 1/4: most queries are misses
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

KernelMap::KernelMap(const torch::Tensor& batch, const torch::Tensor& grid_coord) {
  TORCH_CHECK(batch.defined() && grid_coord.defined(),
              "KernelMap: batch and grid_coord must be defined");
  TORCH_CHECK(batch.dim() == 1, "KernelMap: batch must be [n], got ", batch.sizes());
  TORCH_CHECK(grid_coord.dim() == 2 && grid_coord.size(1) == 3,
              "KernelMap: grid_coord must be [n, 3], got ", grid_coord.sizes());
  TORCH_CHECK(batch.size(0) == grid_coord.size(0), "KernelMap: batch ", batch.sizes(),
              " and grid_coord ", grid_coord.sizes(), " differ in n");
  TORCH_CHECK(!batch.is_floating_point() && !batch.is_complex() && batch.scalar_type() != at::kBool,
              "KernelMap: batch must be an integer tensor, got ", batch.scalar_type());
  TORCH_CHECK(!grid_coord.is_floating_point() && !grid_coord.is_complex() &&
                  grid_coord.scalar_type() != at::kBool,
              "KernelMap: grid_coord must be an integer tensor, got ", grid_coord.scalar_type());
  TORCH_CHECK(batch.device().is_cpu() && grid_coord.device().is_cpu(),
              "KernelMap: batch and grid_coord must be CPU tensors (got ", batch.device(), ", ",
              grid_coord.device(), ")");
  const int64_t n = batch.size(0);
  TORCH_CHECK(n <= std::numeric_limits<int32_t>::max(), "KernelMap: n = ", n,
              " sites do not fit the int32 table");

  const torch::Tensor b64 = batch.to(torch::kInt64).contiguous();       // [n]
  const torch::Tensor g64 = grid_coord.to(torch::kInt64).contiguous();  // [n, 3]
  const int64_t* bp = b64.data_ptr<int64_t>();
  const int64_t* gp = g64.data_ptr<int64_t>();
  for (int64_t i = 0; i < n; ++i) {
    TORCH_CHECK(bp[i] >= 0 && bp[i] <= kMaxCoord, "KernelMap: batch[", i, "] = ", bp[i],
                " is outside [0, ", kMaxCoord, "] (16 bits)");
    for (int c = 0; c < 3; ++c) {
      const int64_t v = gp[3 * i + c];
      TORCH_CHECK(v >= 0 && v <= kMaxCoord, "KernelMap: grid_coord[", i, ", ", c, "] = ", v,
                  " is outside [0, ", kMaxCoord, "] (16 bits per coordinate)");
    }
  }

  SiteTable table(n);
  for (int64_t i = 0; i < n; ++i) {
    const int32_t prev = table.insert(pack(uint64_t(bp[i]), uint64_t(gp[3 * i]),
                                           uint64_t(gp[3 * i + 1]), uint64_t(gp[3 * i + 2])),
                                      int32_t(i));
    TORCH_CHECK(prev < 0, "KernelMap: rows ", prev, " and ", i, " are the same site (batch ", bp[i],
                ", grid_coord ", gp[3 * i], ", ", gp[3 * i + 1], ", ", gp[3 * i + 2], ")");
  }

  n_ = n;
  nbr_ = torch::empty({n, kVolume}, torch::kInt32);  // [n, 27]
  int32_t* out = nbr_.data_ptr<int32_t>();
  // No exceptions inside: lookups cannot fail. Per site, the 26 home slots are computed and
  // prefetched first so that the table reads overlap (the loop is bound by memory latency).
  at::parallel_for(0, n, 256, [&](int64_t begin, int64_t end) {
    uint64_t keys[kVolume];
    size_t slots[kVolume];
    bool inside[kVolume];
    for (int64_t p = begin; p < end; ++p) {
      const int64_t b = bp[p], x = gp[3 * p], y = gp[3 * p + 1], t = gp[3 * p + 2];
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

  for (int64_t p = 0; p < n; ++p)
    for (int k = 0; k < kVolume; ++k) tap_counts_[size_t(k)] += out[p * kVolume + k] >= 0;
}

int64_t KernelMap::pair_count() const {
  int64_t s = 0;
  for (int64_t c : tap_counts_) s += c;
  return s;
}

}  // namespace premamba
