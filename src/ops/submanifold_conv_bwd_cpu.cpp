// SubMConv3d backward on CPU (fast path, float32) and the backward's argument checks.
#include <ATen/Parallel.h>

#include <algorithm>
#include <vector>

#include "premamba/ops/submanifold_conv.hpp"

namespace premamba::ops {

namespace {

constexpr int K = KernelMap::kVolume;
// Pairs summed in float32 before they are added to the double total of grad_weight: keeps the
// float32 inner loop vectorised while the long sums (n pairs per tap) stay accurate.
constexpr int64_t kPairBlock = 256;

/// grad_in rows [begin, end): grad_in[q] = sum_r W[:, mirror(r)]^T g[nbr[q][r]], taps in order.
void grad_input_rows(const float* __restrict g,   // [n, Cout]
                     const float* __restrict wm,  // [27, Cout, Cin]
                     const int32_t* __restrict nbr, float* __restrict gi, int64_t cin, int64_t cout,
                     int64_t begin, int64_t end) {
  for (int64_t q = begin; q < end; ++q) {
    float* __restrict acc = gi + q * cin;  // [Cin], zero-initialised by the caller
    for (int r = 0; r < K; ++r) {
      const int64_t p = nbr[q * K + r];
      if (p < 0) continue;
      const float* __restrict w = wm + int64_t(KernelMap::mirror(r)) * cout * cin;  // [Cout, Cin]
      const float* __restrict gp = g + p * cout;
      for (int64_t o = 0; o < cout; ++o) {
        const float go = gp[o];
        const float* __restrict wo = w + o * cin;
        for (int64_t c = 0; c < cin; ++c) acc[c] += go * wo[c];
      }
    }
  }
}

/// grad_W of tap r as [Cout, Cin]: sum over the rows p with a neighbour q at tap r of
/// g[p] in[q]^T, rows in ascending order, blocks of kPairBlock pairs in float, totals in double.
void grad_weight_tap(const float* __restrict g, const float* __restrict in,
                     const int32_t* __restrict nbr, int64_t n, int64_t cin, int64_t cout, int r,
                     float* __restrict out) {
  const size_t sz = size_t(cout * cin);
  std::vector<float> blk(sz, 0.f);
  std::vector<double> tot(sz, 0.0);
  int64_t pairs = 0;
  const auto flush = [&] {
    for (size_t i = 0; i < sz; ++i) {
      tot[i] += double(blk[i]);
      blk[i] = 0.f;
    }
  };
  float* __restrict b = blk.data();
  for (int64_t p = 0; p < n; ++p) {
    const int64_t q = nbr[p * K + r];
    if (q < 0) continue;
    const float* __restrict x = in + q * cin;
    const float* __restrict gp = g + p * cout;
    for (int64_t o = 0; o < cout; ++o) {
      const float go = gp[o];
      float* __restrict bo = b + o * cin;
      for (int64_t c = 0; c < cin; ++c) bo[c] += go * x[c];
    }
    if (++pairs % kPairBlock == 0) flush();
  }
  flush();
  for (size_t i = 0; i < sz; ++i) out[i] = float(tot[i]);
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
  check_submanifold_conv3d_bwd_args(features, kmap, weight, bias, grad_out);
  TORCH_CHECK(features.scalar_type() == torch::kFloat32,
              "submanifold_conv3d_bwd_cpu: float32 only, got ", features.scalar_type());
  const int64_t n = features.size(0), cin = features.size(1), cout = weight.size(0);
  const torch::Tensor in = features.detach().contiguous();  // [n, Cin]
  const torch::Tensor g = grad_out.detach().contiguous();   // [n, Cout]
  // [Cout, 3, 3, 3, Cin] -> [27, Cout, Cin]: the Cin run of one (tap, cout) is contiguous.
  const torch::Tensor wm = weight.detach().reshape({cout, K, cin}).permute({1, 0, 2}).contiguous();
  torch::Tensor gi = torch::zeros({n, cin}, torch::kFloat32);         // [n, Cin]
  torch::Tensor gwt = torch::empty({K, cout, cin}, torch::kFloat32);  // [27, Cout, Cin]
  const float* gp = g.data_ptr<float>();
  const float* ip = in.data_ptr<float>();
  const float* wp = wm.data_ptr<float>();
  const int32_t* nbr = kmap.neighbours().data_ptr<int32_t>();  // [n, 27]
  float* gip = gi.data_ptr<float>();
  float* gwp = gwt.data_ptr<float>();
  // No exceptions inside the parallel bodies (plain arithmetic and std::vector only; an
  // allocation failure would terminate, as in any other kernel).
  const int64_t grain = std::max<int64_t>(1, 32768 / std::max<int64_t>(1, K * cin * cout / 8));
  at::parallel_for(0, n, grain, [&](int64_t begin, int64_t end) {
    grad_input_rows(gp, wp, nbr, gip, cin, cout, begin, end);
  });
  at::parallel_for(0, K, 1, [&](int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r)
      grad_weight_tap(gp, ip, nbr, n, cin, cout, int(r), gwp + r * cout * cin);
  });
  SubmConvGrads out;
  out.grad_input = gi;
  out.grad_weight = gwt.permute({1, 0, 2}).reshape({cout, 3, 3, 3, cin}).contiguous();
  if (bias.defined()) out.grad_bias = g.to(torch::kFloat64).sum(0).to(torch::kFloat32);  // [Cout]
  return out;
}

}  // namespace premamba::ops
