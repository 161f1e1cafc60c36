// SubMConv3d forward on CPU (fast path: the engine's per-instruction-set kernel, the one
// inference runs), argument checks and the dispatcher.
#include <ATen/Parallel.h>

#include <algorithm>

#include "engine/kernels.hpp"
#include "premamba/flops.hpp"
#include "premamba/ops/submanifold_conv.hpp"

namespace premamba::ops {

void check_submanifold_conv3d_args(const torch::Tensor& features, const KernelMap& kmap,
                                   const torch::Tensor& weight, const torch::Tensor& bias) {
  TORCH_CHECK(kmap.defined(), "submanifold_conv3d: the kernel map is empty (default-constructed)");
  TORCH_CHECK(features.defined() && weight.defined(),
              "submanifold_conv3d: features and weight must be defined");
  TORCH_CHECK(features.dim() == 2, "submanifold_conv3d: features must be [n, Cin], got ",
              features.sizes());
  TORCH_CHECK(features.size(0) == kmap.size(), "submanifold_conv3d: features ", features.sizes(),
              " has ", features.size(0), " rows but the kernel map has ", kmap.size(), " sites");
  TORCH_CHECK(weight.dim() == 5 && weight.size(1) == KernelMap::kSize &&
                  weight.size(2) == KernelMap::kSize && weight.size(3) == KernelMap::kSize,
              "submanifold_conv3d: weight must be [Cout, 3, 3, 3, Cin] (KRSC), got ",
              weight.sizes());
  TORCH_CHECK(weight.size(4) == features.size(1), "submanifold_conv3d: weight ", weight.sizes(),
              " expects Cin = ", weight.size(4), " but features ", features.sizes(), " has ",
              features.size(1));
  const auto dtype = features.scalar_type();
  TORCH_CHECK((dtype == torch::kFloat32 || dtype == torch::kFloat64) &&
                  weight.scalar_type() == dtype && (!bias.defined() || bias.scalar_type() == dtype),
              "submanifold_conv3d: features, weight and bias must all be float32 (or all float64), "
              "got ",
              features.scalar_type(), ", ", weight.scalar_type(), " and ",
              bias.defined() ? toString(bias.scalar_type()) : "no bias");
  TORCH_CHECK(features.device().is_cpu() && weight.device().is_cpu(),
              "submanifold_conv3d: only CPU tensors are supported (features on ", features.device(),
              ", weight on ", weight.device(), ")");
  if (bias.defined()) {
    TORCH_CHECK(bias.dim() == 1 && bias.size(0) == weight.size(0), "submanifold_conv3d: bias ",
                bias.sizes(), " does not match Cout = ", weight.size(0), " of weight ",
                weight.sizes());
    TORCH_CHECK(bias.device().is_cpu(), "submanifold_conv3d: bias on ", bias.device(),
                ", only CPU is supported");
  }
}

torch::Tensor submanifold_conv3d_cpu(const torch::Tensor& features, const KernelMap& kmap,
                                     const torch::Tensor& weight, const torch::Tensor& bias) {
  check_submanifold_conv3d_args(features, kmap, weight, bias);
  TORCH_CHECK(features.scalar_type() == torch::kFloat32,
              "submanifold_conv3d_cpu: float32 only, got ", features.scalar_type());
  const int64_t n = features.size(0), cin = features.size(1), cout = weight.size(0);
  constexpr int K = KernelMap::kVolume;
  const torch::Tensor in = features.detach().contiguous();  // [n, Cin]
  // [Cout, 3, 3, 3, Cin] -> [27, Cin, Coutp]: the Cout run of one (tap, cin) is contiguous,
  // zero-padded to the engine kernel's vector width (engine/kernels.hpp sparse_conv).
  const engine::KernelTable& kt = engine::kernels();
  const int64_t coutp = engine::round_up(cout, kt.width);
  torch::Tensor wt = torch::zeros({K, cin, coutp}, torch::kFloat32);
  wt.narrow(2, 0, cout).copy_(weight.detach().reshape({cout, K, cin}).permute({1, 2, 0}));
  torch::Tensor b;  // [Coutp]
  if (bias.defined()) {
    b = torch::zeros({coutp}, torch::kFloat32);
    b.narrow(0, 0, cout).copy_(bias.detach());
  }
  torch::Tensor out = torch::empty({n, cout}, torch::kFloat32);  // [n, Cout]
  const float* ip = in.data_ptr<float>();
  const float* wp = wt.data_ptr<float>();
  const float* bp = b.defined() ? b.data_ptr<float>() : nullptr;
  const int32_t* nbr = kmap.neighbours().data_ptr<int32_t>();  // [n, 27]
  float* op = out.data_ptr<float>();
  // Rows per task: enough work to amortise scheduling (~27 * Cin * Cout flops per row at most).
  const int64_t grain = std::max<int64_t>(1, 32768 / std::max<int64_t>(1, K * cin * cout / 8));
  // No exceptions inside (plain arithmetic only).
  at::parallel_for(0, n, grain, [&](int64_t begin, int64_t end) {
    kt.sparse_conv(ip, cin, nbr, wp, bp, cout, coutp, op, begin, end);
  });
  return out;
}

torch::Tensor submanifold_conv3d(const torch::Tensor& features, const KernelMap& kmap,
                                 const torch::Tensor& weight, const torch::Tensor& bias) {
  check_submanifold_conv3d_args(features, kmap, weight, bias);
  flops::sparse_conv(double(kmap.pair_count()), double(kmap.size()), double(weight.size(4)),
                     double(weight.size(0)), bias.defined());
  if (features.scalar_type() == torch::kFloat64)
    return submanifold_conv3d_ref(features, kmap, weight, bias);  // the gradient checks' path
  return submanifold_conv3d_cpu(features, kmap, weight, bias);
}

}  // namespace premamba::ops
