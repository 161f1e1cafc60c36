// SubMConv3d forward, the definition in plain loops (see premamba/ops/submanifold_conv.hpp).
#include "premamba/ops/submanifold_conv.hpp"

namespace premamba::ops {

torch::Tensor submanifold_conv3d_ref(const torch::Tensor& features, const KernelMap& kmap,
                                     const torch::Tensor& weight, const torch::Tensor& bias) {
  check_submanifold_conv3d_args(features, kmap, weight, bias);
  const int64_t n = features.size(0), cin = features.size(1), cout = weight.size(0);
  constexpr int K = KernelMap::kVolume;
  const torch::Tensor in = features.detach().contiguous();                       // [n, Cin]
  const torch::Tensor w = weight.detach().reshape({cout, K, cin}).contiguous();  // [Cout, 27, Cin]
  const torch::Tensor b =
      bias.defined() ? bias.detach().contiguous() : torch::zeros({cout});  // [Cout]
  torch::Tensor out = torch::empty({n, cout}, torch::kFloat32);            // [n, Cout]
  const float* ip = in.data_ptr<float>();
  const float* wp = w.data_ptr<float>();
  const float* bp = b.data_ptr<float>();
  const int32_t* nbr = kmap.neighbours().data_ptr<int32_t>();  // [n, 27]
  float* op = out.data_ptr<float>();
  for (int64_t p = 0; p < n; ++p) {
    for (int64_t o = 0; o < cout; ++o) {
      double s = bp[o];
      for (int r = 0; r < K; ++r) {
        const int64_t q = nbr[p * K + r];
        if (q < 0) continue;
        for (int64_t c = 0; c < cin; ++c)
          s += double(wp[(o * K + r) * cin + c]) * double(ip[q * cin + c]);
      }
      op[p * cout + o] = float(s);
    }
  }
  return out;
}

}  // namespace premamba::ops
