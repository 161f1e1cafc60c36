// The training kernels: the selective scan's backward (ops/selective_scan_bwd_cpu.cpp) with each
// instruction set's kernel table the CPU runs, on one MS3M-sized problem.
//   build/bench/premamba_bench --benchmark_filter=ScanBackward
// BM_ScanBackwardRows/K/T/L/D: the fused MS3M's point-major kernel (engine::ScanBwdRows) on the
// same problem, its sequences as consecutive rows (L = 0); or on 2 sequences of L steps and D
// channels (a 2-sample batch at point_max L: the page-size effect, docs/benchmarks.md).
// BM_ScanBackward/K/T: table K (0 = the widest this CPU runs, as engine::available_kernels lists
// them), T threads; Bt = 4 sequences of L = 3000 steps, D = 64 channels, N = 16 states (the
// first stage of a 4-sample training batch at point_max 12000). Counter: steps x channels / s.
// BM_SubmConvBackward/K/T: SubMConv3d backward (grad_input and grad_weight), 20 K sites in a
// 200 x 200 x 5 box, 32 -> 32 channels. Counter: neighbour pairs / s.
#include <ATen/Parallel.h>
#include <benchmark/benchmark.h>
#include <torch/torch.h>

#include <random>
#include <set>
#include <tuple>
#include <vector>

#include "engine/kernels.hpp"
#include "ops/with_kernels.hpp"
#include "premamba/kernel_map.hpp"

namespace {

/// The kernel table of argument 0 (an index into engine::available_kernels) with the thread
/// count of argument 1 set; null (the benchmark skipped) when this CPU has fewer tables.
const premamba::engine::KernelTable* table_for(benchmark::State& state) {
  int n_tables = 0;
  const premamba::engine::KernelTable* const* tables =
      premamba::engine::available_kernels(&n_tables);
  if (state.range(0) >= n_tables) {
    state.SkipWithError("this CPU has fewer instruction sets");
    return nullptr;
  }
  at::set_num_threads(int(state.range(1)));
  return tables[state.range(0)];
}

void BM_ScanBackward(benchmark::State& state) {
  const premamba::engine::KernelTable* table = table_for(state);
  if (!table) return;
  const premamba::engine::KernelTable& kt = *table;
  torch::manual_seed(1);
  const int64_t Bt = 4, D = 64, L = 3000, N = 16;
  const torch::Tensor u = torch::randn({Bt, D, L}), delta = torch::randn({Bt, D, L}) * 0.5 - 1;
  const torch::Tensor A = -torch::rand({D, N}) * 4, B = torch::randn({Bt, N, L}),
                      C = torch::randn({Bt, N, L}), Dk = torch::randn({D}),
                      z = torch::randn({Bt, D, L}), bias = torch::randn({D}) * 0.1,
                      dout = torch::randn({Bt, D, L});
  for (auto _ : state) {
    auto g =
        premamba::ops::selective_scan_bwd_cpu_with(kt, u, delta, A, B, C, Dk, z, bias, true, dout);
    benchmark::DoNotOptimize(g.du.data_ptr<float>());
  }
  state.SetLabel(kt.name);
  state.counters["channel_steps/s"] = benchmark::Counter(
      double(Bt * D * L) * double(state.iterations()), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_ScanBackward)
    ->ArgsProduct({{0, 1, 2}, {1, 2}})
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);

/// The fused MS3M's scan backward over point-major rows (engine::ScanBwdRows) on the same
/// problem as BM_ScanBackward: the 4 sequences as consecutive rows of [12000, 64] arrays, the
/// states before each chunk made by the kernel itself (training passes the forward's).
void BM_ScanBackwardRows(benchmark::State& state) {
  const premamba::engine::KernelTable* table = table_for(state);
  if (!table) return;
  const premamba::engine::KernelTable& kt = *table;
  torch::manual_seed(1);
  const int64_t Bt = state.range(2) > 0 ? 2 : 4, D = state.range(2) > 0 ? state.range(3) : 64,
                L = state.range(2) > 0 ? state.range(2) : 3000, N = premamba::engine::kScanStates,
                n = Bt * L;
  const torch::Tensor u = torch::randn({n, D}), delta = torch::randn({n, D}) * 0.5 - 1;
  const torch::Tensor A_t = -torch::rand({N, D}) * 4, bc = torch::randn({n, 2 * N}),
                      Dk = torch::randn({D}), z = torch::randn({n, D}),
                      bias = torch::randn({D}) * 0.1, dout = torch::randn({n, D});
  torch::Tensor du = torch::empty({n, D}), ddelta = torch::empty({n, D}), dz = torch::empty({n, D}),
                dbc = torch::empty({n, 2 * N});
  const auto f64 = torch::TensorOptions().dtype(torch::kFloat64);
  torch::Tensor dA = torch::empty({D, N}, f64), dD = torch::empty({D}, f64),
                dbias = torch::empty({D}, f64);
  std::vector<int64_t> bb;
  for (int64_t b = 0; b <= Bt; ++b) bb.push_back(b * L);
  const premamba::engine::ScanBwdRows r =
      premamba::ops::contiguous_scan_bwd_rows(u, delta, dout, z, bc, A_t, bias, Dk, du, ddelta, dz);
  for (auto _ : state) {
    premamba::ops::selective_scan_bwd_rows_with(kt, r, bb.data(), Bt, D, dbc.data_ptr<float>(),
                                                2 * N, dA.data_ptr<double>(), dD.data_ptr<double>(),
                                                dbias.data_ptr<double>());
    benchmark::DoNotOptimize(du.data_ptr<float>());
  }
  state.SetLabel(kt.name);
  state.counters["channel_steps/s"] = benchmark::Counter(
      double(Bt * D * L) * double(state.iterations()), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_ScanBackwardRows)
    ->ArgsProduct({{0, 1, 2}, {1, 2}, {0}, {0}})
    ->ArgsProduct({{0}, {1, 2}, {12000, 24000}, {64, 128}})
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);

void BM_SubmConvBackward(benchmark::State& state) {
  const premamba::engine::KernelTable* table = table_for(state);
  if (!table) return;
  const premamba::engine::KernelTable& kt = *table;
  std::mt19937_64 rng(2);
  std::set<std::tuple<int64_t, int64_t, int64_t>> seen;
  std::vector<int64_t> gv;
  while (seen.size() < 20000) {
    const auto s = std::make_tuple(int64_t(rng() % 200), int64_t(rng() % 200), int64_t(rng() % 5));
    if (seen.insert(s).second)
      gv.insert(gv.end(), {std::get<0>(s), std::get<1>(s), std::get<2>(s)});
  }
  const int64_t n = int64_t(seen.size()), c = 32;
  const premamba::KernelMap km(torch::zeros({n}, torch::kInt64), torch::tensor(gv).reshape({n, 3}));
  torch::manual_seed(1);
  const torch::Tensor f = torch::randn({n, c}), w = torch::randn({c, 3, 3, 3, c}),
                      b = torch::randn({c}), g = torch::randn({n, c});
  for (auto _ : state) {
    auto r = premamba::ops::submanifold_conv3d_bwd_cpu_with(kt, f, km, w, b, g);
    benchmark::DoNotOptimize(r.grad_weight.data_ptr<float>());
  }
  state.SetLabel(kt.name);
  state.counters["pairs/s"] = benchmark::Counter(
      double(km.pair_count()) * double(state.iterations()), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_SubmConvBackward)
    ->ArgsProduct({{0, 1, 2}, {1, 2}})
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);

}  // namespace
