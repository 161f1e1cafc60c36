// The training objective: cross-entropy, the frequency regularisation (paper Eq. 6 and the
// official FrequencyLoss value), Lovasz-softmax.
#include <cmath>
#include <stdexcept>
#include <vector>

#include "premamba/train.hpp"

namespace premamba {

namespace {

void check_logits(const torch::Tensor& logits, const torch::Tensor& target, const char* what) {
  TORCH_CHECK(logits.dim() == 2 && logits.is_floating_point(), what,
              ": logits must be [n, C] floating, got ", logits.sizes());
  TORCH_CHECK(target.dim() == 1 && target.size(0) == logits.size(0) &&
                  target.scalar_type() == torch::kInt64,
              what, ": target must be [n] int64 with n = ", logits.size(0), ", got ",
              target.sizes(), " ", target.scalar_type());
}

}  // namespace

FrequencyMode parse_frequency_mode(const std::string& s) {
  if (s == "paper") return FrequencyMode::Paper;
  if (s == "amplitude") return FrequencyMode::Amplitude;
  if (s == "official") return FrequencyMode::Official;
  throw std::invalid_argument("unknown frequency mode '" + s +
                              "' (expected paper, amplitude or official)");
}

std::string to_string(FrequencyMode m) {
  switch (m) {
    case FrequencyMode::Paper: return "paper";
    case FrequencyMode::Amplitude: return "amplitude";
    case FrequencyMode::Official: return "official";
  }
  return "paper";
}

CeBalance parse_ce_balance(const std::string& s) {
  if (s == "points") return CeBalance::Points;
  if (s == "sample") return CeBalance::Sample;
  throw std::invalid_argument("unknown ce_balance '" + s + "' (expected points or sample)");
}

std::string to_string(CeBalance b) {
  return b == CeBalance::Points ? "points" : "sample";
}

torch::Tensor balanced_cross_entropy_sum(const torch::Tensor& logits, const torch::Tensor& target,
                                         const torch::Tensor& offset) {
  check_logits(logits, target, "balanced_cross_entropy");
  TORCH_CHECK(logits.size(1) == 2, "balanced_cross_entropy: logits must be [n, 2], got ",
              logits.sizes());
  const torch::Tensor off = offset.to(torch::kInt64).contiguous();  // [B]
  const int64_t B = off.size(0);
  const int64_t* po = off.data_ptr<int64_t>();
  TORCH_CHECK(B > 0 && po[B - 1] == logits.size(0), "balanced_cross_entropy: offset must end at ",
              logits.size(0), " points, got ", offset);
  const torch::Tensor tgt = target.contiguous();
  const int64_t* pt = tgt.data_ptr<int64_t>();  // [n]
  // Point weights: 1 / (classes present x points of the class) within the point's sample.
  std::vector<double> w(size_t(logits.size(0)), 0.0);
  for (int64_t b = 0, begin = 0; b < B; begin = po[b], ++b) {
    TORCH_CHECK(po[b] >= begin, "balanced_cross_entropy: offset must not decrease, got ", offset);
    int64_t count[2] = {0, 0};
    for (int64_t i = begin; i < po[b]; ++i) {
      TORCH_CHECK(pt[i] >= -1 && pt[i] <= 1, "balanced_cross_entropy: target ", pt[i], " at point ",
                  i, " (expected -1, 0 or 1)");
      if (pt[i] >= 0) ++count[pt[i]];
    }
    const int present = int(count[0] > 0) + int(count[1] > 0);
    for (int64_t i = begin; i < po[b]; ++i)
      if (pt[i] >= 0) w[size_t(i)] = 1.0 / (double(present) * double(count[pt[i]]));
  }
  namespace F = torch::nn::functional;
  const torch::Tensor ce = F::cross_entropy(  // [n], 0 at ignored points
      logits, target, F::CrossEntropyFuncOptions().ignore_index(-1).reduction(torch::kNone));
  const torch::Tensor weight =
      torch::tensor(w, torch::TensorOptions().dtype(torch::kFloat64)).to(logits.scalar_type());
  return (ce * weight).sum();
}

torch::Tensor cross_entropy_ignore(const torch::Tensor& logits, const torch::Tensor& target,
                                   int64_t ignore) {
  check_logits(logits, target, "cross_entropy_loss");
  const torch::Tensor valid = target != ignore;
  if (!valid.any().item<bool>()) return logits.sum() * 0.0;
  namespace F = torch::nn::functional;
  return F::cross_entropy(logits, target, F::CrossEntropyFuncOptions().ignore_index(ignore));
}

torch::Tensor frequency_loss_sum(const torch::Tensor& logits, const torch::Tensor& target,
                                 const torch::Tensor& order, const torch::Tensor& offset,
                                 FrequencyMode mode) {
  check_logits(logits, target, "frequency_loss");
  TORCH_CHECK(logits.size(1) == 2, "frequency_loss: logits must be [n, 2], got ", logits.sizes());
  if (mode == FrequencyMode::Official) {
    // losses/misc.py:46-71 with ignore_index -1 (no masking) and fft over a length-1 axis.
    torch::NoGradGuard no_grad;
    const torch::Tensor pred = logits.argmax(1).to(torch::kFloat64);
    const torch::Tensor d = (pred - target.to(torch::kFloat64)).abs();
    const torch::Tensor r = d / (torch::clamp_min(d, 1e-6) + 1e-8);
    return (r * r).mean().to(logits.scalar_type());
  }
  TORCH_CHECK(order.dim() == 1 && order.size(0) == logits.size(0),
              "frequency_loss: order must be [n], got ", order.sizes());
  const torch::Tensor prob = torch::softmax(logits, 1).select(1, 1);  // [n] rain probability
  const torch::Tensor off = offset.to(torch::kInt64).contiguous();
  const int64_t* po = off.data_ptr<int64_t>();
  torch::Tensor total = logits.sum() * 0.0;
  for (int64_t b = 0, begin = 0; b < off.size(0); begin = po[b], ++b) {
    // The sample's points in serialized order (order is batch-major), unlabelled ones dropped.
    torch::Tensor idx = order.slice(0, begin, po[b]);
    idx = idx.index({target.index_select(0, idx) != -1});
    if (idx.size(0) == 0) continue;
    const torch::Tensor P = prob.index_select(0, idx);                             // [L]
    const torch::Tensor Y = target.index_select(0, idx).to(logits.scalar_type());  // [L]
    torch::Tensor d;
    if (mode == FrequencyMode::Paper) {
      d = torch::fft::fft(P - Y).abs();  // |F(P) - F(Y)| = |F(P - Y)|
    } else {
      d = (torch::fft::fft(P).abs() - torch::fft::fft(Y).abs()).abs();
    }
    const torch::Tensor r = d / torch::clamp_min(d.max(), 1e-6) + 1e-8;
    total = total + (r * r).mean();
  }
  return total;
}

torch::Tensor lovasz_softmax_loss(const torch::Tensor& logits, const torch::Tensor& target,
                                  int64_t ignore) {
  check_logits(logits, target, "lovasz_softmax_loss");
  const torch::Tensor valid = target != ignore;
  const torch::Tensor probs = torch::softmax(logits.index({valid}), 1);  // [m, C]
  const torch::Tensor labels = target.index({valid});                    // [m]
  torch::Tensor total = logits.sum() * 0.0;
  int64_t present = 0;
  for (int64_t c = 0; c < logits.size(1); ++c) {
    const torch::Tensor fg = (labels == c).to(probs.scalar_type());  // [m]
    if (fg.sum().item<double>() == 0) continue;                      // classes="present"
    ++present;
    const torch::Tensor errors = (fg - probs.select(1, c)).abs();
    torch::Tensor sorted, perm;
    std::tie(sorted, perm) = torch::sort(errors, c10::optional<bool>(true), 0, true);
    const torch::Tensor fg_sorted = fg.index_select(0, perm);
    // Gradient of the Lovasz extension of the Jaccard loss (lovasz_grad).
    const torch::Tensor gts = fg_sorted.sum();
    const torch::Tensor inter = gts - fg_sorted.cumsum(0);
    const torch::Tensor uni = gts + (1 - fg_sorted).cumsum(0);
    torch::Tensor jac = 1 - inter / uni;
    if (jac.size(0) > 1)
      jac = torch::cat({jac.slice(0, 0, 1), jac.slice(0, 1) - jac.slice(0, 0, -1)});
    total = total + torch::dot(sorted, jac.detach());
  }
  return present ? total / double(present) : total;
}

LossTerms training_loss(const torch::Tensor& logits, const torch::Tensor& target,
                        const torch::Tensor& order, const torch::Tensor& offset,
                        const LossOptions& opt, int64_t global_labelled, int64_t global_samples) {
  LossTerms t;
  namespace F = torch::nn::functional;
  const torch::Tensor ce =
      opt.ce_balance == CeBalance::Sample
          ? balanced_cross_entropy_sum(logits, target, offset) /
                double(std::max<int64_t>(global_samples, 1))
          : F::cross_entropy(logits, target,
                             F::CrossEntropyFuncOptions().ignore_index(-1).reduction(torch::kSum)) /
                double(std::max<int64_t>(global_labelled, 1));
  t.total = opt.ce_weight * ce;
  t.ce = ce.item<double>();
  t.frequency_official =
      frequency_loss_sum(logits, target, order, offset, FrequencyMode::Official).item<double>();
  if (opt.frequency_weight != 0) {
    if (opt.frequency == FrequencyMode::Official) {
      t.frequency = t.frequency_official;  // a constant: adds nothing to the gradient
    } else {
      const torch::Tensor f = frequency_loss_sum(logits, target, order, offset, opt.frequency) /
                              double(std::max<int64_t>(global_samples, 1));
      t.total = t.total + opt.frequency_weight * f;
      t.frequency = f.item<double>();
    }
  }
  if (opt.lovasz_weight != 0) {
    const torch::Tensor l = lovasz_softmax_loss(logits, target);
    t.total = t.total + opt.lovasz_weight * l;
    t.lovasz = l.item<double>();
  }
  return t;
}

}  // namespace premamba
