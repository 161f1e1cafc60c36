// xoshiro256++ (Blackman and Vigna, "Scrambled Linear Pseudorandom Number Generators", ACM TOMS
// 47(4), 2021): a 64-bit generator of 256 bits of state with a few shifts, rotations and adds per
// draw, several times faster than std::mt19937_64 (whose state refill cost the augmentation a
// third of its time for its ~1.5 M draws per sample). Passes BigCrush; period 2^256 - 1. Seeded
// through splitmix64, as its authors recommend, so that any 64-bit seed gives a good state.
// Satisfies UniformRandomBitGenerator.
#pragma once

#include <cstdint>
#include <limits>

namespace premamba {

class Xoshiro256pp {
 public:
  using result_type = uint64_t;
  static constexpr result_type min() { return 0; }
  static constexpr result_type max() { return std::numeric_limits<uint64_t>::max(); }

  explicit Xoshiro256pp(uint64_t seed) {
    for (uint64_t& w : s_) w = splitmix64(seed);
  }

  /// From a raw state (not all zero), for the reference outputs.
  static Xoshiro256pp from_state(uint64_t s0, uint64_t s1, uint64_t s2, uint64_t s3) {
    Xoshiro256pp g(0);
    g.s_[0] = s0, g.s_[1] = s1, g.s_[2] = s2, g.s_[3] = s3;
    return g;
  }

  result_type operator()() {
    const uint64_t out = rotl(s_[0] + s_[3], 23) + s_[0];
    const uint64_t t = s_[1] << 17;
    s_[2] ^= s_[0];
    s_[3] ^= s_[1];
    s_[1] ^= s_[2];
    s_[0] ^= s_[3];
    s_[2] ^= t;
    s_[3] = rotl(s_[3], 45);
    return out;
  }

  /// splitmix64 (Steele, Lea and Flood, "Fast Splittable Pseudorandom Number Generators",
  /// OOPSLA 2014): advances `state` and returns its next output.
  static uint64_t splitmix64(uint64_t& state) {
    uint64_t z = (state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }

 private:
  static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  uint64_t s_[4];
};

}  // namespace premamba
