// selective_scan_ref: the definition of the selective scan (see selective_scan.hpp), written as
// the plain recurrence with double accumulation. Slow; tests compare selective_scan_cpu with it.
// Reads float32 (the API's type) or float64 inputs (the autograd wrapper's double path, used by
// the gradient checks) and returns the input dtype; the arithmetic is double either way.
#include <cmath>
#include <vector>

#include "premamba/ops/selective_scan.hpp"

namespace premamba::ops {

namespace {

double softplus_ref(double x) {
  // The CUDA kernel's rule: x <= 20 ? log1p(exp(x)) : x.
  return x <= 20.0 ? std::log1p(std::exp(x)) : x;
}

template <typename T>
torch::Tensor scan_ref(const torch::Tensor& u, const torch::Tensor& delta, const torch::Tensor& A,
                       const torch::Tensor& B, const torch::Tensor& C, const torch::Tensor& D_skip,
                       const torch::Tensor& z, const torch::Tensor& delta_bias,
                       bool delta_softplus) {
  const auto dtype = c10::CppTypeToScalarType<T>::value;
  const int64_t Bt = u.size(0), D = u.size(1), L = u.size(2), N = A.size(1);
  // Accessors honour strides, so the definition accepts any layout.
  const auto uu = u.accessor<T, 3>();      // [Bt, D, L]
  const auto dl = delta.accessor<T, 3>();  // [Bt, D, L]
  const auto aa = A.accessor<T, 2>();      // [D, N]
  const auto bb = B.accessor<T, 3>();      // [Bt, N, L]
  const auto cc = C.accessor<T, 3>();      // [Bt, N, L]
  // Absent optional arguments read as placeholders that are never indexed.
  const torch::Tensor none = torch::zeros({1, 1, 1}, dtype);
  const auto zz = (z.defined() ? z : none).accessor<T, 3>();                      // [Bt, D, L]
  const auto sk = (D_skip.defined() ? D_skip : none.view({1})).accessor<T, 1>();  // [D]
  const auto db = (delta_bias.defined() ? delta_bias : none.view({1})).accessor<T, 1>();  // [D]
  torch::Tensor out = torch::empty({Bt, D, L}, dtype);
  auto oo = out.accessor<T, 3>();  // [Bt, D, L]
  std::vector<double> h(static_cast<size_t>(N));
  for (int64_t b = 0; b < Bt; ++b) {
    for (int64_t d = 0; d < D; ++d) {
      const double bias = delta_bias.defined() ? double(db[d]) : 0.0;
      const double skip = D_skip.defined() ? double(sk[d]) : 0.0;
      std::fill(h.begin(), h.end(), 0.0);
      for (int64_t t = 0; t < L; ++t) {
        double dt = double(dl[b][d][t]) + bias;
        if (delta_softplus) dt = softplus_ref(dt);
        const double ut = uu[b][d][t];
        double y = 0.0;
        for (int64_t n = 0; n < N; ++n) {
          h[size_t(n)] =
              std::exp(dt * double(aa[d][n])) * h[size_t(n)] + dt * double(bb[b][n][t]) * ut;
          y += double(cc[b][n][t]) * h[size_t(n)];
        }
        y += skip * ut;
        if (z.defined()) {
          const double zt = zz[b][d][t];
          y *= zt / (1.0 + std::exp(-zt));
        }
        oo[b][d][t] = T(y);
      }
    }
  }
  return out;
}

}  // namespace

torch::Tensor selective_scan_ref(const SelectiveScanParams& s) {
  if (s.u.scalar_type() == torch::kFloat64)
    return scan_ref<double>(s.u, s.delta, s.A, s.B, s.C, s.D_skip, s.z, s.delta_bias,
                            s.delta_softplus);
  return scan_ref<float>(s.u, s.delta, s.A, s.B, s.C, s.D_skip, s.z, s.delta_bias,
                         s.delta_softplus);
}

}  // namespace premamba::ops
