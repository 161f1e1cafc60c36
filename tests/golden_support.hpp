// Access to ../shared/golden (PREMAMBA_GOLDEN_DIR): cases found by their *_meta.json, arrays of a
// case's npz files (parts merged) as tensors, and the tolerance the issue sets.
#pragma once

#include <torch/torch.h>

#include <algorithm>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include "io/io_internal.hpp"
#include "io/npy.hpp"
#include "io/zip.hpp"
#include "premamba/checkpoint.hpp"
#include "premamba/pre_mamba.hpp"
#include "test_support.hpp"

namespace premamba::testing {

inline std::string golden_dir() {
  if (const char* d = std::getenv("PREMAMBA_GOLDEN_DIR")) return d;
  return shared_dir() + "/golden";
}

/// Case names ("caseA_460x352", ...): every <name>_meta.json in the golden folder, sorted.
/// A missing folder or one without cases is a test failure (a golden test that loops over no
/// case would otherwise pass having checked nothing).
inline std::vector<std::string> golden_cases() {
  std::vector<std::string> out;
  namespace fs = std::filesystem;
  if (!fs::is_directory(golden_dir())) {
    ADD_FAILURE() << "the golden folder " << golden_dir() << " does not exist";
    return out;
  }
  for (const auto& e : fs::directory_iterator(golden_dir())) {
    const std::string n = e.path().filename().string();
    const std::string suffix = "_meta.json";
    if (n.size() > suffix.size() && n.compare(n.size() - suffix.size(), suffix.size(), suffix) == 0)
      out.push_back(n.substr(0, n.size() - suffix.size()));
  }
  std::sort(out.begin(), out.end());
  if (out.empty()) ADD_FAILURE() << "the golden folder " << golden_dir() << " holds no case";
  return out;
}

/// One npy image as a tensor of its own dtype (float32/64, int64/32, uint8, bool -> uint8).
inline torch::Tensor npy_to_tensor(const std::vector<uint8_t>& bytes, const std::string& name) {
  const io::NpyArray a = io::parse_npy(bytes.data(), bytes.size(), name);
  std::vector<int64_t> shape(a.shape.begin(), a.shape.end());
  const auto& t = a.fields.at(0).type;
  torch::ScalarType dt;
  if (t.kind == 'f')
    dt = t.size == 4 ? torch::kFloat32 : torch::kFloat64;
  else if (t.kind == 'i')
    dt = t.size == 8   ? torch::kInt64
         : t.size == 4 ? torch::kInt32
         : t.size == 2 ? torch::kInt16
                       : torch::kInt8;
  else if (t.kind == 'u' && t.size == 1)
    dt = torch::kUInt8;
  else if (t.kind == 'b')
    dt = torch::kUInt8;
  else if (t.kind == 'u')
    dt = torch::kInt64;  // widened below
  else
    throw std::runtime_error(name + ": unsupported dtype");
  if (t.kind == 'u' && t.size > 1) {
    auto v = a.column<int64_t>("", name, name);
    return torch::from_blob(v.data(), shape, torch::kInt64).clone();
  }
  torch::Tensor out = torch::empty(shape, torch::TensorOptions().dtype(dt));
  std::memcpy(out.data_ptr(), a.data.data(), a.data.size());
  return out;
}

/// All arrays of <case>_<part>*.npz (e.g. part "single_stage0" reads _single_stage0.npz or
/// _single_stage0_part0.npz, _part1.npz, ...). Keys are the member names without ".npy".
inline std::map<std::string, torch::Tensor> golden_arrays(const std::string& c,
                                                          const std::string& part) {
  std::map<std::string, torch::Tensor> out;
  namespace fs = std::filesystem;
  std::vector<std::string> files;
  for (const auto& e : fs::directory_iterator(golden_dir())) {
    const std::string n = e.path().filename().string();
    const std::string base = c + "_" + part;
    if (n == base + ".npz" || n.rfind(base + "_part", 0) == 0) files.push_back(e.path().string());
  }
  for (const auto& f : files) {
    auto src = open_file_source(f);
    for (const auto& z : io::zip_list(*src)) {
      std::string key = z.name.substr(0, z.name.size() - 4);
      out[key] = npy_to_tensor(io::zip_read(*src, z), f + ":" + z.name);
    }
  }
  return out;
}

/// Input rows as the official loader sees them: coord = (x, y, t_norm) with t normalised per
/// (sample, window) in float64.
inline torch::Tensor official_coord(const std::map<std::string, torch::Tensor>& in) {
  const auto x = in.at("x").to(torch::kFloat64), y = in.at("y").to(torch::kFloat64);
  const auto t = in.at("t").to(torch::kInt64), tn = in.at("tn").to(torch::kInt64);
  const auto sample =
      in.count("sample") ? in.at("sample").to(torch::kInt64) : torch::zeros_like(tn);
  const int64_t n = t.size(0);
  torch::Tensor z = torch::empty({n}, torch::kFloat64);
  const int64_t* pt = t.data_ptr<int64_t>();
  const int64_t* pw = tn.data_ptr<int64_t>();
  const int64_t* ps = sample.data_ptr<int64_t>();
  std::map<std::pair<int64_t, int64_t>, std::pair<int64_t, int64_t>> range;
  for (int64_t i = 0; i < n; ++i) {
    auto [it, fresh] = range.try_emplace({ps[i], pw[i]}, pt[i], pt[i]);
    it->second.first = std::min(it->second.first, pt[i]);
    it->second.second = std::max(it->second.second, pt[i]);
  }
  double* pz = z.data_ptr<double>();
  for (int64_t i = 0; i < n; ++i) {
    const auto [lo, hi] = range.at({ps[i], pw[i]});
    pz[i] = double(pt[i] - lo) / double(hi - lo);
  }
  return torch::stack({x, y, z}, 1);
}

/// The official synthetic checkpoint, loaded once.
inline const Checkpoint& synthetic_checkpoint() {
  static const Checkpoint ck =
      load_checkpoint(shared_dir() + "/weights/premamba_synthetic_official.pth");
  return ck;
}

/// The network with the official synthetic weights, in eval mode.
inline PreMamba official_model() {
  PreMamba m;
  load_into(*m, synthetic_checkpoint());
  m->eval();
  return m;
}

/// official_model(), built once per test process (tests that only run it share one).
inline PreMamba& shared_official_model() {
  static PreMamba m = official_model();
  return m;
}

/// |got - want| <= atol + rtol |want| everywhere (the 1e-4 + 1e-4 by default).
inline ::testing::AssertionResult all_close(const torch::Tensor& got, const torch::Tensor& want,
                                            double rtol = 1e-4, double atol = 1e-4) {
  if (got.sizes() != want.sizes())
    return ::testing::AssertionFailure() << "shape " << got.sizes() << " vs " << want.sizes();
  if (got.numel() == 0) return ::testing::AssertionSuccess();
  const auto g = got.to(torch::kFloat64), w = want.to(torch::kFloat64);
  const auto err = (g - w).abs() - (atol + rtol * w.abs());
  const double worst = err.max().item<double>();
  if (worst <= 0) return ::testing::AssertionSuccess();
  const int64_t at = err.flatten().argmax().item<int64_t>();
  return ::testing::AssertionFailure()
         << "max excess " << worst << " at flat index " << at << ": got "
         << g.flatten()[at].item<double>() << ", want " << w.flatten()[at].item<double>()
         << " (max abs diff " << (g - w).abs().max().item<double>() << ")";
}

}  // namespace premamba::testing
