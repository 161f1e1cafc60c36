// Kernel map: the tensor form of geometry::kernel_neighbours (an open-addressing hash table on
// the packed sites, queried for the 27 neighbours of every site in parallel).
#include "premamba/kernel_map.hpp"

#include <limits>
#include <stdexcept>

#include "premamba/geometry.hpp"

namespace premamba {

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
  n_ = n;
  nbr_ = torch::empty({n, kVolume}, torch::kInt32);  // [n, 27]
  try {
    tap_counts_ = geometry::kernel_neighbours(b64.data_ptr<int64_t>(), g64.data_ptr<int64_t>(), n,
                                              nbr_.data_ptr<int32_t>());
  } catch (const std::invalid_argument& e) {
    TORCH_CHECK(false, e.what());
  }
}

int64_t KernelMap::pair_count() const {
  int64_t s = 0;
  for (int64_t c : tap_counts_) s += c;
  return s;
}

}  // namespace premamba
