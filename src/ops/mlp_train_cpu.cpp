// The fused MLP branch for training (premamba/ops/mlp_train.hpp): forward with saved
// activations, backward, and the autograd node. The definition it is tested against is the
// reference modules' autograd (tests/ops/test_mlp_train.cpp).
#include <ATen/Parallel.h>
#include <torch/torch.h>

#include <cmath>
#include <vector>

#include "ops/autograd_support.hpp"
#include "ops/train_gemm.hpp"
#include "ops/train_rows.hpp"
#include "premamba/ops/mlp_train.hpp"
#include "premamba/profile.hpp"

namespace premamba::ops {

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;
using train_rows::kRowTile;

/// One node's passes; the forward's saved tensors are in x's scalar type T.
struct MlpPass {
  // Saved by the forward.
  torch::Tensor xhat, rstd, h1, a1;  // [n, C], [n], [n, H], [n, H]

  template <class T>
  torch::Tensor forward(const torch::Tensor& x, const std::vector<torch::Tensor>& w,
                        const torch::Tensor& keep) {
    OpTimer t("fused.mlp (LayerNorm, fc1, GELU, fc2, residual)", 4.0 * sizeof(T) * x.numel());
    const int64_t n = x.size(0), C = x.size(1);
    const auto opt = x.options();
    xhat = torch::empty({n, C}, opt);
    rstd = torch::empty({n}, opt);
    torch::Tensor hn = torch::empty({n, C}, opt);  // [n, C] LN output
    train_rows::layer_norm_forward(x.data_ptr<T>(), static_cast<const int64_t*>(nullptr), n, C,
                                   w[0].data_ptr<T>(), w[1].data_ptr<T>(), xhat.data_ptr<T>(),
                                   rstd.data_ptr<T>(), hn.data_ptr<T>());
    h1 = train_gemm::mm(hn, w[2].t(), w[3]);  // [n, H]
    a1 = torch::empty_like(h1);
    const int64_t H = h1.size(1);
    const T* ph = h1.data_ptr<T>();
    T* pa = a1.data_ptr<T>();
    at::parallel_for(0, n, kRowTile, [&](int64_t j0, int64_t j1) {
      train_rows::vmath(4, ph + j0 * H, pa + j0 * H, (j1 - j0) * H);
    });
    const torch::Tensor y = train_gemm::mm(a1, w[4].t(), w[5]);  // [n, C]
    return keep.defined() ? x + y * keep.unsqueeze(1) : x + y;
  }

