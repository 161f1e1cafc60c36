// SubMConv3d forward on CPU (fast path), argument checks and the dispatcher.
#include <ATen/Parallel.h>

#include <cstring>
#include <vector>

#include "premamba/flops.hpp"
#include "premamba/ops/submanifold_conv.hpp"

namespace premamba::ops {

namespace {

struct RowArgs {
  const float* in;     // [n, Cin]
  const float* wt;     // [27, Cin, Cout]
  const float* bias;   // [Cout] or null
  const int32_t* nbr;  // [n, 27]
  float* out;          // [n, Cout]
  int64_t cin, cout;
};

/// Output rows [begin, end), any Cout. Summation order per output element: bias, then taps
/// 0..26, each over cin 0..Cin-1 (the same order in both kernels and for any thread split).
void conv_rows_generic(const RowArgs& a, int64_t begin, int64_t end) {
  constexpr int K = KernelMap::kVolume;
  const int64_t cin = a.cin, cout = a.cout;
  std::vector<float> buf(static_cast<size_t>(cout));
  float* __restrict acc = buf.data();  // [Cout]
  for (int64_t p = begin; p < end; ++p) {
    for (int64_t o = 0; o < cout; ++o) acc[o] = a.bias ? a.bias[o] : 0.f;
    const int32_t* row = a.nbr + p * K;
    for (int r = 0; r < K; ++r) {
      const int64_t q = row[r];
      if (q < 0) continue;
      const float* __restrict x = a.in + q * cin;         // [Cin]
      const float* __restrict w = a.wt + r * cin * cout;  // [Cin, Cout]
      for (int64_t c = 0; c < cin; ++c) {
        const float xv = x[c];
        const float* __restrict wc = w + c * cout;
        for (int64_t o = 0; o < cout; ++o) acc[o] += xv * wc[o];
      }
    }
    std::memcpy(a.out + p * cout, acc, size_t(cout) * sizeof(float));
  }
}

/// The same for Cout = 4 * V known at compile time: the accumulator row lives in V vector
/// registers (GCC/Clang vector extension; element-wise, so the order is the generic one).
template <int V>
void conv_rows_vec(const RowArgs& a, int64_t begin, int64_t end) {
  typedef float v4 __attribute__((vector_size(16)));
  constexpr int K = KernelMap::kVolume, CO = 4 * V;
  const int64_t cin = a.cin;
  for (int64_t p = begin; p < end; ++p) {
    v4 acc[V];  // [Cout]
    if (a.bias)
      std::memcpy(acc, a.bias, sizeof(acc));
    else
      for (int j = 0; j < V; ++j) acc[j] = v4{0.f, 0.f, 0.f, 0.f};
    const int32_t* row = a.nbr + p * K;
    for (int r = 0; r < K; ++r) {
      const int64_t q = row[r];
      if (q < 0) continue;
      const float* x = a.in + q * cin;       // [Cin]
      const float* w = a.wt + r * cin * CO;  // [Cin, Cout]
      for (int64_t c = 0; c < cin; ++c) {
        const float xv = x[c];
        const v4 xb = {xv, xv, xv, xv};
        for (int j = 0; j < V; ++j) {
          v4 wj;
          std::memcpy(&wj, w + c * CO + 4 * j, sizeof(wj));  // unaligned load
          acc[j] += xb * wj;
        }
      }
    }
    std::memcpy(a.out + p * CO, acc, sizeof(acc));
  }
}

}  // namespace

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
  // [Cout, 3, 3, 3, Cin] -> [27, Cin, Cout]: the Cout run of one (tap, cin) is contiguous.
  const torch::Tensor wt = weight.detach().reshape({cout, K, cin}).permute({1, 2, 0}).contiguous();
  const torch::Tensor b = bias.defined() ? bias.detach().contiguous() : torch::Tensor();  // [Cout]
  torch::Tensor out = torch::empty({n, cout}, torch::kFloat32);  // [n, Cout]
  const float* __restrict ip = in.data_ptr<float>();
  const float* __restrict wp = wt.data_ptr<float>();
  const float* __restrict bp = b.defined() ? b.data_ptr<float>() : nullptr;
  const int32_t* __restrict nbr = kmap.neighbours().data_ptr<int32_t>();  // [n, 27]
  float* __restrict op = out.data_ptr<float>();

  // Rows per task: enough work to amortise scheduling (~27 * Cin * Cout flops per row at most).
  const int64_t grain = std::max<int64_t>(1, 32768 / std::max<int64_t>(1, K * cin * cout / 8));
  const RowArgs a{ip, wp, bp, nbr, op, cin, cout};
  // No exceptions inside (plain arithmetic only).
  at::parallel_for(0, n, grain, [&](int64_t begin, int64_t end) {
    switch (cout) {
      case 8: conv_rows_vec<2>(a, begin, end); break;
      case 16: conv_rows_vec<4>(a, begin, end); break;
      case 32: conv_rows_vec<8>(a, begin, end); break;
      case 64: conv_rows_vec<16>(a, begin, end); break;
      default: conv_rows_generic(a, begin, end); break;
    }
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
