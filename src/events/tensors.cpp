#include "premamba/tensors.hpp"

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

SampleTensors to_tensors(const Sample& s) {
  const int64_t n = int64_t(s.size());
  SampleTensors out;
  out.coord = torch::empty({n, 3}, torch::kFloat32);
  out.feat = torch::empty({n, 5}, torch::kFloat32);
  out.tn = torch::empty({n, 1}, torch::kInt64);
  out.segment = torch::empty({n}, torch::kInt64);
  float* c = out.coord.data_ptr<float>();  // [N, 3] row-major
  float* f = out.feat.data_ptr<float>();   // [N, 5]
  int64_t* tn = out.tn.data_ptr<int64_t>();
  int64_t* seg = out.segment.data_ptr<int64_t>();
  for (int64_t i = 0; i < n; ++i) {
    c[3 * i] = f[5 * i] = s.x[size_t(i)];
    c[3 * i + 1] = f[5 * i + 1] = s.y[size_t(i)];
    c[3 * i + 2] = f[5 * i + 2] = float(s.z[size_t(i)]);
    f[5 * i + 3] = polarity_strength(s.p[size_t(i)]);
    f[5 * i + 4] = float(s.tn[size_t(i)]);
    tn[i] = s.tn[size_t(i)];
    seg[i] = s.label[size_t(i)];
  }
  out.offset = torch::full({1}, n, torch::kInt64);
  return out;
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

void restart_with_huge_pages(char** argv) {
#if defined(__GLIBC__) && defined(__linux__)
  const char* opt_out = std::getenv("PREMAMBA_HUGE_PAGES");
  if (opt_out && std::string(opt_out) == "0") return;
  const char* had = std::getenv("GLIBC_TUNABLES");
  std::string tunables = had ? had : "";
  if (tunables.find("glibc.malloc.hugetlb") != std::string::npos) return;  // set, or restarted
  tunables += std::string(tunables.empty() ? "" : ":") + "glibc.malloc.hugetlb=1";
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

int configure_threads(int requested) {
  int n = requested;
  if (n <= 0)
    if (const char* e = std::getenv("PREMAMBA_THREADS")) n = std::atoi(e);
  const int cores = available_cores();
  // More threads than cores only slow compute-bound work down (and thousands of them exhaust
  // the address space under a limit): the count is clamped to the cores this process may use.
  if (n <= 0 || n > cores) n = cores;
  at::set_num_threads(n);
  return n;
}

}  // namespace premamba
