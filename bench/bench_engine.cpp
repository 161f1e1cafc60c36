// The inference engine against the machine: sgemm peak, and the network's counted FLOPs per
// second on one 5-window sample with the fast engine and with the reference modules.
//   build/bench/premamba_bench --benchmark_filter='Sgemm|Network'
// BM_Sgemm/T: a 1024^3 float32 product through LibTorch (OpenBLAS) on T threads: the peak the
// roofline table compares with. BM_NetworkFast/T and BM_NetworkReference/T: predict_sample (the
// official test protocol, all fragments) with the shipped model on a toy-scene sample of about
// 27 K events (5 windows of 40 ms, 346x260), on T threads. Counters: events/s, network points/s
// and GFLOP/s of the FLOPs each engine counts (the fast engine counts only the rows it
// computes, the reference counts its padded sequences too; `unpadded_GFLOP/s` divides the
// fast engine's count by the reference's time, for a like-for-like ratio).
#include <ATen/Parallel.h>
#include <benchmark/benchmark.h>
#include <torch/torch.h>

#include <random>

#include "premamba/checkpoint.hpp"
#include "premamba/derainer.hpp"
#include "premamba/derainer_torch.hpp"
#include "premamba/engine.hpp"
#include "premamba/flops.hpp"
#include "premamba/test_protocol.hpp"
#include "premamba/toy_scene.hpp"
#include "premamba/windows.hpp"

using namespace premamba;

namespace {

void BM_Sgemm(benchmark::State& state) {
  const int threads = int(state.range(0));
  at::set_num_threads(threads);
  const int64_t n = 1024;
  const torch::Tensor a = torch::randn({n, n}), b = torch::randn({n, n});
  torch::Tensor c = torch::empty({n, n});
  for (auto _ : state) {
    torch::mm_out(c, a, b);
    benchmark::DoNotOptimize(c.data_ptr<float>());
  }
  state.counters["GFLOP/s"] = benchmark::Counter(
      2.0 * n * n * n * 1e-9 * double(state.iterations()), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_Sgemm)->Arg(1)->Arg(2)->UseRealTime()->Unit(benchmark::kMillisecond);

/// The sample of the last of 5 windows of 40 ms of the toy scene (346x260, its default density):
/// about 27 K events, the size of the "one 25 K-event sample".
const Sample& bench_sample() {
  static const Sample s = [] {
    ToySceneOptions o;
    o.duration_us = 200000;
    o.seed = 7;
    const auto windows = split_windows(toy_rain_scene(o), 40000);
    std::vector<const Window*> ws;
    for (auto it = windows.rbegin(); it != windows.rend() && ws.size() < 5; ++it)
      ws.push_back(&*it);
    return make_sample(ws);
  }();
  return s;
}

PreMamba& bench_model() {
  static PreMamba m = load_model(std::string(PREMAMBA_SOURCE_DIR) + "/models/premamba_sim.pth");
  return m;
}

/// FLOPs one engine counts for the bench sample.
double counted_flops(InferenceEngine e) {
  set_inference_engine(e);
  torch::NoGradGuard ng;
  FlopCount fc;
  {
    FlopScope scope(fc);
    std::mt19937_64 rng(1);
    OrderPermutation perm;
    perm.rng = &rng;
    predict_sample(bench_model(), bench_sample(), {}, rng, perm);
  }
  return fc.total();
}

void network(benchmark::State& state, InferenceEngine e) {
  at::set_num_threads(int(state.range(0)));
  const double flops = counted_flops(e), unpadded = counted_flops(InferenceEngine::fast);
  set_inference_engine(e);
  torch::NoGradGuard ng;
  int64_t points = 0;
  for (auto _ : state) {
    std::mt19937_64 rng(1);
    OrderPermutation perm;
    perm.rng = &rng;
    const SamplePrediction p =
        predict_sample(bench_model(), bench_sample(), {}, rng, perm, &points);
    benchmark::DoNotOptimize(p.predicted.data());
  }
  set_inference_engine(InferenceEngine::fast);
  const double it = double(state.iterations());
  state.counters["events/s"] =
      benchmark::Counter(double(bench_sample().size()) * it, benchmark::Counter::kIsRate);
  state.counters["points/s"] = benchmark::Counter(double(points) * it, benchmark::Counter::kIsRate);
  state.counters["GFLOP/s"] = benchmark::Counter(flops * 1e-9 * it, benchmark::Counter::kIsRate);
  state.counters["unpadded_GFLOP/s"] =
      benchmark::Counter(unpadded * 1e-9 * it, benchmark::Counter::kIsRate);
  state.counters["events"] = double(bench_sample().size());
  state.SetLabel(std::string(to_string(e)) + " " + simd_level());
}
void BM_NetworkFast(benchmark::State& s) {
  network(s, InferenceEngine::fast);
}
void BM_NetworkReference(benchmark::State& s) {
  network(s, InferenceEngine::reference);
}
BENCHMARK(BM_NetworkFast)->Arg(1)->Arg(2)->UseRealTime()->Unit(benchmark::kMillisecond);
BENCHMARK(BM_NetworkReference)->Arg(1)->Arg(2)->UseRealTime()->Unit(benchmark::kMillisecond);

}  // namespace
