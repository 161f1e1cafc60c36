// Segment max / mean on CPU (fast path, float32): the rows are grouped by segment with a serial
// counting sort (stable, so each segment's rows stay in ascending order and ties resolve to the
// first row, as in the ref), then the segments run in parallel.
#include <ATen/Parallel.h>

#include <cstring>
#include <limits>
#include <vector>

#include "premamba/ops/segment_reduce.hpp"

namespace premamba::ops {

namespace {

/// CSR of the rows by segment: rows of segment s are rows[start[s] .. start[s + 1]).
struct Csr {
  std::vector<int64_t> start, rows;
};

Csr group_rows(const int64_t* seg, int64_t n, int64_t m) {
  Csr g;
  g.start.assign(size_t(m + 1), 0);
  for (int64_t i = 0; i < n; ++i) ++g.start[size_t(seg[i] + 1)];
  for (int64_t s = 0; s < m; ++s) g.start[size_t(s + 1)] += g.start[size_t(s)];
  std::vector<int64_t> fill(g.start.begin(), g.start.end() - 1);
  g.rows.resize(size_t(n));
  for (int64_t i = 0; i < n; ++i) g.rows[size_t(fill[size_t(seg[i])]++)] = i;
  return g;
}

// Segments per task: the work per segment is its rows times C, a few rows on average.
constexpr int64_t kGrain = 256;

}  // namespace

SegmentMax segment_max_cpu(const torch::Tensor& x, const torch::Tensor& segment, int64_t m) {
  check_segment_args("segment_max_cpu", x, segment, m);
  TORCH_CHECK(x.scalar_type() == torch::kFloat32, "segment_max_cpu: float32 only, got ",
              x.scalar_type());
  const torch::Tensor xc = x.detach().contiguous();  // [n, C]
  const torch::Tensor sc = segment.contiguous();     // [n]
  const int64_t n = xc.size(0), C = xc.size(1);
  const Csr g = group_rows(sc.data_ptr<int64_t>(), n, m);
  SegmentMax r;
  r.values = torch::empty({m, C}, torch::kFloat32);
  r.argmax = torch::empty({m, C}, torch::kInt64);
  const float* px = xc.data_ptr<float>();
  float* pv = r.values.data_ptr<float>();
  int64_t* pa = r.argmax.data_ptr<int64_t>();
  at::parallel_for(0, m, kGrain, [&](int64_t begin, int64_t end) {
    for (int64_t s = begin; s < end; ++s) {
      float* v = pv + s * C;    // [C]
      int64_t* a = pa + s * C;  // [C]
      const int64_t b = g.start[size_t(s)], e = g.start[size_t(s + 1)];
      if (b == e) {
        for (int64_t c = 0; c < C; ++c) {
          v[c] = -std::numeric_limits<float>::infinity();
          a[c] = -1;
        }
        continue;
      }
      const int64_t first = g.rows[size_t(b)];
      std::memcpy(v, px + first * C, size_t(C) * sizeof(float));
      for (int64_t c = 0; c < C; ++c) a[c] = first;
      for (int64_t k = b + 1; k < e; ++k) {
        const int64_t i = g.rows[size_t(k)];
        const float* xi = px + i * C;
        for (int64_t c = 0; c < C; ++c)
          if (xi[c] > v[c]) {  // strictly larger: ties keep the first row
            v[c] = xi[c];
            a[c] = i;
          }
      }
    }
  });
  return r;
}

torch::Tensor segment_max_backward(const torch::Tensor& grad_out, const torch::Tensor& argmax,
                                   int64_t n) {
  TORCH_CHECK(grad_out.dim() == 2 && argmax.sizes() == grad_out.sizes() &&
                  argmax.scalar_type() == torch::kInt64,
              "segment_max_backward: grad_out ", grad_out.sizes(), " and argmax ", argmax.sizes(),
              " (int64) must both be [m, C]");
  const int64_t m = grad_out.size(0), C = grad_out.size(1);
  const torch::Tensor ac = argmax.contiguous();
  torch::Tensor gx = torch::zeros({n, C}, grad_out.options());  // [n, C]
  const torch::Tensor gc = grad_out.contiguous();               // [m, C]
  const int64_t* pa = ac.data_ptr<int64_t>();
  for (int64_t k = 0; k < m * C; ++k)
    TORCH_CHECK(pa[k] >= -1 && pa[k] < n, "segment_max_backward: argmax ", pa[k],
                " is outside [-1, ", n, ")");
  AT_DISPATCH_FLOATING_TYPES(gc.scalar_type(), "segment_max_backward", [&] {
    const scalar_t* pg = gc.data_ptr<scalar_t>();
    scalar_t* px = gx.data_ptr<scalar_t>();
    // Each (row, c) is the argmax of one (segment, c) at most: disjoint writes.
    at::parallel_for(0, m, kGrain, [&](int64_t begin, int64_t end) {
      for (int64_t s = begin; s < end; ++s)
        for (int64_t c = 0; c < C; ++c) {
          const int64_t i = pa[s * C + c];
          if (i >= 0) px[i * C + c] = pg[s * C + c];
        }
    });
  });
  return gx;
}

torch::Tensor segment_mean_cpu(const torch::Tensor& x, const torch::Tensor& segment, int64_t m) {
  check_segment_args("segment_mean_cpu", x, segment, m);
  TORCH_CHECK(x.scalar_type() == torch::kFloat32, "segment_mean_cpu: float32 only, got ",
              x.scalar_type());
  const torch::Tensor xc = x.detach().contiguous();  // [n, C]
  const torch::Tensor sc = segment.contiguous();     // [n]
  const int64_t n = xc.size(0), C = xc.size(1);
  const Csr g = group_rows(sc.data_ptr<int64_t>(), n, m);
  torch::Tensor out = torch::empty({m, C}, torch::kFloat32);  // [m, C]
  const float* px = xc.data_ptr<float>();
  float* po = out.data_ptr<float>();
  at::parallel_for(0, m, kGrain, [&](int64_t begin, int64_t end) {
    std::vector<double> acc(static_cast<size_t>(C));
    for (int64_t s = begin; s < end; ++s) {
      std::fill(acc.begin(), acc.end(), 0.0);
      const int64_t b = g.start[size_t(s)], e = g.start[size_t(s + 1)];
      for (int64_t k = b; k < e; ++k) {
        const float* xi = px + g.rows[size_t(k)] * C;
        for (int64_t c = 0; c < C; ++c) acc[size_t(c)] += double(xi[c]);
      }
      const double inv = e > b ? 1.0 / double(e - b) : 0.0;
      for (int64_t c = 0; c < C; ++c) po[s * C + c] = float(acc[size_t(c)] * inv);
    }
  });
  return out;
}

}  // namespace premamba::ops
