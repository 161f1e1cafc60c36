// The point-cloud geometry of PRE-Mamba on plain arrays, without LibTorch: the official
// GridSample's grid and cells, the space-filling-curve codes and their sort, the submanifold
// kernel map and the MS3M window layout. cloud.hpp, kernel_map.hpp and mssm.hpp wrap these for
// the LibTorch modules; the runtime calls them directly. Arrays are row-major, sizes in
// elements; errors are std::invalid_argument naming the point or value.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <random>
#include <string>
#include <vector>

namespace premamba {

/// Serialization orders of `pointcept/models/utils/serialization` (default.py, z_order.py,
/// hilbert.py).
enum class CurveOrder { Z, ZTrans, Hilbert, HilbertTrans };
CurveOrder parse_curve_order(const std::string& name);  // "z", "z-trans", "hilbert", ...
std::string curve_order_name(CurveOrder o);
/// The default orders of the official config: z, z-trans, hilbert, hilbert-trans.
const std::vector<CurveOrder>& default_curve_orders();

/// 3-bit interleaved Morton key over `depth` bits: x -> bit 3i+2, y -> 3i+1, t -> 3i.
uint64_t z_order_key(uint64_t x, uint64_t y, uint64_t t, int depth);
/// Skilling's Hilbert transform (AIP Conf. Proc. 707, 2004) with 3 dims and `depth` bits, read
/// MSB first as pointcept's hilbert.encode does.
uint64_t hilbert_key(uint64_t x, uint64_t y, uint64_t t, int depth);

/// The FNV-1a-style 64-bit hash of the official `fnv_hash_vec` over the three grid columns:
/// h = 14695981039346656037; for each column: h = h * 1099511628211 (mod 2^64); h ^= column.
uint64_t fnv_hash(int64_t gx, int64_t gy, int64_t gt);

/// How stage 1 permutes its four serialization orders in every forward pass (the official
/// SerializedPooling draws torch.randperm(4) even in eval mode).
struct OrderPermutation {
  /// Fixed permutation (golden tests give the official one).
  std::optional<std::vector<int64_t>> fixed;
  /// Otherwise fixed permutations used in turn, one per forward pass (the official tester's
  /// fragments each draw their own; the golden files record them).
  std::vector<std::vector<int64_t>> sequence;
  size_t next = 0;
  /// Otherwise drawn from this generator (seeded: derain is deterministic).
  std::mt19937_64* rng = nullptr;
  std::vector<int64_t> draw();
};

namespace geometry {

/// GridSample's grid (transform.py:1160-1297 as the PRE-Mamba authors changed it): floor of
/// coord / [1, 1, grid_size] in float64 minus its column minimum. coord [n, 3] (x, y, t_norm),
/// grid [n, 3] out. Throws for a coordinate that is not finite or beyond int64.
void grid_coordinates(const double* coord, int64_t n, double grid_size, int64_t* grid);

/// Cells of a voxelization: points sorted by (unsigned hash, input row).
struct Cells {
  std::vector<int64_t> sorted;   // [n] input rows in (hash, row) order
  std::vector<int64_t> start;    // [m] first position of each cell in `sorted`
  std::vector<int64_t> count;    // [m] points per cell
  std::vector<int64_t> inverse;  // [n] input row -> cell
  int64_t max_count() const;
};
/// grid [n, 3] -> its cells (a stable radix sort of the hashes).
Cells voxel_cells(const int64_t* grid, int64_t n);

/// bit_length(max grid coordinate); throws when > 16 or when a coordinate is negative.
int serialization_depth(const int64_t* grid, int64_t n);
/// Codes of one curve: batch << 3 depth | key, for grid [n, 3] and batch [n] (null: all 0).
void curve_codes(CurveOrder o, const int64_t* grid, const int64_t* batch, int64_t n, int depth,
                 int64_t* code);
/// order = the stable argsort of code [n] (non-negative, n < 2^32: the caller checks) and
/// inverse its inverse (inverse[order[j]] = j; null: not wanted).
void sort_codes(const int64_t* code, int64_t n, int64_t* order, int64_t* inverse);

/// The 27 neighbours of every site of a 3x3x3 submanifold convolution (kernel_map.hpp): nbr
/// [n, 27] input row per tap r0 * 9 + r1 * 3 + r2 for offset (r - 1), -1 where none, the
/// centre tap the site itself. batch [n] (null: all 0), grid [n, 3], every value in [0, 65535];
/// throws naming the row for a value outside it or for two rows on one site. Returns the valid
/// pairs per tap.
std::array<int64_t, 27> kernel_neighbours(const int64_t* batch, const int64_t* grid, int64_t n,
                                          int32_t* nbr);

/// The MS3M sequences of one serialization order for a batch of one (mssm.hpp MssmSequences):
/// the multi sequence is the whole order, the single sequences its positions grouped by window.
struct WindowLayout {
  int64_t n = 0, L = 0, BT = 0, BT_L = 0;
  const int64_t* order = nullptr;     // [n] position -> point (the caller's array, not copied)
  std::vector<int64_t> batch_begin;   // [2] 0, n
  std::vector<int64_t> sptn;          // [n] positions by window, ascending within one
  std::vector<int64_t> window_begin;  // [BT + 1]
  int64_t B() const;                  // batch elements (1)
};
/// order [n] (a permutation, which must outlive the layout), tn [n] window of each point in
/// [0, windows).
WindowLayout window_layout(const int64_t* order, const int64_t* tn, int64_t n, int64_t windows);

}  // namespace geometry
}  // namespace premamba
