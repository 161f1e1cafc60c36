// PRE-Mamba's network without LibTorch (issue 34): the U-Net of PRE_Mamba.py for a batch of
// one, run entirely on the fast engine's kernels (src/engine) and the plain-array geometry
// (geometry.hpp): serialization -> STDF -> enc0 (2 blocks) -> serialized pooling -> enc1
// (4 blocks) -> unpooling -> dec0 (2 blocks) -> head. The LibTorch modules (pre_mamba.hpp) stay
// the reference it is tested against and the training path.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "premamba/geometry.hpp"
#include "premamba/threshold.hpp"
#include "premamba/windows.hpp"

namespace premamba {

/// The official test protocol's grids (pointcept/engines/test.py, datasets/defaults.py).
struct TestProtocolOptions {
  double grid_size = 0.1;        // the config's gride_size (time bins of the normalised window)
  double presample_grid = 0.05;  // the first GridSample of the test pipeline (half the grid)
};

namespace engine {
class WeightSource;
struct KernelTable;
}  // namespace engine

namespace runtime {

/// One network sample (B = 1), point rows.
struct NetworkInput {
  int64_t n = 0;
  const float* feat = nullptr;    // [n, 5] x, y, t_norm, strength (-1 / +1), tn
  const int64_t* grid = nullptr;  // [n, 3] grid coordinates (GridSample's), >= 0, unique rows
  const int64_t* tn = nullptr;    // [n] window of each point in [0, windows)
};

class Network {
 public:
  /// The weights by their state-dict names without "module." ("backbone.embedding.stem.0.weight",
  /// ..., "seg_head.0.bias"); `windows` is the MS3M's gather_num (5 for the official models).
  /// Throws std::invalid_argument naming a missing or mis-shaped weight.
  explicit Network(const engine::WeightSource& weights, int windows = 5);
  /// As above for the given kernel table (tests compare instruction sets).
  Network(const engine::WeightSource& weights, const engine::KernelTable& kt, int windows = 5);
  ~Network();
  Network(Network&&) noexcept;
  Network& operator=(Network&&) noexcept;

  /// The head's logits [in.n, 2] of every point (rain = column 1). `perm` gives stage 1's
  /// permutation of the four serialization orders (one draw per call). Throws
  /// std::invalid_argument for an input the geometry refuses (duplicate sites, tn out of range).
  std::vector<float> forward(const NetworkInput& in, OrderPermutation& perm) const;

  int windows() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// A checkpoint's network and the threshold it was calibrated for, read without LibTorch
/// (model_file.hpp: ours or the official layout).
struct LoadedNetwork {
  std::string path;
  std::unique_ptr<Network> network;
  std::optional<double> threshold;  // none: not calibrated
  ThresholdRule threshold_rule = ThresholdRule::Fixed;
  int64_t parameters = 0;  // learned parameters (BatchNorm statistics not counted)
};
/// Throws FormatError / IoError naming the file, std::invalid_argument naming a weight that is
/// missing or of the wrong shape.
LoadedNetwork load_network(const std::string& path);

/// What the test protocol gives one sample's events.
struct SampleProbabilities {
  std::vector<float> rain_probability;  // [n] summed softmax of class 1, normalised per point
  std::vector<int8_t> predicted;        // [n] argmax of the summed softmax (1 = rain)
  int fragments = 0;                    // network passes
  int64_t presampled = 0;               // events kept by the pre-sample (one per cell)
  int64_t network_points = 0;           // points of all passes
};

/// The official test-time protocol around the network (test_protocol.hpp describes it; this is
/// its LibTorch-free twin, drawing the same random numbers in the same order from `rng` and
/// `perm`): pre-sample one event per half-grid cell, voxelize the kept events in test mode
/// into fragments, run every fragment, sum the softmax, give every event its cell's result.
SampleProbabilities predict_sample(const Network& net, const Sample& s,
                                   const TestProtocolOptions& opt, std::mt19937_64& rng,
                                   OrderPermutation& perm);

}  // namespace runtime
}  // namespace premamba
