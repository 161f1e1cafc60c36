// The official optimiser parameter groups and DropPath rates of PRE-Mamba.
#include "premamba/train.hpp"

namespace premamba {

ParamGroups official_param_groups(torch::nn::Module& model) {
  // utils/optimizer.py build_optimizer with param_dicts=[dict(keyword="block", ...)].
  ParamGroups g;
  for (const auto& item : model.named_parameters(true)) {
    const int k = item.key().find("block") != std::string::npos ? 1 : 0;
    g.names[k].push_back(item.key());
    g.params[k].push_back(item.value());
  }
  return g;
}

void set_drop_path(PreMamba& model, double rate) {
  // init_backbone: enc rates linspace(0, rate, sum(enc_depths) = 6); dec rates
  // linspace(0, rate, sum(dec_depths) = 2), reversed within the stage.
  const auto linspace = [](double hi, int n) {
    std::vector<double> v(static_cast<size_t>(n));
    for (int i = 0; i < n; ++i) v[size_t(i)] = n > 1 ? hi * i / (n - 1) : 0.0;
    return v;
  };
  const std::vector<double> enc = linspace(rate, 6), dec = linspace(rate, 2);
  size_t i = 0;
  for (auto& b : model->enc0) b->drop_path = enc[i++];
  for (auto& b : model->enc1) b->drop_path = enc[i++];
  for (size_t j = 0; j < model->dec0.size(); ++j)
    model->dec0[j]->drop_path = dec[dec.size() - 1 - j];
}

}  // namespace premamba
