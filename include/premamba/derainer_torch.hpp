// The Derainer's LibTorch side: a checkpoint as LibTorch modules (the reference engine,
// training, the tools that inspect a model), and the predictor that runs them.
#pragma once

#include <memory>
#include <optional>
#include <string>

#include "premamba/derainer.hpp"
#include "premamba/pre_mamba.hpp"

namespace premamba {

/// A checkpoint (.pth: ours or the official layout) as an eval-mode model; "" = the default
/// model. Throws what load_checkpoint / load_into throw (FormatError / IoError naming the file).
PreMamba load_model(const std::string& path = "");

/// A model and the rain threshold it was calibrated for (none: not calibrated), with its rule.
struct CalibratedModel {
  PreMamba model;
  std::optional<double> threshold;
  ThresholdRule threshold_rule = ThresholdRule::Fixed;
};
CalibratedModel load_calibrated_model(const std::string& path = "");

/// The LibTorch modules as a Derainer's predictor (in eval mode, without autograd; the engine
/// the modules take is inference_engine()'s).
std::shared_ptr<SamplePredictor> module_predictor(PreMamba model);

}  // namespace premamba