  /// [dx, d norm.weight, d norm.bias, d fc1.weight, d fc1.bias, d fc2.weight, d fc2.bias].
  template <class T>
  std::vector<torch::Tensor> backward(const std::vector<torch::Tensor>& w,
                                      const torch::Tensor& keep, const torch::Tensor& dout) const {
    OpTimer t("fused.mlp backward", 8.0 * sizeof(T) * dout.numel());
    const int64_t n = h1.size(0), H = h1.size(1), C = xhat.size(1);
    std::vector<torch::Tensor> g(7);
    const torch::Tensor dy = keep.defined() ? dout * keep.unsqueeze(1) : dout;  // [n, C]
    g[5] = train_gemm::mm_tn(dy, a1);                                           // [C, H]
    g[6] = dy.sum(0);
    torch::Tensor dh1 = train_gemm::mm(dy, w[4]);  // [n, H] d GELU(h1), then d h1
    {
      const T *ph = h1.data_ptr<T>(), *pa = a1.data_ptr<T>();
      T* pd = dh1.data_ptr<T>();
      at::parallel_for(0, n, kRowTile, [&](int64_t j0, int64_t j1) {
        std::vector<T> e(static_cast<size_t>(H));
        for (int64_t j = j0; j < j1; ++j) {
          const int64_t o = j * H;
          for (int64_t k = 0; k < H; ++k) e[size_t(k)] = T(-0.5) * ph[o + k] * ph[o + k];
          train_rows::vmath(0, e.data(), e.data(), H);  // exp(-h^2 / 2)
          for (int64_t k = 0; k < H; ++k) {
            const T h = ph[o + k];
            const T Phi = h != T(0) ? pa[o + k] / h : T(0.5);
            pd[o + k] *= Phi + h * e[size_t(k)] * T(0.39894228040143267794);  // 1 / sqrt(2 pi)
          }
        }
      });
    }
    const torch::Tensor hn = xhat * w[0] + w[1];  // [n, C] recomputed
    g[3] = train_gemm::mm_tn(dh1, hn);            // [H, C]
    g[4] = dh1.sum(0);
    const torch::Tensor dhn = train_gemm::mm(dh1, w[2]);  // [n, C]
    torch::Tensor dx = torch::empty({n, C}, dout.options());
    std::vector<T> dln(static_cast<size_t>(2 * C), T(0));
    train_rows::layer_norm_backward(dhn.data_ptr<T>(), xhat.data_ptr<T>(), rstd.data_ptr<T>(), n, C,
                                    w[0].data_ptr<T>(), dx.data_ptr<T>(), dln.data());
    g[0] = dx.add_(dout);
    g[1] = torch::from_blob(dln.data(), {C}, dout.options()).clone();
    g[2] = torch::from_blob(dln.data() + C, {C}, dout.options()).clone();
    return g;
  }
};

struct MlpState : torch::CustomClassHolder {
  std::vector<torch::Tensor> w;  // in x's dtype: norm w, b, fc1 w, b, fc2 w, b
  torch::Tensor keep;            // [n] in x's dtype, or undefined
  MlpPass pass;
  bool is_double = false;
};

class MlpFusedFunction : public torch::autograd::Function<MlpFusedFunction> {
 public:
  static torch::Tensor forward(AutogradContext* ctx, const torch::Tensor& x_in,
                               const torch::Tensor& ln_w, const torch::Tensor& ln_b,
                               const torch::Tensor& w1, const torch::Tensor& b1,
                               const torch::Tensor& w2, const torch::Tensor& b2,
                               const torch::Tensor& keep) {
    auto st = c10::make_intrusive<MlpState>();
    const auto dt = x_in.scalar_type();
    for (const torch::Tensor* p : {&ln_w, &ln_b, &w1, &b1, &w2, &b2})
      st->w.push_back(p->detach().to(dt).contiguous());
    if (!autograd_support::is_placeholder(keep)) st->keep = keep.to(dt).contiguous();
    const torch::Tensor x = x_in.contiguous();
    st->is_double = dt == torch::kFloat64;
    torch::Tensor out = st->is_double ? st->pass.forward<double>(x, st->w, st->keep)
                                      : st->pass.forward<float>(x, st->w, st->keep);
    ctx->saved_data["state"] = c10::IValue::make_capsule(std::move(st));
    ctx->saved_data["dtypes"] = autograd_support::scalar_types({ln_w, ln_b, w1, b1, w2, b2});
    return out;
  }

  static variable_list backward(AutogradContext* ctx, variable_list grad_outputs) {
    const c10::intrusive_ptr<torch::CustomClassHolder> cap = ctx->saved_data["state"].toCapsule();
    const auto* st = static_cast<const MlpState*>(cap.get());
    const std::vector<int64_t> dtypes = ctx->saved_data["dtypes"].toIntVector();
    torch::Tensor g = grad_outputs[0];
    const torch::Tensor& xhat = st->pass.xhat;
    g = g.defined() ? g.to(xhat.scalar_type()).contiguous() : torch::zeros_like(xhat);
    std::vector<torch::Tensor> gr = st->is_double ? st->pass.backward<double>(st->w, st->keep, g)
                                                  : st->pass.backward<float>(st->w, st->keep, g);
    autograd_support::cast_to(gr, dtypes, 1);
    gr.emplace_back();  // keep
    return gr;
  }
};

}  // namespace

torch::Tensor mlp_block_fused(const torch::Tensor& x, const torch::nn::LayerNormImpl& norm,
                              const torch::nn::LinearImpl& fc1, const torch::nn::LinearImpl& fc2,
                              const torch::Tensor& keep) {
  const int64_t C = norm.weight.numel();
  TORCH_CHECK(x.dim() == 2 && x.size(1) == C, "mlp_block_fused: x must be [n, ", C, "], got ",
              x.sizes());
  TORCH_CHECK(x.scalar_type() == torch::kFloat32 || x.scalar_type() == torch::kFloat64,
              "mlp_block_fused: x must be float32 or float64, got ", x.scalar_type());
  TORCH_CHECK(fc1.weight.size(1) == C && fc2.weight.size(0) == C &&
                  fc2.weight.size(1) == fc1.weight.size(0) && fc1.bias.defined() &&
                  fc2.bias.defined(),
              "mlp_block_fused: fc1 must be C -> H and fc2 H -> C with biases, got ",
              fc1.weight.sizes(), " and ", fc2.weight.sizes());
  TORCH_CHECK(!keep.defined() || (keep.dim() == 1 && keep.size(0) == x.size(0)),
              "mlp_block_fused: keep must be [n] = [", x.size(0), "], got ", keep.sizes());
  return MlpFusedFunction::apply(x, norm.weight, norm.bias, fc1.weight, fc1.bias, fc2.weight,
                                 fc2.bias, autograd_support::placeholder_if_absent(keep));
}

}  // namespace premamba::ops
