// SegmentMaxFunction / SegmentMeanFunction: the segment reductions with autograd (x's gradient;
// the segment ids are integer geometry).
#include <torch/torch.h>

#include "premamba/ops/segment_reduce.hpp"

namespace premamba::ops {

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

SegmentMax segment_max_any(const torch::Tensor& x, const torch::Tensor& segment, int64_t m) {
  return x.scalar_type() == torch::kFloat64 ? segment_max_ref(x, segment, m)
                                            : segment_max_cpu(x, segment, m);
}

torch::Tensor segment_mean_any(const torch::Tensor& x, const torch::Tensor& segment, int64_t m) {
  return x.scalar_type() == torch::kFloat64 ? segment_mean_ref(x, segment, m)
                                            : segment_mean_cpu(x, segment, m);
}

bool needs_graph(const torch::Tensor& x) {
  return torch::GradMode::is_enabled() && x.requires_grad();
}

class SegmentMaxFunction : public torch::autograd::Function<SegmentMaxFunction> {
 public:
  static torch::Tensor forward(AutogradContext* ctx, const torch::Tensor& x,
                               const torch::Tensor& segment, int64_t m) {
    SegmentMax r = segment_max_any(x, segment, m);
    ctx->save_for_backward({r.argmax});
    ctx->saved_data["n"] = x.size(0);
    return r.values;
  }
  static variable_list backward(AutogradContext* ctx, variable_list grad_outputs) {
    const torch::Tensor argmax = ctx->get_saved_variables()[0];
    const int64_t n = ctx->saved_data["n"].toInt();
    torch::Tensor g = grad_outputs[0];
    if (!g.defined()) return {torch::Tensor(), torch::Tensor(), torch::Tensor()};
    return {segment_max_backward(g, argmax, n), torch::Tensor(), torch::Tensor()};
  }
};

class SegmentMeanFunction : public torch::autograd::Function<SegmentMeanFunction> {
 public:
  static torch::Tensor forward(AutogradContext* ctx, const torch::Tensor& x,
                               const torch::Tensor& segment, int64_t m) {
    ctx->save_for_backward({segment});
    ctx->saved_data["m"] = m;
    return segment_mean_any(x, segment, m);
  }
  static variable_list backward(AutogradContext* ctx, variable_list grad_outputs) {
    const torch::Tensor segment = ctx->get_saved_variables()[0];
    const int64_t m = ctx->saved_data["m"].toInt();
    const torch::Tensor g = grad_outputs[0];  // [m, C]
    if (!g.defined()) return {torch::Tensor(), torch::Tensor(), torch::Tensor()};
    // grad_x[i] = g[seg[i]] / count[seg[i]]: small composite, differentiable itself.
    const torch::Tensor count = torch::bincount(segment, {}, m).to(g.scalar_type());  // [m]
    const torch::Tensor scaled = g / count.clamp_min(1).unsqueeze(1);
    return {scaled.index_select(0, segment), torch::Tensor(), torch::Tensor()};
  }
};

}  // namespace

torch::Tensor segment_max_autograd(const torch::Tensor& x, const torch::Tensor& segment,
                                   int64_t m) {
  if (!needs_graph(x)) return segment_max_any(x, segment, m).values;
  return SegmentMaxFunction::apply(x, segment, m);
}

torch::Tensor segment_mean_autograd(const torch::Tensor& x, const torch::Tensor& segment,
                                    int64_t m) {
  if (!needs_graph(x)) return segment_mean_any(x, segment, m);
  return SegmentMeanFunction::apply(x, segment, m);
}

}  // namespace premamba::ops
