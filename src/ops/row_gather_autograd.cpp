// GatherRowsFunction / ScatterRowsFunction: each one's backward is the other (injective index).
#include <torch/torch.h>

#include "premamba/ops/row_gather.hpp"

namespace premamba::ops {

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

bool needs_graph(const torch::Tensor& x) {
  return torch::GradMode::is_enabled() && x.requires_grad();
}

class GatherRowsFunction : public torch::autograd::Function<GatherRowsFunction> {
 public:
  static torch::Tensor forward(AutogradContext* ctx, const torch::Tensor& x,
                               const torch::Tensor& index) {
    ctx->save_for_backward({index});
    ctx->saved_data["n"] = x.size(0);
    return gather_rows_cpu(x, index);
  }
  static variable_list backward(AutogradContext* ctx, variable_list grad_outputs) {
    const torch::Tensor& g = grad_outputs[0];
    if (!g.defined()) return {torch::Tensor(), torch::Tensor()};
    return {scatter_rows_cpu(g, ctx->get_saved_variables()[0], ctx->saved_data["n"].toInt()),
            torch::Tensor()};
  }
};

class ScatterRowsFunction : public torch::autograd::Function<ScatterRowsFunction> {
 public:
  static torch::Tensor forward(AutogradContext* ctx, const torch::Tensor& x,
                               const torch::Tensor& index, int64_t rows) {
    ctx->save_for_backward({index});
    return scatter_rows_cpu(x, index, rows);
  }
  static variable_list backward(AutogradContext* ctx, variable_list grad_outputs) {
    const torch::Tensor& g = grad_outputs[0];
    if (!g.defined()) return {torch::Tensor(), torch::Tensor(), torch::Tensor()};
    return {gather_rows_cpu(g, ctx->get_saved_variables()[0]), torch::Tensor(), torch::Tensor()};
  }
};

}  // namespace

torch::Tensor gather_rows(const torch::Tensor& x, const torch::Tensor& index) {
  check_row_index("gather_rows", x, index, x.defined() ? x.size(0) : 0);
  if (!needs_graph(x)) return gather_rows_cpu(x, index);
  return GatherRowsFunction::apply(x, index);
}

torch::Tensor scatter_rows(const torch::Tensor& x, const torch::Tensor& index, int64_t rows) {
  check_row_index("scatter_rows", x, index, rows);
  TORCH_CHECK(index.size(0) == x.size(0), "scatter_rows: index ", index.sizes(),
              " must have one entry per row of x ", x.sizes());
  if (!needs_graph(x)) return scatter_rows_cpu(x, index, rows);
  return ScatterRowsFunction::apply(x, index, rows);
}

}  // namespace premamba::ops
