// Point-cloud geometry of PRE-Mamba: voxelization (the official GridSample), serialization along
// space-filling curves. Integer geometry only, no autograd (features live in model/).
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include "premamba/geometry.hpp"  // CurveOrder, curve keys, fnv_hash, the array-level cores

namespace premamba {

/// pointcept's GridSample as modified by the PRE-Mamba authors (transform.py:1160-1297):
/// scaled = coord / [1, 1, grid_size] in float64 (x and y stay in pixels, only the normalised
/// time is binned; divided, not multiplied: 0.3 / 0.1 = 2.999... -> bin 2), grid = floor(scaled)
/// minus its column minimum. coord: [n, 3] float64 (x, y, t_norm). Returns [n, 3] int64.
torch::Tensor grid_coordinates(const torch::Tensor& coord, double grid_size);

/// fnv_hash (geometry.hpp) of every row. (The window index tn is not hashed: events of
/// different windows in one cell collide.)
torch::Tensor fnv_hash(const torch::Tensor& grid_coord);  // [n, 3] -> [n] (int64 bit pattern)

/// Cells of a voxelization: points sorted by (hash, input row) — a stable order, where the
/// official code uses numpy's unstable argsort (its tie order is not portable).
struct VoxelCells {
  torch::Tensor grid_coord;  // [n, 3] int64, of every input point
  torch::Tensor sorted;      // [n] input rows in (hash, row) order
  torch::Tensor start;       // [m] first position of each cell in `sorted` (cells in hash order)
  torch::Tensor count;       // [m] points per cell
  torch::Tensor inverse;     // [n] input row -> cell
};
VoxelCells voxel_cells(const torch::Tensor& coord, double grid_size);

/// 'train' mode: one point per cell, drawn with `rng` (`sorted[start + r % count]`, r uniform
/// below the largest count, as the official code draws it). Returns the chosen input rows [m]
/// in cell (hash) order.
torch::Tensor grid_sample_train(const VoxelCells& cells, std::mt19937_64& rng);
/// 'test' mode: count.max() fragments; fragment i takes, from every cell, its (i % count)-th
/// point. Returns the input rows of each fragment, [m] each, in cell order.
std::vector<torch::Tensor> grid_sample_test(const VoxelCells& cells);

struct Serialization {
  int depth = 0;          // bits per coordinate: bit_length(max grid coordinate)
  torch::Tensor code;     // [k, n] int64: batch << 3 depth | curve key
  torch::Tensor order;    // [k, n] int64: argsort of each row (codes are unique)
  torch::Tensor inverse;  // [k, n] int64: inverse[order] = arange
};
/// structure.py:61-117 (Point.serialization). grid_coord [n, 3] int64 >= 0, batch [n] int64.
/// Throws std::invalid_argument when depth > 16 or the batch bits do not fit 63 bits.
Serialization serialize(const torch::Tensor& grid_coord, const torch::Tensor& batch,
                        const std::vector<CurveOrder>& orders);
/// order[r] = the stable argsort of code[r] and inverse[r] its inverse, for code [k, n] int64
/// (rows in parallel). What serialize and the pooled serialization sort with.
void sort_code_rows(const torch::Tensor& code, torch::Tensor& order, torch::Tensor& inverse);

/// Point.__init__ (structure.py:40-58): batch index per point from cumulative offsets [B].
torch::Tensor batch_from_offset(const torch::Tensor& offset);
/// bt = (number of distinct tn values, i.e. bincount length) * batch + tn.
torch::Tensor window_major_index(const torch::Tensor& tn, const torch::Tensor& batch);

}  // namespace premamba
