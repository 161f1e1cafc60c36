// The official test-time protocol (pointcept/engines/test.py SemSegTester, datasets/defaults.py
// prepare_test_data) around the network: pre-voxelize at half the grid keeping one random event
// per cell, voxelize in test mode into fragments that together cover every kept point, run
// every fragment, sum the softmax, and map back so that every event gets a rain probability.
#pragma once

#include <random>
#include <vector>

#include "premamba/network.hpp"  // TestProtocolOptions
#include "premamba/pre_mamba.hpp"
#include "premamba/windows.hpp"

namespace premamba {

/// Per-event outputs of one sample.
struct SamplePrediction {
  std::vector<float> rain_probability;  // [n] summed softmax of class 1, normalised per point
  std::vector<int8_t> predicted;        // [n] argmax of the summed softmax (1 = rain)
  int fragments = 0;
  int64_t presampled = 0;
  torch::Tensor presample;                   // [m] event rows kept by the pre-sample
  std::vector<torch::Tensor> fragment_rows;  // per fragment: its kept points (indices < m)
  torch::Tensor prob_sum;                    // [m, 2] summed softmax per kept point
};

/// The protocol's random and tie-breaking choices, given instead of drawn: the golden tests
/// feed the official ones (numpy's RNG and its argsort tie order are not portable).
struct ProtocolChoices {
  torch::Tensor presample;               // [m] event rows kept (undefined: drawn with rng)
  std::vector<torch::Tensor> fragments;  // kept-point indices per fragment (empty: computed)
};

/// Runs the protocol on a sample (x, y, z, p, tn of every event). `rng` draws the pre-sample
/// pick; `perm` the stage-1 order permutation of each fragment.
/// `network_points`, when given, gets the number of points the network saw (all fragments).
/// `fixed`, when given, replaces the pre-sample draw and / or the fragments.
SamplePrediction predict_sample(PreMamba& model, const Sample& s, const TestProtocolOptions& opt,
                                std::mt19937_64& rng, OrderPermutation& perm,
                                int64_t* network_points = nullptr,
                                const ProtocolChoices* fixed = nullptr);

/// The protocol's inner part for given pre-sampled points and fragments (golden tests feed the
/// official random choices): coord [n, 3] float64 (x, y, t_norm), p [n] the strength (-1 / +1,
/// polarity_strength), tn [n] of the events;
/// presample [m] event rows kept; fragments: indices into the kept points. Returns the summed
/// softmax [m, 2].
torch::Tensor run_fragments(PreMamba& model, const torch::Tensor& coord, const torch::Tensor& p,
                            const torch::Tensor& tn, const torch::Tensor& presample,
                            const std::vector<torch::Tensor>& fragments,
                            const TestProtocolOptions& opt, OrderPermutation& perm,
                            std::vector<torch::Tensor>* fragment_logits = nullptr);

}  // namespace premamba
