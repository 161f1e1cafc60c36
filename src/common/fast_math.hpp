// The one fast float32 exp (and log1p on [0, 1]) of the tree, written once for a scalar float
// and for a GCC/Clang vector of floats, so that the selective scan (ops/selective_scan_cpu.cpp),
// the fused engine (engine/kernels.inc) and the time-surface filter (filters/ts.cpp) compute the
// same value, lane by lane, with the same operations.
//
//   F: float or `float __attribute__((vector_size(...)))`; I: the matching int32 type
//   (int32_t, or the int32 vector of the same lane count).
//
// always_inline: the callers compile their loops with different floating-point options (the
// scan's helpers lift -ftrapping-math so that selects vectorise); GCC refuses to inline a plain
// inline function across such a mismatch and would leave a call per element.
#pragma once

#include <cstdint>
#include <cstring>
#include <type_traits>

#if defined(__GNUC__)
#define PREMAMBA_ALWAYS_INLINE inline __attribute__((always_inline))
#else
#define PREMAMBA_ALWAYS_INLINE inline
#endif

namespace premamba::fastmath {

/// exp(x) to about 1 ulp. exp(x) = 2^k exp(r) with k = round(x / ln 2) and
/// r = x - k ln 2 in [-ln2/2, ln2/2] (ln 2 split into a high part, exact when multiplied by k,
/// and a low part: Cody-Waite); exp(r) by its Taylor series to r^7 (truncation error
/// |r|^8 / 8! < 5e-9); 2^k written into the exponent bits. x is clamped to [-87, 88] so that 2^k
/// stays a normal float: exp(-87) = 1.6e-38 stands in for anything smaller (in the scan
/// x = dt * A <= 0 multiplies a state that is forgotten anyway; in a time surface an event that
/// old weighs nothing) and exp(88) = 1.7e38 for anything larger; NaN reads as -87. Branch-free: the
/// clamps are selects, so loops over it vectorise and every build of one binary gives the same
/// bits.
template <class F, class I = int32_t>
PREMAMBA_ALWAYS_INLINE F exp_approx(F x) {
  constexpr float kLog2e = 1.44269504088896341f;
  constexpr float kLn2Hi = 0.693145751953125f;      // 12 significant bits
  constexpr float kLn2Lo = 1.428606765330187e-06f;  // ln 2 - kLn2Hi
  constexpr float kRound = 12582912.f;              // 1.5 * 2^23: (y + kRound) - kRound = round(y)
  const F lo = F{} - 87.f, hi = F{} + 88.f;
  x = x > lo ? x : lo;  // NaN -> -87: the int conversion below must not see a NaN
  x = x < hi ? x : hi;
  const F kf = (x * kLog2e + kRound) - kRound;
  const F r = (x - kf * kLn2Hi) - kf * kLn2Lo;
  F p = F{} + 1.f / 5040.f;
  p = p * r + 1.f / 720.f;
  p = p * r + 1.f / 120.f;
  p = p * r + 1.f / 24.f;
  p = p * r + 1.f / 6.f;
  p = p * r + 0.5f;
  p = p * r + 1.f;
  p = p * r + 1.f;
  I k;  // k in [-126, 127]
  if constexpr (std::is_same_v<F, float>)
    k = static_cast<int32_t>(kf);
  else
    k = __builtin_convertvector(kf, I);
  const I bits = (k + 127) << 23;  // 2^k
  F scale;
  static_assert(sizeof scale == sizeof bits, "F and I must have the same lane count");
  std::memcpy(&scale, &bits, sizeof scale);
  return p * scale;
}

/// log1p(v) for v in [0, 1]: 2 atanh(s) with s = v / (2 + v) in [0, 1/3], by its odd series
/// 2 (s + s^3/3 + ... + s^17/17) (next term < 2 (1/3)^19 / 19 = 9e-11; relative error < 1e-8,
/// and no cancellation for small v, where s ~ v / 2).
template <class F>
PREMAMBA_ALWAYS_INLINE F log1p_unit(F v) {
  const F s = v / (2.f + v), s2 = s * s;
  F q = F{} + 1.f / 17.f;
  q = q * s2 + 1.f / 15.f;
  q = q * s2 + 1.f / 13.f;
  q = q * s2 + 1.f / 11.f;
  q = q * s2 + 1.f / 9.f;
  q = q * s2 + 1.f / 7.f;
  q = q * s2 + 1.f / 5.f;
  q = q * s2 + 1.f / 3.f;
  q = q * s2 + 1.f;
  return 2.f * s * q;
}

}  // namespace premamba::fastmath
