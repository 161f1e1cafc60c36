// EventSimulator::add_frame throughput on the paper's 460x352 frames (pixels/s, events/s).
//   build/bench/premamba_bench --benchmark_filter=Esim
// A textured pattern (two octaves of value noise, periodic in x) slides right by 1 px per frame,
// frames every 1 ms, default options (mismatch, refractory); the argument is the thread count.
#include <ATen/Parallel.h>
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "premamba/sim.hpp"

using namespace premamba;

namespace {

constexpr int kW = 460, kH = 352, kPeriod = 256;  // texture period in x (px)

// [kH, kW + kPeriod] texture, periodic with kPeriod in x, intensities in [0.05, 0.95].
std::vector<float> texture() {
  std::mt19937_64 rng(1);
  std::uniform_real_distribution<double> U(0.0, 1.0);
  const int tw = kW + kPeriod;
  std::vector<float> tex(size_t(kH) * tw, 0.0f);
  for (const int cell : {16, 4}) {
    const int cx = kPeriod / cell, cy = kH / cell + 2;
    std::vector<double> lattice(size_t(cx) * cy);
    for (double& v : lattice) v = U(rng);
    auto at = [&](int i, int j) { return lattice[size_t(j) * cx + size_t(i % cx)]; };
    const double weight = cell == 16 ? 0.6 : 0.3;
    for (int y = 0; y < kH; ++y)
      for (int x = 0; x < tw; ++x) {
        const double fx = double(x) / cell, fy = double(y) / cell;
        const int i = int(fx), j = int(fy);
        const double a = fx - i, b = fy - j;
        const double v = (1 - a) * (1 - b) * at(i, j) + a * (1 - b) * at(i + 1, j) +
                         (1 - a) * b * at(i, j + 1) + a * b * at(i + 1, j + 1);
        tex[size_t(y) * tw + x] += float(weight * v);
      }
  }
  for (float& v : tex) v = 0.05f + v;
  return tex;
}

void BM_EsimAddFrame(benchmark::State& state) {
  const int threads = at::get_num_threads();
  at::set_num_threads(int(state.range(0)));
  static const std::vector<float> tex = texture();
  const int tw = kW + kPeriod;
  sim::EventSimulator es(kW, kH, sim::EsimOptions{}, 1);
  std::vector<float> frame(size_t(kW) * kH);
  auto make = [&](int64_t k) {  // the pattern shifted right by k px
    const int s = int(k % kPeriod);
    for (int y = 0; y < kH; ++y)
      std::copy_n(&tex[size_t(y) * tw + size_t(kPeriod - s)], kW, &frame[size_t(y) * kW]);
  };
  EventBuffer out;
  make(0);
  es.add_frame(0, frame.data(), out);
  int64_t k = 1, events = 0;
  for (auto _ : state) {
    state.PauseTiming();
    make(k);
    out.clear();
    state.ResumeTiming();
    es.add_frame(1000 * k, frame.data(), out);
    events += int64_t(out.size());
    benchmark::DoNotOptimize(out.t.data());
    ++k;
  }
  at::set_num_threads(threads);
  const double frames = double(state.iterations());
  state.SetItemsProcessed(events);
  state.counters["pixels/s"] = benchmark::Counter(frames * kW * kH, benchmark::Counter::kIsRate);
  state.counters["events/s"] = benchmark::Counter(double(events), benchmark::Counter::kIsRate);
  state.counters["events/frame"] = double(events) / frames;
}

}  // namespace

BENCHMARK(BM_EsimAddFrame)->Arg(1)->Arg(2)->Unit(benchmark::kMillisecond)->UseRealTime();
