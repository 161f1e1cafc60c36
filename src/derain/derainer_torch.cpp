// The Derainer on LibTorch modules (derainer_torch.hpp).
#include "premamba/derainer_torch.hpp"

#include <torch/torch.h>

#include "premamba/checkpoint.hpp"
#include "premamba/test_protocol.hpp"

namespace premamba {

CalibratedModel load_calibrated_model(const std::string& path) {
  const Checkpoint ck = load_checkpoint(path.empty() ? default_model_path() : path);
  CalibratedModel m;
  load_into(*m.model, ck);
  m.model->eval();
  m.threshold = ck.threshold;
  m.threshold_rule = ck.threshold_rule;
  return m;
}

PreMamba load_model(const std::string& path) {
  return load_calibrated_model(path).model;
}

namespace {
class ModulePredictor final : public SamplePredictor {
 public:
  explicit ModulePredictor(PreMamba m) : model_(std::move(m)) { model_->eval(); }
  runtime::SampleProbabilities predict(const Sample& s, std::mt19937_64& rng,
                                       OrderPermutation& perm) override {
    torch::NoGradGuard no_grad;
    int64_t points = 0;
    SamplePrediction p = predict_sample(model_, s, TestProtocolOptions{}, rng, perm, &points);
    runtime::SampleProbabilities out;
    out.rain_probability = std::move(p.rain_probability);
    out.predicted = std::move(p.predicted);
    out.fragments = p.fragments;
    out.presampled = p.presampled;
    out.network_points = points;
    return out;
  }
  int64_t parameter_count() const override {
    int64_t n = 0;
    for (const auto& p : model_->parameters()) n += p.numel();
    return n;
  }

 private:
  PreMamba model_;
};
}  // namespace

std::shared_ptr<SamplePredictor> module_predictor(PreMamba model) {
  return std::make_shared<ModulePredictor>(std::move(model));
}

Derainer::Derainer(PreMamba model, const DerainerOptions& opt)
    : Derainer(module_predictor(std::move(model)), std::nullopt, ThresholdRule::Fixed, opt) {}

Derainer::Derainer(const CalibratedModel& model, const DerainerOptions& opt)
    : Derainer(module_predictor(model.model), model.threshold, model.threshold_rule, opt) {}

}  // namespace premamba
