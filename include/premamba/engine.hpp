// The fast inference engine (see ../shared/DESIGN.md "The inference engine"): fused, point-major
// kernels for the Block (SubMConv3d, cpe Linear + LayerNorm, MS3M, MLP) that skip the padding
// no real output can see. The LibTorch modules stay the readable reference and the training
// path; the engine runs only for inference (eval mode, no autograd, float32) and is checked
// against the modules (tests/engine) and the golden data.
//
// Which path runs: `inference_engine()`, by default `fast`; `reference` runs the modules
// everywhere (PREMAMBA_ENGINE=reference in the environment, `premamba --engine reference`, or
// set_inference_engine). The kernels are compiled for several instruction sets and the widest
// one the CPU reports is chosen at run time (`simd_level()`; PREMAMBA_SIMD=generic|avx2|avx512
// asks for a narrower one).
#pragma once

#include <torch/torch.h>

#include <string>

namespace premamba {

enum class InferenceEngine { reference, fast };

/// The engine forward passes use when they may (eval mode, grad mode off, float32).
InferenceEngine inference_engine();
void set_inference_engine(InferenceEngine e);
/// "reference" / "fast"; parse_inference_engine throws std::invalid_argument naming the value.
const char* to_string(InferenceEngine e);
InferenceEngine parse_inference_engine(const std::string& name);

/// The instruction set the engine's kernels run with ("avx512", "avx2" or "generic").
std::string simd_level();

/// True when a module in this state may take the fast path for input x: the fast engine is
/// selected, the module is in eval mode, autograd is off and x is a float32 CPU tensor.
bool fast_path_applies(const torch::nn::Module& m, const torch::Tensor& x);

/// True when the Block's parts that have a fused training pass (ops/mssm_train.hpp,
/// ops/mlp_train.hpp) take it for input x: the fast engine is selected, autograd records, and x
/// is a float32 or float64 CPU tensor (float64: the gradient checks).
bool fused_training_applies(const torch::Tensor& x);

}  // namespace premamba
