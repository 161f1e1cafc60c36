// Floating-point operation counts, measured by counting in the ops while a FlopScope is active
// (premamba model-info, the efficiency table of premamba eval).
//
// Convention: a multiply-add is 2 FLOPs (so FLOPs = 2 x MACs for products; fvcore and thop
// report MACs under the name "FLOPs", hence `macs` is kept separately). Element-wise work is
// counted with nominal costs per element: LayerNorm 5 (mean, variance, normalise, scale,
// shift), eval BatchNorm 2 (one fused scale and shift), an activation (GELU, SiLU, sigmoid,
// softplus, exp) 1, an add or multiply 1. Work is counted on the tensors that are computed,
// padding rows included (the padded multi / single sequences of MS3M), because that is what
// runs. Index gathers, scatters and sorts are not FLOPs and are not counted.
#pragma once

#include <cstdint>

namespace premamba {

struct FlopCount {
  double linear = 0;       // dense projections (Linear): 2 * rows * in * out (+ rows * out bias)
  double conv1d = 0;       // 1-D convolutions (STDF, MS3M depthwise / grouped)
  double sparse_conv = 0;  // SubMConv3d: 2 * active (site, tap) pairs * Cin * Cout (+ bias)
  double scan = 0;         // the selective scan recurrence
  double norm = 0;         // LayerNorm, BatchNorm
  double elementwise = 0;  // activations, gates, residual adds, softmax
  double macs = 0;         // multiply-adds of the product ops (linear, conv1d, sparse_conv, scan)
  double dense_macs = 0;   // of them, Linear and Conv1d only (what thop / fvcore count for
                           // models whose sparse conv and scan are custom kernels)
  double total() const { return linear + conv1d + sparse_conv + scan + norm + elementwise; }
  FlopCount& operator+=(const FlopCount& o);
};

/// The counter ops add to while counting is on (one forward at a time, like StageProfile; the
/// ops count once per call on the calling thread, never inside parallel bodies).
FlopCount* active_flop_count();

/// Turns counting on for its lifetime, into `sink` (nesting restores the outer sink).
class FlopScope {
 public:
  explicit FlopScope(FlopCount& sink);
  ~FlopScope();
  FlopScope(const FlopScope&) = delete;
  FlopScope& operator=(const FlopScope&) = delete;

 private:
  FlopCount* previous_;
};

namespace flops {
/// Dense product of `rows` rows: [rows, in] x [in, out] (+ bias).
void linear(double rows, double in, double out, bool bias);
/// 1-D convolution over `batch` sequences of `length` output steps, kernel k, groups g.
void conv1d(double batch, double length, double in, double out, double k, double groups, bool bias);
/// Submanifold conv over `pairs` active (site, tap) pairs and `rows` output rows.
void sparse_conv(double pairs, double rows, double in, double out, bool bias);
/// Selective scan of Bt sequences x D channels x L steps, N states (see selective_scan.hpp):
/// per state and step 7 (exp(dt A), dt B u, the state update, C h); per channel and step 6
/// (softplus with bias, skip D u, silu(z) gate).
void selective_scan(double Bt, double D, double L, double N, bool gate, bool skip);
void layer_norm(double numel);
void batch_norm(double numel);
/// `numel` elements times `per_element` nominal operations (activations, adds, products).
void elementwise(double numel, double per_element = 1);
}  // namespace flops

}  // namespace premamba
