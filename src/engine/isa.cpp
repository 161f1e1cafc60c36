// Run-time choice of the engine's kernel table and of the engine itself.
#include <cstdlib>
#include <stdexcept>
#include <string>

#include "engine/kernels.hpp"
#include "premamba/engine.hpp"

namespace premamba {

namespace engine {
namespace {

bool cpu_has_avx2() {
#if defined(__x86_64__) || defined(__i386__)
  return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
#else
  return false;
#endif
}
bool cpu_has_avx512() {
#if defined(__x86_64__) || defined(__i386__)
  return cpu_has_avx2() && __builtin_cpu_supports("avx512f") &&
         __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx512bw") &&
         __builtin_cpu_supports("avx512vl");
#else
  return false;
#endif
}

struct Tables {
  const KernelTable* list[3];
  int count = 0;
  const KernelTable* chosen = nullptr;
  Tables() {
    if (cpu_has_avx512()) list[count++] = &kernels_avx512;
    if (cpu_has_avx2()) list[count++] = &kernels_avx2;
    list[count++] = &kernels_generic;
    chosen = list[0];
    // PREMAMBA_SIMD asks for a narrower table (never one the CPU lacks).
    if (const char* want = std::getenv("PREMAMBA_SIMD")) {
      for (int i = 0; i < count; ++i)
        if (std::string(want) == list[i]->name) chosen = list[i];
    }
  }
};
const Tables& tables() {
  static const Tables t;
  return t;
}

}  // namespace

const KernelTable& kernels() {
  return *tables().chosen;
}

const KernelTable* const* available_kernels(int* count) {
  *count = tables().count;
  return tables().list;
}

}  // namespace engine

namespace {
InferenceEngine initial_engine() {
  const char* e = std::getenv("PREMAMBA_ENGINE");
  if (!e || !*e) return InferenceEngine::fast;
  try {
    return parse_inference_engine(e);
  } catch (const std::invalid_argument&) {
    return InferenceEngine::fast;  // the CLI reports a bad value itself (main.cpp)
  }
}
InferenceEngine& engine_setting() {
  static InferenceEngine e = initial_engine();
  return e;
}
}  // namespace

InferenceEngine inference_engine() {
  return engine_setting();
}
void set_inference_engine(InferenceEngine e) {
  engine_setting() = e;
}

const char* to_string(InferenceEngine e) {
  return e == InferenceEngine::fast ? "fast" : "reference";
}

InferenceEngine parse_inference_engine(const std::string& name) {
  if (name == "fast") return InferenceEngine::fast;
  if (name == "reference") return InferenceEngine::reference;
  throw std::invalid_argument("unknown inference engine '" + name +
                              "' (expected 'fast' or 'reference')");
}

std::string simd_level() {
  return engine::kernels().name;
}

}  // namespace premamba
