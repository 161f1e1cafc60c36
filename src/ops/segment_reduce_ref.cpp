// Segment max / mean, the definitions in plain loops (see premamba/ops/segment_reduce.hpp).
#include <limits>
#include <vector>

#include "premamba/ops/segment_reduce.hpp"

namespace premamba::ops {

void check_segment_args(const char* op, const torch::Tensor& x, const torch::Tensor& segment,
                        int64_t m) {
  TORCH_CHECK(x.defined() && x.dim() == 2, op, ": x must be [n, C], got ",
              x.defined() ? x.sizes() : c10::IntArrayRef{});
  TORCH_CHECK(x.scalar_type() == torch::kFloat32 || x.scalar_type() == torch::kFloat64, op,
              ": x must be float32 or float64, got ", x.scalar_type());
  TORCH_CHECK(segment.defined() && segment.dim() == 1 && segment.size(0) == x.size(0), op,
              ": segment must be [n] = [", x.size(0), "], got ",
              segment.defined() ? segment.sizes() : c10::IntArrayRef{});
  TORCH_CHECK(segment.scalar_type() == torch::kInt64, op, ": segment must be int64, got ",
              segment.scalar_type());
  TORCH_CHECK(x.device().is_cpu() && segment.device().is_cpu(), op, ": CPU tensors only");
  TORCH_CHECK(m >= 0, op, ": m must be >= 0, got ", m);
  const torch::Tensor sc = segment.contiguous();
  const int64_t* ps = sc.data_ptr<int64_t>();
  for (int64_t i = 0; i < sc.size(0); ++i)
    TORCH_CHECK(ps[i] >= 0 && ps[i] < m, op, ": segment[", i, "] = ", ps[i], " is outside [0, ", m,
                ")");
}

SegmentMax segment_max_ref(const torch::Tensor& x, const torch::Tensor& segment, int64_t m) {
  check_segment_args("segment_max_ref", x, segment, m);
  const torch::Tensor xd = x.detach().to(torch::kFloat64).contiguous();  // [n, C]
  const torch::Tensor sc = segment.contiguous();                         // [n]
  const int64_t n = xd.size(0), C = xd.size(1);
  std::vector<double> best(size_t(m * C), -std::numeric_limits<double>::infinity());
  SegmentMax r;
  r.argmax = torch::full({m, C}, -1, torch::kInt64);
  const double* px = xd.data_ptr<double>();
  const int64_t* ps = sc.data_ptr<int64_t>();
  int64_t* pa = r.argmax.data_ptr<int64_t>();
  for (int64_t i = 0; i < n; ++i)
    for (int64_t c = 0; c < C; ++c) {
      const size_t k = size_t(ps[i] * C + c);
      // The first row of a segment always takes the slot; later rows only when strictly larger.
      if (pa[k] < 0 || px[i * C + c] > best[k]) {
        best[k] = px[i * C + c];
        pa[k] = i;
      }
    }
  r.values = torch::from_blob(best.data(), {m, C}, torch::kFloat64).to(x.scalar_type()).clone();
  return r;
}

torch::Tensor segment_mean_ref(const torch::Tensor& x, const torch::Tensor& segment, int64_t m) {
  check_segment_args("segment_mean_ref", x, segment, m);
  const torch::Tensor xd = x.detach().to(torch::kFloat64).contiguous();  // [n, C]
  const torch::Tensor sc = segment.contiguous();                         // [n]
  const int64_t n = xd.size(0), C = xd.size(1);
  std::vector<double> sum(size_t(m * C), 0.0), count(size_t(m), 0.0);
  const double* px = xd.data_ptr<double>();
  const int64_t* ps = sc.data_ptr<int64_t>();
  for (int64_t i = 0; i < n; ++i) {
    count[size_t(ps[i])] += 1;
    for (int64_t c = 0; c < C; ++c) sum[size_t(ps[i] * C + c)] += px[i * C + c];
  }
  for (int64_t s = 0; s < m; ++s)
    for (int64_t c = 0; c < C; ++c)
      if (count[size_t(s)] > 0) sum[size_t(s * C + c)] /= count[size_t(s)];
  return torch::from_blob(sum.data(), {m, C}, torch::kFloat64).to(x.scalar_type()).clone();
}

}  // namespace premamba::ops
