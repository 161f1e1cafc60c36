// SelectiveScanFunction: the selective scan as a torch::autograd::Function. Forward runs the
// validated float32 `selective_scan` (or the double definition for float64 inputs); backward
// runs selective_scan_bwd_cpu (float32) or selective_scan_bwd_ref (float64).
#include <torch/torch.h>

#include "ops/autograd_support.hpp"
#include "premamba/ops/selective_scan.hpp"

namespace premamba::ops {

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

// float32: the validated `selective_scan`; float64 (the gradient checks): the definition, on
// arguments validated by the same selective_scan_params.
torch::Tensor forward_any(const torch::Tensor& u, const torch::Tensor& delta,
                          const torch::Tensor& A, const torch::Tensor& B, const torch::Tensor& C,
                          const torch::Tensor& D_skip, const torch::Tensor& z,
                          const torch::Tensor& delta_bias, bool delta_softplus) {
  if (!(u.defined() && u.scalar_type() == torch::kFloat64))
    return selective_scan(u, delta, A, B, C, D_skip, z, delta_bias, delta_softplus);
  return selective_scan_ref(selective_scan_params(u, delta, A, B, C, D_skip, z, delta_bias,
                                                  delta_softplus, torch::kFloat64,
                                                  "selective_scan_autograd"));
}

using autograd_support::placeholder_if_absent;
using autograd_support::unless_placeholder;

class SelectiveScanFunction : public torch::autograd::Function<SelectiveScanFunction> {
 public:
  static torch::Tensor forward(AutogradContext* ctx, const torch::Tensor& u,
                               const torch::Tensor& delta, const torch::Tensor& A,
                               const torch::Tensor& B, const torch::Tensor& C,
                               const torch::Tensor& D_skip, const torch::Tensor& z,
                               const torch::Tensor& delta_bias, bool delta_softplus) {
    // Absent optional inputs arrive as empty placeholders (see selective_scan_autograd).
    torch::Tensor out =
        forward_any(u, delta, A, B, C, unless_placeholder(D_skip), unless_placeholder(z),
                    unless_placeholder(delta_bias), delta_softplus);
    ctx->save_for_backward({u, delta, A, B, C, D_skip, z, delta_bias});
    ctx->saved_data["delta_softplus"] = delta_softplus;
    return out;
  }

  static variable_list backward(AutogradContext* ctx, variable_list grad_outputs) {
    const variable_list s = ctx->get_saved_variables();
    const bool delta_softplus = ctx->saved_data["delta_softplus"].toBool();
    torch::Tensor dout = grad_outputs[0];
    if (!dout.defined()) dout = torch::zeros_like(s[0]);
    const auto opt = unless_placeholder;
    // The saved inputs passed the forward's validation: rebuild the params without repeating it.
    const SelectiveScanParams p{
        s[0],      s[1],           s[2],         s[3],         s[4],         opt(s[5]),   opt(s[6]),
        opt(s[7]), delta_softplus, s[0].size(0), s[0].size(1), s[0].size(2), s[2].size(1)};
    const SelectiveScanGrads g = s[0].scalar_type() == torch::kFloat32
                                     ? selective_scan_bwd_cpu(p, dout)
                                     : selective_scan_bwd_ref(p, dout);
    return {g.du, g.ddelta, g.dA, g.dB, g.dC, g.dD, g.dz, g.ddelta_bias, torch::Tensor()};
  }
};

}  // namespace

torch::Tensor selective_scan_autograd(const torch::Tensor& u, const torch::Tensor& delta,
                                      const torch::Tensor& A, const torch::Tensor& B,
                                      const torch::Tensor& C, const torch::Tensor& D_skip,
                                      const torch::Tensor& z, const torch::Tensor& delta_bias,
                                      bool delta_softplus) {
  return SelectiveScanFunction::apply(u, delta, A, B, C, placeholder_if_absent(D_skip),
                                      placeholder_if_absent(z), placeholder_if_absent(delta_bias),
                                      delta_softplus);
}

}  // namespace premamba::ops
