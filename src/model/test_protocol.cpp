#include "premamba/test_protocol.hpp"

#include <chrono>

#include "premamba/flops.hpp"
#include "premamba/tensors.hpp"

namespace premamba {

torch::Tensor run_fragments(PreMamba& model, const torch::Tensor& coord, const torch::Tensor& p,
                            const torch::Tensor& tn, const torch::Tensor& presample,
                            const std::vector<torch::Tensor>& fragments,
                            const TestProtocolOptions& opt, OrderPermutation& perm,
                            std::vector<torch::Tensor>* fragment_logits) {
  torch::NoGradGuard no_grad;
  const torch::Tensor kept = coord.index_select(0, presample);  // [m, 3] float64
  // Grid of the second GridSample: over the kept points (its own minimum).
  const torch::Tensor grid = grid_coordinates(kept, opt.grid_size);  // [m, 3]
  const torch::Tensor kept_p = p.index_select(0, presample).to(torch::kFloat32);
  const torch::Tensor kept_tn = tn.index_select(0, presample).to(torch::kInt64);
  torch::Tensor prob_sum = torch::zeros({presample.size(0), 2}, torch::kFloat32);  // [m, 2]
  for (const torch::Tensor& f : fragments) {
    // Collect(feat_keys=(coord, strength, tn)): x, y, t_norm, p, tn as float32.
    const torch::Tensor feat = torch::cat(
        {kept.index_select(0, f).to(torch::kFloat32), kept_p.index_select(0, f).unsqueeze(1),
         kept_tn.index_select(0, f).to(torch::kFloat32).unsqueeze(1)},
        1);  // [k, 5]
    const torch::Tensor offset = torch::full({1}, f.size(0), torch::kInt64);
    const torch::Tensor logits =
        model->forward(feat, grid.index_select(0, f), kept_tn.index_select(0, f), offset, perm);
    if (fragment_logits) fragment_logits->push_back(logits);
    flops::elementwise(double(logits.numel()), 4);  // softmax and the sum
    prob_sum.index_add_(0, f, torch::softmax(logits, 1));
  }
  return prob_sum;
}

SamplePrediction predict_sample(PreMamba& model, const Sample& s, const TestProtocolOptions& opt,
                                std::mt19937_64& rng, OrderPermutation& perm,
                                int64_t* network_points, const ProtocolChoices* fixed) {
  SamplePrediction out;
  const int64_t n = int64_t(s.size());
  if (n == 0) return out;
  torch::Tensor coord = torch::empty({n, 3}, torch::kFloat64);  // [n, 3]
  double* pc = coord.data_ptr<double>();
  for (int64_t i = 0; i < n; ++i) {
    pc[3 * i] = s.x[size_t(i)];
    pc[3 * i + 1] = s.y[size_t(i)];
    pc[3 * i + 2] = s.z[size_t(i)];
  }
  torch::Tensor p = torch::empty({n}, torch::kFloat32);  // [n] the official strength, -1 / +1
  for (int64_t i = 0; i < n; ++i) p.data_ptr<float>()[i] = polarity_strength(s.p[size_t(i)]);
  const torch::Tensor tn =
      torch::from_blob(const_cast<int32_t*>(s.tn.data()), {n}, torch::kInt32).to(torch::kInt64);
  const auto t0 = std::chrono::steady_clock::now();
  const VoxelCells pre = voxel_cells(coord, opt.presample_grid);
  const torch::Tensor kept = fixed && fixed->presample.defined()
                                 ? fixed->presample.to(torch::kInt64)
                                 : grid_sample_train(pre, rng);  // [m] event rows, cell order
  TORCH_CHECK(kept.size(0) == pre.start.size(0), "predict_sample: the pre-sample keeps ",
              kept.size(0), " events for ", pre.start.size(0), " cells");
  const VoxelCells cells = voxel_cells(coord.index_select(0, kept), opt.grid_size);
  const auto fragments =
      fixed && !fixed->fragments.empty() ? fixed->fragments : grid_sample_test(cells);
  if (network_points) {
    *network_points = 0;
    for (const torch::Tensor& f : fragments) *network_points += f.size(0);
  }
  if (stage_profile().enabled)
    stage_profile().voxelize +=
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const torch::Tensor prob_sum = run_fragments(model, coord, p, tn, kept, fragments, opt, perm);
  // Every event takes the result of its pre-sample cell (the kept point of cell c is point c).
  const torch::Tensor per_event = prob_sum.index_select(0, pre.inverse);  // [n, 2]
  const torch::Tensor total = per_event.sum(1).clamp_min(1e-12);
  const torch::Tensor rain = (per_event.select(1, 1) / total).contiguous();
  const torch::Tensor pred = per_event.argmax(1).to(torch::kInt8).contiguous();
  out.rain_probability.assign(rain.data_ptr<float>(), rain.data_ptr<float>() + n);
  out.predicted.assign(pred.data_ptr<int8_t>(), pred.data_ptr<int8_t>() + n);
  out.fragments = int(fragments.size());
  out.presampled = kept.size(0);
  out.presample = kept;
  out.fragment_rows = fragments;
  out.prob_sum = prob_sum;
  return out;
}

}  // namespace premamba
