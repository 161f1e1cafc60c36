// SubmConvFunction: the submanifold conv as a torch::autograd::Function. The kernel map travels
// in ctx->saved_data as a capsule holding a shared_ptr, so it lives as long as the graph does.
#include <torch/torch.h>

#include "ops/autograd_support.hpp"
#include "premamba/ops/submanifold_conv.hpp"

namespace premamba::ops {

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

struct KernelMapHolder : torch::CustomClassHolder {
  explicit KernelMapHolder(std::shared_ptr<const KernelMap> k) : kmap(std::move(k)) {}
  std::shared_ptr<const KernelMap> kmap;
};

// No bias travels as a placeholder (ops/autograd_support.hpp).
using autograd_support::placeholder_if_absent;
using autograd_support::unless_placeholder;

class SubmConvFunction : public torch::autograd::Function<SubmConvFunction> {
 public:
  static torch::Tensor forward(AutogradContext* ctx, const torch::Tensor& features,
                               const torch::Tensor& weight, const torch::Tensor& bias,
                               std::shared_ptr<const KernelMap> kmap) {
    const torch::Tensor b = unless_placeholder(bias);
    torch::Tensor out = submanifold_conv3d(features, *kmap, weight, b);
    ctx->save_for_backward({features, weight, bias});
    ctx->saved_data["kmap"] =
        c10::IValue::make_capsule(c10::make_intrusive<KernelMapHolder>(std::move(kmap)));
    return out;
  }

  static variable_list backward(AutogradContext* ctx, variable_list grad_outputs) {
    const variable_list s = ctx->get_saved_variables();
    const c10::intrusive_ptr<torch::CustomClassHolder> cap = ctx->saved_data["kmap"].toCapsule();
    const auto* holder = static_cast<const KernelMapHolder*>(cap.get());
    const torch::Tensor b = unless_placeholder(s[2]);
    torch::Tensor g = grad_outputs[0];
    if (!g.defined()) g = torch::zeros({s[0].size(0), s[1].size(0)}, s[0].options());
    const SubmConvGrads r = s[0].scalar_type() == torch::kFloat64
                                ? submanifold_conv3d_bwd_ref(s[0], *holder->kmap, s[1], b, g)
                                : submanifold_conv3d_bwd_cpu(s[0], *holder->kmap, s[1], b, g);
    return {r.grad_input, r.grad_weight, r.grad_bias, torch::Tensor()};
  }
};

}  // namespace

torch::Tensor submanifold_conv3d_autograd(const torch::Tensor& features,
                                          std::shared_ptr<const KernelMap> kmap,
                                          const torch::Tensor& weight, const torch::Tensor& bias) {
  TORCH_CHECK(kmap != nullptr, "submanifold_conv3d_autograd: the kernel map is null");
  const bool needs_graph =
      torch::GradMode::is_enabled() && (features.requires_grad() || weight.requires_grad() ||
                                        (bias.defined() && bias.requires_grad()));
  if (!needs_graph) return submanifold_conv3d(features, *kmap, weight, bias);
  check_submanifold_conv3d_args(features, *kmap, weight, bias);  // before the graph is built
  return SubmConvFunction::apply(features, weight, placeholder_if_absent(bias), std::move(kmap));
}

}  // namespace premamba::ops
