// Kernel map of a 3x3x3 submanifold convolution (spconv SubMConv3d, see
// ../shared/golden/SPCONV_SEMANTICS.md): for every active site p and kernel tap r = (r0, r1, r2)
// in {0,1,2}^3, the input row that sits at p + (r - 1) in the same batch element, or -1.
// Integer geometry only (no autograd). Built once per stage from (batch, grid_coord) and shared by
// every block of the stage (spconv's indice_key); the future CUDA forward and the backward pass
// read the same table.
#pragma once

#include <torch/torch.h>

#include <array>
#include <cstdint>

namespace premamba {

class KernelMap {
 public:
  static constexpr int kSize = 3;     // kernel extent per axis
  static constexpr int kVolume = 27;  // taps
  static constexpr int kCenter = 13;  // tap (1, 1, 1): the site itself
  /// Largest coordinate / batch value: each is packed into 16 bits of a 64-bit hash key.
  static constexpr int64_t kMaxCoord = 0xFFFF;

  /// Tap index of kernel position (r0, r1, r2): r0 pairs with grid x (grid_coord[:, 0]), r1 with
  /// y, r2 with the time bin; row-major like spconv's filter reshape (out, 27, in).
  static constexpr int tap(int r0, int r1, int r2) { return r0 * 9 + r1 * 3 + r2; }
  /// The tap of offset -(r - 1): nbr[p][r] == q  <=>  nbr[q][mirror(r)] == p. A backward pass
  /// uses this to gather instead of scatter: grad_in[q] = sum_r W[:, mirror(r)]^T
  /// grad_out[nbr[q][r]].
  static constexpr int mirror(int tap) { return kVolume - 1 - tap; }

  KernelMap() = default;  // empty: size() == 0, no table

  /// batch: [n] integer (int64 or int32), grid_coord: [n, 3] integer (x, y, t-bin), CPU.
  /// Throws c10::Error (TORCH_CHECK) naming the offending shape, row or value when: shapes or
  /// dtypes are wrong, a value is outside [0, kMaxCoord], n does not fit int32, or two rows share
  /// (batch, x, y, t). Deterministic: the table depends only on the inputs, not on the thread
  /// count (the query phase runs in parallel with at::parallel_for).
  KernelMap(const torch::Tensor& batch, const torch::Tensor& grid_coord);

  int64_t size() const { return n_; }  // active sites n (= input rows = output rows)
  bool defined() const { return nbr_.defined(); }

  /// [n, 27] int32, CPU, contiguous: nbr[p][tap] = input row or -1. nbr[p][kCenter] == p.
  const torch::Tensor& neighbours() const { return nbr_; }
  /// Number of valid (p, tap) pairs per tap; tap_counts()[kCenter] == n and
  /// tap_counts()[t] == tap_counts()[mirror(t)].
  const std::array<int64_t, kVolume>& tap_counts() const { return tap_counts_; }
  int64_t pair_count() const;  // sum of tap_counts()

 private:
  int64_t n_ = 0;
  torch::Tensor nbr_;  // [n, 27] int32
  std::array<int64_t, kVolume> tap_counts_{};
};

}  // namespace premamba
