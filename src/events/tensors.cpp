#include "premamba/tensors.hpp"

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

int configure_threads(int requested) {
  const int n = resolve_thread_count(requested);
  at::set_num_threads(n);
  return n;
}

}  // namespace premamba
