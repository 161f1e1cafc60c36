// Process-wide set-up that needs no LibTorch: the allocator, huge pages, the thread count. The
// runtime binary (`premamba`, which links no LibTorch) and the LibTorch one (`premamba-torch`)
// both start with these; tensors.hpp's configure_threads applies the count to LibTorch.
#pragma once

namespace premamba {

/// Keeps freed large blocks in the heap for reuse (glibc: mmap and trim thresholds of 1 GiB):
/// by default every allocation above 128 KiB is a fresh mapping that page-faults again on
/// first touch, and on this kind of virtual machine those faults cost 10-25 % of `derain`
/// (docs/benchmarks.md). One malloc arena (a worker thread's arena unmapped its emptied heaps).
/// Also caps oneDNN's primitive cache (LibTorch's CPU kernels keep one primitive per input
/// shape, up to 1024; every sample has new shapes, so the cache only grew: about 280 MiB over a
/// 9 M-event `derain`) at 16 entries, unless ONEDNN_PRIMITIVE_CACHE_CAPACITY is set. The CLI
/// calls it first, before any allocation that matters; a program embedding the library may.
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
/// Whether this process runs with the huge-page tunable (restart_with_huge_pages did its work).
bool huge_page_tunable_set();

/// The cores this process may run on (its CPU affinity mask, else the hardware's count).
int available_cores();
/// The worker count to use: `requested` > 0, else $PREMAMBA_THREADS, else the number of cores;
/// at most available_cores() (more threads than cores only slow compute-bound work down, and
/// thousands of them exhaust the address space under a limit).
int resolve_thread_count(int requested = 0);
/// Sets the OpenMP thread count the engine runs with (premamba, without LibTorch) to
/// resolve_thread_count(requested); returns it.
int configure_runtime_threads(int requested = 0);

}  // namespace premamba
