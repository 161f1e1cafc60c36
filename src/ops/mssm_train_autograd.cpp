// MssmFusedFunction: the fused MS3M (premamba/ops/mssm_train.hpp) as one autograd node. The
// layout and the saved activations travel in ctx->saved_data as a capsule, so they live as long
// as the graph does.
#include <torch/torch.h>

#include "ops/autograd_support.hpp"
#include "ops/mssm_train_internal.hpp"
#include "premamba/ops/mssm_train.hpp"

namespace premamba::ops {

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

struct FusedState : torch::CustomClassHolder {
  std::shared_ptr<const MssmSequences> seq;
  mssm_train::Weights w;
  mssm_train::Saved saved;
};

class MssmFusedFunction : public torch::autograd::Function<MssmFusedFunction> {
 public:
  static torch::Tensor forward(AutogradContext* ctx, const torch::Tensor& a, at::TensorList params,
                               std::shared_ptr<const MssmSequences> seq) {
    auto st = c10::make_intrusive<FusedState>();
    st->seq = std::move(seq);
    st->w = mssm_train::prepare_weights(std::vector<torch::Tensor>(params.begin(), params.end()),
                                        a.scalar_type());
    torch::Tensor out = mssm_train::forward(st->w, *st->seq, a, st->saved);
    ctx->saved_data["state"] = c10::IValue::make_capsule(std::move(st));
    ctx->saved_data["dtypes"] = autograd_support::scalar_types(params);
    return out;
  }

  static variable_list backward(AutogradContext* ctx, variable_list grad_outputs) {
    const c10::intrusive_ptr<torch::CustomClassHolder> cap = ctx->saved_data["state"].toCapsule();
    const auto* st = static_cast<const FusedState*>(cap.get());
    const std::vector<int64_t> dtypes = ctx->saved_data["dtypes"].toIntVector();
    torch::Tensor g = grad_outputs[0];
    if (!g.defined()) g = torch::zeros({st->seq->n, st->w.C}, st->w.ln_w.options());
    std::vector<torch::Tensor> gr = mssm_train::backward(st->w, *st->seq, st->saved, g);
    autograd_support::cast_to(gr, dtypes, 1);
    gr.emplace_back();  // the layout
    return gr;
  }
};

}  // namespace

std::vector<torch::Tensor> mssm_fused_parameters(const MultiScaleStateSpaceModelImpl& m) {
  return {m.norm->weight,
          m.norm->bias,
          m.in_proj->weight,
          m.in_proj_single->weight,
          m.conv1d->weight,
          m.conv1d->bias,
          m.conv1d_single->weight,
          m.conv1d_single->bias,
          m.conv1d_single_adapt_up->weight,
          m.conv1d_single_adapt_up->bias,
          m.conv1d_single_adapt_down->weight,
          m.conv1d_single_adapt_down->bias,
          m.x_proj->weight,
          m.dt_proj->weight,
          m.dt_proj->bias,
          m.A_log,
          m.D,
          m.out_proj->weight};
}

torch::Tensor mssm_block_fused(MultiScaleStateSpaceModelImpl& m, const torch::Tensor& a,
                               std::shared_ptr<const MssmSequences> seq) {
  TORCH_CHECK(seq != nullptr, "mssm_block_fused: the layout is null");
  TORCH_CHECK(m.d_conv == mssm_train::kTaps, "mssm_block_fused: d_conv must be ", mssm_train::kTaps,
              ", got ", m.d_conv);
  const std::vector<torch::Tensor> params = mssm_fused_parameters(m);
  return MssmFusedFunction::apply(a, at::TensorList(params), std::move(seq));
}

torch::Tensor mssm_fused_forward_backward(const MultiScaleStateSpaceModelImpl& m,
                                          const torch::Tensor& a, const MssmSequences& seq,
                                          const torch::Tensor& dout,
                                          std::vector<torch::Tensor>* grads) {
  torch::NoGradGuard no_grad;
  const mssm_train::Weights w =
      mssm_train::prepare_weights(mssm_fused_parameters(m), a.scalar_type());
  mssm_train::Saved saved;
  torch::Tensor out = mssm_train::forward(w, seq, a, saved);
  if (grads) *grads = mssm_train::backward(w, seq, saved, dout);
  return out;
}

}  // namespace premamba::ops
