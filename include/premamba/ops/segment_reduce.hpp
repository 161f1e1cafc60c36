// Segment reductions over the rows of x [n, C] by a segment id per row (int64, in [0, m)): the
// pooling of SerializedPooling (torch_scatter.segment_csr 'max' in the official code) and the
// mean of the pooled coordinates.
//
//   segment_max:  out[s, c] = max over rows i with segment[i] == s of x[i, c]  (-inf if empty)
//                 argmax[s, c] = the row attaining it: the first (lowest) row among ties, as
//                 scatter-max keeps the first maximum it meets; -1 for an empty segment.
//                 Backward: the gradient of out[s, c] goes to x[argmax[s, c], c] only (at a tie
//                 the max is not differentiable; this is the subgradient scatter-max uses).
//   segment_mean: out[s] = sum of its rows / count (0 for an empty segment);
//                 backward: grad_x[i] = grad_out[segment[i]] / count[segment[i]].
//
// As every op: `_ref` plain loops (double accumulation, float32 or float64), `_cpu` fast float32
// (a counting sort of the rows by segment, then parallel over segments, each segment's rows in
// ascending order: thread-count independent), `_autograd` the torch::autograd::Function (float64
// through the ref, for the gradient checks).
#pragma once

#include <torch/torch.h>

namespace premamba::ops {

/// Throws c10::Error unless x is [n, C] float32/float64 on the CPU, segment [n] int64 on the CPU
/// with every value in [0, m), m >= 0.
void check_segment_args(const char* op, const torch::Tensor& x, const torch::Tensor& segment,
                        int64_t m);

struct SegmentMax {
  torch::Tensor values;  // [m, C] x's dtype
  torch::Tensor argmax;  // [m, C] int64 row of x, -1 for an empty segment
};

SegmentMax segment_max_ref(const torch::Tensor& x,        // [n, C]
                           const torch::Tensor& segment,  // [n] int64
                           int64_t m);
SegmentMax segment_max_cpu(const torch::Tensor& x,        // [n, C] float32
                           const torch::Tensor& segment,  // [n] int64
                           int64_t m);
/// grad_x [n, C]: grad_out [m, C] routed to the argmax rows, zero elsewhere (rows run in
/// parallel over segments: every (row, c) receives from one (segment, c) at most).
torch::Tensor segment_max_backward(const torch::Tensor& grad_out,  // [m, C]
                                   const torch::Tensor& argmax,    // [m, C] int64
                                   int64_t n);
/// segment_max values with autograd (x's gradient). Without grad mode or when x does not
/// require grad, exactly segment_max_cpu (float32) / segment_max_ref (float64), no graph.
torch::Tensor segment_max_autograd(const torch::Tensor& x, const torch::Tensor& segment, int64_t m);

torch::Tensor segment_mean_ref(const torch::Tensor& x,        // [n, C]
                               const torch::Tensor& segment,  // [n] int64
                               int64_t m);                    // -> [m, C]
torch::Tensor segment_mean_cpu(const torch::Tensor& x,        // [n, C] float32
                               const torch::Tensor& segment,  // [n] int64
                               int64_t m);                    // -> [m, C]
/// segment_mean with autograd (x's gradient); float64 through the ref.
torch::Tensor segment_mean_autograd(const torch::Tensor& x, const torch::Tensor& segment,
                                    int64_t m);

}  // namespace premamba::ops
