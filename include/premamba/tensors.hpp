// Samples as LibTorch tensors (the model's input). Separate from windows.hpp so that code which
// only moves events does not compile torch headers.
#pragma once

#include <torch/torch.h>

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

/// Keeps freed large blocks in the heap for reuse (glibc: mmap and trim thresholds of 1 GiB):
/// by default every allocation above 128 KiB is a fresh mapping that page-faults again on
/// first touch, and on this kind of virtual machine those faults cost 10-25 % of `derain`
/// (docs/benchmarks.md). Also caps oneDNN's primitive cache (LibTorch's CPU kernels keep one
/// primitive per input shape, up to 1024; every sample has new shapes, so the cache only grew:
/// about 280 MiB over a 9 M-event `derain`) at 16 entries, unless ONEDNN_PRIMITIVE_CACHE_CAPACITY
/// is set. The CLI calls it first, before any tensor op; a program embedding the library may.
/// The glibc part is a no-op where glibc is absent.
void configure_allocator();

/// Restarts the process (execv of /proc/self/exe with the same arguments) with glibc's
/// `glibc.malloc.hugetlb=1` tunable added to GLIBC_TUNABLES, so that malloc asks for transparent
/// huge pages (the kernel's THP mode here is `madvise`). A training step walks [n, channels]
/// rows of 10-200 MB with a stride of one row per scan step; with 4 KiB pages every row is a TLB
/// miss (the scan backward at 24 K points, 128 channels: 193 -> 58 ms, docs/benchmarks.md).
/// Tunables are read only when a process starts, hence the restart. Returns (does nothing)
/// when the tunable is already set, when PREMAMBA_HUGE_PAGES=0, off glibc / Linux, or if the
/// exec fails. Call it first in main, before any thread exists.
void restart_with_huge_pages(char** argv);
/// Sets LibTorch's intra-op thread count: `requested` > 0, else $PREMAMBA_THREADS, else the
/// number of cores, at most available_cores(); returns the count set. LibTorch here starts with
/// one thread, so every entry point calls this.
int configure_threads(int requested = 0);
/// The cores this process may run on (its CPU affinity mask, else the hardware's count).
int available_cores();

}  // namespace premamba
