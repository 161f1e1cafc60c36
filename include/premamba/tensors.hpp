// Samples as LibTorch tensors (the model's input). Separate from windows.hpp so that code which
// only moves events does not compile torch headers.
#pragma once

#include <torch/torch.h>

#include "premamba/process.hpp"  // configure_allocator, available_cores: callers of the LibTorch side
#include "premamba/windows.hpp"

namespace premamba {

/// The model's `strength` feature of a polarity: -1 (OFF) / +1 (ON), as the EventRain-27K files
/// store it (the official test.py draws p > 0 as ON and p < 0 as OFF; the golden features hold
/// -1 / +1). Our buffers keep OpenEB's 0 / 1.
constexpr float polarity_strength(uint8_t p) {
  return p ? 1.0f : -1.0f;
}

/// pointcept's Collect(keys=(coord, segment, tn), feat_keys=(coord, strength, tn)) for one sample.
struct SampleTensors {
  torch::Tensor coord;    // [N, 3] float32: x, y (pixels), z (normalised time)
  torch::Tensor feat;     // [N, 5] float32: x, y, z, strength (-1 / +1), tn
  torch::Tensor tn;       // [N, 1] int64
  torch::Tensor segment;  // [N] int64 labels, -1 where unknown
  torch::Tensor offset;   // [1] int64: N (pointcept's batch offsets for a batch of one)
};
SampleTensors to_tensors(const Sample& s);

/// Sets LibTorch's intra-op thread count to resolve_thread_count(requested) (process.hpp) and
/// returns it. LibTorch here starts with one thread, so every entry point calls this.
int configure_threads(int requested = 0);

}  // namespace premamba
