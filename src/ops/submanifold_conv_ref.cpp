// SubMConv3d forward, the definition in plain loops (see premamba/ops/submanifold_conv.hpp).
#include "premamba/ops/submanifold_conv.hpp"

namespace premamba::ops {

namespace {

template <typename T>
void conv_ref(const T* ip, const T* wp, const T* bp, const int32_t* nbr, T* op, int64_t n,
              int64_t cin, int64_t cout) {
  constexpr int K = KernelMap::kVolume;
  for (int64_t p = 0; p < n; ++p) {
    for (int64_t o = 0; o < cout; ++o) {
      double s = bp ? double(bp[o]) : 0.0;
      for (int r = 0; r < K; ++r) {
        const int64_t q = nbr[p * K + r];
        if (q < 0) continue;
        for (int64_t c = 0; c < cin; ++c)
          s += double(wp[(o * K + r) * cin + c]) * double(ip[q * cin + c]);
      }
      op[p * cout + o] = T(s);
    }
  }
}

}  // namespace

torch::Tensor submanifold_conv3d_ref(const torch::Tensor& features, const KernelMap& kmap,
                                     const torch::Tensor& weight, const torch::Tensor& bias) {
  check_submanifold_conv3d_args(features, kmap, weight, bias);
  const int64_t n = features.size(0), cin = features.size(1), cout = weight.size(0);
  constexpr int K = KernelMap::kVolume;
  const torch::Tensor in = features.detach().contiguous();                       // [n, Cin]
  const torch::Tensor w = weight.detach().reshape({cout, K, cin}).contiguous();  // [Cout, 27, Cin]
  const torch::Tensor b = bias.defined() ? bias.detach().contiguous() : torch::Tensor();  // [Cout]
  torch::Tensor out = torch::empty({n, cout}, in.options());   // [n, Cout]
  const int32_t* nbr = kmap.neighbours().data_ptr<int32_t>();  // [n, 27]
  AT_DISPATCH_FLOATING_TYPES(in.scalar_type(), "submanifold_conv3d_ref", [&] {
    conv_ref<scalar_t>(in.data_ptr<scalar_t>(), w.data_ptr<scalar_t>(),
                       b.defined() ? b.data_ptr<scalar_t>() : nullptr, nbr,
                       out.data_ptr<scalar_t>(), n, cin, cout);
  });
  return out;
}

}  // namespace premamba::ops
