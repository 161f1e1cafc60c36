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

}  // namespace premamba
