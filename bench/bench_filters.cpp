// Throughput of the classic denoisers (events/s, one thread, default parameters).
//   build/bench/premamba_bench --benchmark_filter=Filter
// The stream is generated: a 1280x720 sensor, three full-height bars sweeping across at 1, 2 and
// 3 px/ms (ON leading edge, OFF trailing edge, 300 us of jitter per pixel) plus 1 Hz/pixel of
// uniform noise: about 4.8 M events in 0.5 s (~9.6 M events/s of sensor time, a busy
// Gen4 scene). Each iteration resets the filter and classifies
// the whole stream in chunks of 2^16 events (as `premamba filter` does with its chunks).
#include <benchmark/benchmark.h>

#include <algorithm>
#include <numeric>
#include <random>

#include "premamba/filters.hpp"

using namespace premamba;

namespace {

EventBuffer bars_and_noise(int w, int h, int64_t duration_us, double noise_hz, uint64_t seed) {
  std::mt19937_64 rng(seed);
  struct E {
    int64_t t;
    uint16_t x, y;
    uint8_t p;
  };
  std::vector<E> ev;
  const double speeds[] = {1.0, 2.0, 3.0};  // px per ms
  const int bar = 12;
  for (int b = 0; b < 3; ++b) {
    const double v = speeds[b];
    const double x0 = double(b) * w / 3.0;
    // Leading edge (ON) crosses column position u at t = u / v ms; trailing (OFF) bar px later.
    for (int edge = 0; edge < 2; ++edge) {
      const double lag = edge == 0 ? 0 : bar;
      for (int64_t u = 0;; ++u) {
        const double t_ms = (double(u) + lag) / v;
        if (t_ms * 1000 >= double(duration_us)) break;
        const int x = int((int64_t(x0) + u) % w);
        for (int y = 0; y < h; ++y) {
          const int64_t t = int64_t(t_ms * 1000) + int64_t(rng() % 300);
          if (t < duration_us) ev.push_back({t, uint16_t(x), uint16_t(y), uint8_t(edge == 0)});
        }
      }
    }
  }
  const double rate = noise_hz * double(w) * double(h);  // events per second
  std::exponential_distribution<double> gap(rate / 1e6);
  for (double t = gap(rng); t < double(duration_us); t += gap(rng))
    ev.push_back({int64_t(t), uint16_t(rng() % uint64_t(w)), uint16_t(rng() % uint64_t(h)),
                  uint8_t(rng() & 1)});
  std::stable_sort(ev.begin(), ev.end(), [](const E& a, const E& b) { return a.t < b.t; });
  EventBuffer out;
  out.geometry = {w, h};
  out.reserve(ev.size());
  for (const E& e : ev) out.push_back(e.x, e.y, e.t, e.p);
  return out;
}

const std::vector<EventBuffer>& chunks() {
  static const std::vector<EventBuffer> c = [] {
    const EventBuffer all = bars_and_noise(1280, 720, 500000, 1.0, 7);
    std::vector<EventBuffer> v;
    for (size_t i = 0; i < all.size(); i += size_t(1) << 16)
      v.push_back(all.slice(i, std::min(all.size(), i + (size_t(1) << 16))));
    return v;
  }();
  return c;
}

void run_filter(benchmark::State& state, const std::string& method, bool with_score) {
  const auto& cs = chunks();
  auto f = filters::make_filter(method, {1280, 720});
  std::vector<uint8_t> keep;
  std::vector<float> score;
  size_t n = 0, kept = 0;
  for (auto _ : state) {
    f->reset();
    n = kept = 0;
    for (const EventBuffer& c : cs) {
      f->classify(c, keep, with_score ? &score : nullptr);
      n += c.size();
      kept += size_t(std::accumulate(keep.begin(), keep.end(), 0));
    }
    benchmark::DoNotOptimize(keep.data());
  }
  state.SetItemsProcessed(int64_t(state.iterations()) * int64_t(n));
  state.counters["events"] = double(n);
  state.counters["kept"] = double(kept) / double(n);
}

const bool registered = [] {
  for (const std::string& m : filters::filter_methods()) {
    benchmark::RegisterBenchmark(("BM_Filter/" + m).c_str(), [m](benchmark::State& s) {
      run_filter(s, m, false);
    })->Unit(benchmark::kMillisecond);
    benchmark::RegisterBenchmark(("BM_FilterScore/" + m).c_str(), [m](benchmark::State& s) {
      run_filter(s, m, true);
    })->Unit(benchmark::kMillisecond);
  }
  return true;
}();

}  // namespace
