#include "premamba/process.hpp"

#include <omp.h>

#include <algorithm>
#include <cstdlib>
#if defined(__GLIBC__)
#include <malloc.h>
#endif
#include <string>
#include <thread>

#if defined(__linux__)
#include <sched.h>
#include <unistd.h>
#endif

namespace premamba {

namespace {
constexpr const char* kHugePageTunable = "glibc.malloc.hugetlb";
}

void configure_allocator() {
  // Read by oneDNN when its cache is first used; the older DNNL_ name for older builds.
  setenv("ONEDNN_PRIMITIVE_CACHE_CAPACITY", "16", /*overwrite=*/0);
  setenv("DNNL_PRIMITIVE_CACHE_CAPACITY", "16", /*overwrite=*/0);
#if defined(__GLIBC__)
  mallopt(M_MMAP_THRESHOLD, 1 << 30);
  mallopt(M_TRIM_THRESHOLD, 1 << 30);
  // One arena: a worker thread's arena keeps its large blocks in 64 MiB heaps that glibc unmaps
  // as soon as they empty (the trim threshold does not hold them), so every training sample made
  // on a worker faulted its pages in again (make_train_sample 1.8x slower there than on the
  // main thread). The allocations are large and few; their lock is not contended.
  mallopt(M_ARENA_MAX, 1);
#endif
}

namespace {
/// The value of the huge-page tunable in GLIBC_TUNABLES ("" when absent).
std::string huge_page_tunable_value() {
  const char* t = std::getenv("GLIBC_TUNABLES");
  if (!t) return "";
  const std::string s = t, key = std::string(kHugePageTunable) + "=";
  const size_t at = s.find(key);
  if (at == std::string::npos) return "";
  const size_t begin = at + key.size();
  return s.substr(begin, s.find(':', begin) - begin);
}
}  // namespace

bool huge_page_tunable_set() {
  const std::string v = huge_page_tunable_value();
  return v == "1" || v == "2";  // 1: madvise'd transparent huge pages, 2: hugetlbfs pages
}

void restart_with_huge_pages(char** argv) {
#if defined(__GLIBC__) && defined(__linux__)
  const char* opt_out = std::getenv("PREMAMBA_HUGE_PAGES");
  if (opt_out && std::string(opt_out) == "0") return;
  // Any value is the user's choice (0 included), or this is the restarted process.
  if (!huge_page_tunable_value().empty()) return;
  const char* had = std::getenv("GLIBC_TUNABLES");
  std::string tunables = had ? had : "";
  tunables += std::string(tunables.empty() ? "" : ":") + kHugePageTunable + "=1";
  setenv("GLIBC_TUNABLES", tunables.c_str(), /*overwrite=*/1);
  execv("/proc/self/exe", argv);
  // The exec failed (no /proc, say): go on with the normal pages.
  if (had)
    setenv("GLIBC_TUNABLES", had, 1);
  else
    unsetenv("GLIBC_TUNABLES");
#else
  (void)argv;
#endif
}

int available_cores() {
#if defined(__linux__)
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof set, &set) == 0 && CPU_COUNT(&set) > 0) return CPU_COUNT(&set);
#endif
  return int(std::max(1u, std::thread::hardware_concurrency()));
}

int resolve_thread_count(int requested) {
  int n = requested;
  if (n <= 0)
    if (const char* e = std::getenv("PREMAMBA_THREADS")) n = std::atoi(e);
  const int cores = available_cores();
  if (n <= 0 || n > cores) n = cores;
  return n;
}

int configure_runtime_threads(int requested) {
  const int n = resolve_thread_count(requested);
  omp_set_num_threads(n);
  return n;
}

}  // namespace premamba
