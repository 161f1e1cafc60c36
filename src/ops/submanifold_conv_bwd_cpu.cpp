// SubMConv3d backward on CPU (fast path, float32) and the backward's argument checks. The inner
// loops are the engine's kernels (one copy per instruction set): its sparse conv for grad_input,
// outer_accumulate for grad_weight.
#include <ATen/Parallel.h>

#include <algorithm>
#include <vector>

#include "engine/kernels.hpp"
#include "ops/with_kernels.hpp"
#include "premamba/ops/submanifold_conv.hpp"

namespace premamba::ops {

namespace {

constexpr int K = KernelMap::kVolume;
// Pairs summed in float32 before they are added to the double total of grad_weight: keeps the
// float32 inner loop vectorised while the long sums (n pairs per tap) stay accurate.
constexpr int64_t kPairBlock = 256;

/// grad_W of tap r as [Cout, Cin]: sum over the rows p with a neighbour q at tap r of
/// g[p] in[q]^T, rows in ascending order, blocks of kPairBlock pairs gathered (G [pairs, Coutq],
/// X [pairs, Cinp], zero padded) and summed in float by the kernel, totals in double.
void grad_weight_tap(const engine::KernelTable& kt, const float* g, const float* in,
                     const int32_t* nbr, int64_t n, int64_t cin, int64_t cout, int r, float* out) {
  const int64_t coutq = engine::round_up(std::max<int64_t>(cout, 1), 4);
  const int64_t cinp = engine::round_up(std::max<int64_t>(cin, 1), kt.width);
  std::vector<float> G(size_t(kPairBlock * coutq), 0.f), X(size_t(kPairBlock * cinp), 0.f);
  std::vector<double> tot(size_t(coutq * cinp), 0.0);
  int64_t m = 0;
  for (int64_t p = 0; p < n; ++p) {
    const int64_t q = nbr[p * K + r];
    if (q < 0) continue;
    std::copy_n(g + p * cout, cout, G.data() + m * coutq);
    std::copy_n(in + q * cin, cin, X.data() + m * cinp);
    if (++m == kPairBlock) {
      kt.outer_accumulate(G.data(), coutq, X.data(), cinp, m, tot.data());
      m = 0;
    }
  }
  if (m > 0) kt.outer_accumulate(G.data(), coutq, X.data(), cinp, m, tot.data());
  for (int64_t o = 0; o < cout; ++o)
    for (int64_t c = 0; c < cin; ++c) out[o * cin + c] = float(tot[size_t(o * cinp + c)]);
}

}  // namespace

void check_submanifold_conv3d_bwd_args(const torch::Tensor& features, const KernelMap& kmap,
                                       const torch::Tensor& weight, const torch::Tensor& bias,
                                       const torch::Tensor& grad_out) {
  check_submanifold_conv3d_args(features, kmap, weight, bias);
  TORCH_CHECK(grad_out.defined() && grad_out.dim() == 2 && grad_out.size(0) == features.size(0) &&
                  grad_out.size(1) == weight.size(0),
              "submanifold_conv3d backward: grad_out must be [n, Cout] = [", features.size(0), ", ",
              weight.size(0), "], got ",
              grad_out.defined() ? grad_out.sizes() : c10::IntArrayRef{});
  TORCH_CHECK(grad_out.scalar_type() == features.scalar_type() && grad_out.device().is_cpu(),
              "submanifold_conv3d backward: grad_out must be a CPU ", features.scalar_type(),
              " tensor, got ", grad_out.scalar_type(), " on ", grad_out.device());
}

SubmConvGrads submanifold_conv3d_bwd_cpu(const torch::Tensor& features, const KernelMap& kmap,
                                         const torch::Tensor& weight, const torch::Tensor& bias,
                                         const torch::Tensor& grad_out) {
  return submanifold_conv3d_bwd_cpu_with(engine::kernels(), features, kmap, weight, bias, grad_out);
}

SubmConvGrads submanifold_conv3d_bwd_cpu_with(const engine::KernelTable& kt,
                                              const torch::Tensor& features, const KernelMap& kmap,
                                              const torch::Tensor& weight,
                                              const torch::Tensor& bias,
                                              const torch::Tensor& grad_out) {
  check_submanifold_conv3d_bwd_args(features, kmap, weight, bias, grad_out);
  TORCH_CHECK(features.scalar_type() == torch::kFloat32,
              "submanifold_conv3d_bwd_cpu: float32 only, got ", features.scalar_type());
  const int64_t n = features.size(0), cin = features.size(1), cout = weight.size(0);
  const int64_t cinp = engine::round_up(std::max<int64_t>(cin, 1), kt.width);
  const torch::Tensor in = features.detach().contiguous();  // [n, Cin]
  const torch::Tensor g = grad_out.detach().contiguous();   // [n, Cout]
  // grad_in is a SubMConv3d of g with the taps mirrored and each tap's matrix transposed:
  // grad_in[q] = sum_r W[:, mirror(r)]^T g[nbr[q][r]], run by the engine's sparse conv kernel
  // with weights [27, Cout, Cinp]: tap r holds W[:, mirror(r), :] (the [Cout, Cin] of that tap).
  const torch::Tensor wm =
      weight.detach().reshape({cout, K, cin}).permute({1, 0, 2});  // [27,Co,Ci]
  torch::Tensor wt = torch::zeros({K, cout, cinp}, torch::kFloat32);
  for (int r = 0; r < K; ++r) wt[r].narrow(1, 0, cin).copy_(wm[KernelMap::mirror(r)]);
  torch::Tensor gi = torch::empty({n, cin}, torch::kFloat32);         // [n, Cin]
  torch::Tensor gwt = torch::empty({K, cout, cin}, torch::kFloat32);  // [27, Cout, Cin]
  const float* gp = g.data_ptr<float>();
  const float* ip = in.data_ptr<float>();
  const float* wtp = wt.data_ptr<float>();
  const int32_t* nbr = kmap.neighbours().data_ptr<int32_t>();  // [n, 27]
  float* gip = gi.data_ptr<float>();
  float* gwp = gwt.data_ptr<float>();
  // No exceptions inside the parallel bodies (plain arithmetic and std::vector only; an
  // allocation failure would terminate, as in any other kernel).
  const int64_t grain = std::max<int64_t>(1, 32768 / std::max<int64_t>(1, K * cin * cout / 8));
  at::parallel_for(0, n, grain, [&](int64_t begin, int64_t end) {
    kt.sparse_conv(gp, cout, nbr, wtp, nullptr, cin, cinp, gip, begin, end);
  });
  at::parallel_for(0, K, 1, [&](int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r)
      grad_weight_tap(kt, gp, ip, nbr, n, cin, cout, int(r), gwp + r * cout * cin);
  });
  SubmConvGrads out;
  out.grad_input = gi;
  out.grad_weight = gwt.permute({1, 0, 2}).reshape({cout, 3, 3, 3, cin}).contiguous();
  if (bias.defined()) out.grad_bias = g.to(torch::kFloat64).sum(0).to(torch::kFloat32);  // [Cout]
  return out;
}

}  // namespace premamba::ops
