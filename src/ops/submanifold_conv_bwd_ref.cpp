// SubMConv3d backward, the definition in plain loops (see premamba/ops/submanifold_conv.hpp):
// every active (p, tap) pair scatters its contribution, in double; the fast backward, which
// gathers through the mirror tap instead, is tested against it.
#include <vector>

#include "premamba/ops/submanifold_conv.hpp"

namespace premamba::ops {

SubmConvGrads submanifold_conv3d_bwd_ref(const torch::Tensor& features, const KernelMap& kmap,
                                         const torch::Tensor& weight, const torch::Tensor& bias,
                                         const torch::Tensor& grad_out) {
  check_submanifold_conv3d_bwd_args(features, kmap, weight, bias, grad_out);
  const int64_t n = features.size(0), cin = features.size(1), cout = weight.size(0);
  constexpr int K = KernelMap::kVolume;
  const auto dtype = features.scalar_type();
  const torch::Tensor in = features.detach().to(torch::kFloat64).contiguous();  // [n, Cin]
  const torch::Tensor w =
      weight.detach().reshape({cout, K, cin}).to(torch::kFloat64).contiguous();  // [Cout, 27, Cin]
  const torch::Tensor g = grad_out.detach().to(torch::kFloat64).contiguous();    // [n, Cout]
  std::vector<double> gi(size_t(n * cin), 0.0), gw(size_t(cout * K * cin), 0.0),
      gb(size_t(cout), 0.0);
  const double* ip = in.data_ptr<double>();
  const double* wp = w.data_ptr<double>();
  const double* gp = g.data_ptr<double>();
  const int32_t* nbr = kmap.neighbours().data_ptr<int32_t>();  // [n, 27]
  for (int64_t p = 0; p < n; ++p) {
    for (int64_t o = 0; o < cout; ++o) {
      const double go = gp[p * cout + o];
      gb[size_t(o)] += go;
      for (int r = 0; r < K; ++r) {
        const int64_t q = nbr[p * K + r];
        if (q < 0) continue;
        for (int64_t c = 0; c < cin; ++c) {
          gi[size_t(q * cin + c)] += wp[(o * K + r) * cin + c] * go;
          gw[size_t((o * K + r) * cin + c)] += ip[q * cin + c] * go;
        }
      }
    }
  }
  const auto f64 = torch::TensorOptions().dtype(torch::kFloat64);
  SubmConvGrads out;
  out.grad_input = torch::from_blob(gi.data(), {n, cin}, f64).to(dtype);
  out.grad_weight = torch::from_blob(gw.data(), {cout, 3, 3, 3, cin}, f64).to(dtype);
  if (bias.defined()) out.grad_bias = torch::from_blob(gb.data(), {cout}, f64).to(dtype);
  // from_blob views the vectors: own the results before they go out of scope.
  if (dtype == torch::kFloat64) {
    out.grad_input = out.grad_input.clone();
    out.grad_weight = out.grad_weight.clone();
    if (out.grad_bias.defined()) out.grad_bias = out.grad_bias.clone();
  }
  return out;
}

}  // namespace premamba::ops
