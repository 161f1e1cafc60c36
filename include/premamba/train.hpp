// Training PRE-Mamba (`premamba train`): the objective, the official training augmentations,
// the OneCycle schedule, the configuration and the trainer loop. Defaults are the official
// synthetic config (configs/event_rain/PRE_Mamba.py + configs/_base_/default_runtime.py).
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "premamba/evaluation.hpp"
#include "premamba/pre_mamba.hpp"
#include "premamba/windows.hpp"

namespace premamba {

// ---------------------------------------------------------------------------------------------
// Objective

/// pointcept CrossEntropyLoss(ignore_index): mean over the points whose target is not `ignore`.
/// logits [n, C] floating, target [n] int64. 0 (with a graph) when no point is labelled.
torch::Tensor cross_entropy_ignore(const torch::Tensor& logits, const torch::Tensor& target,
                                   int64_t ignore = -1);

/// How the frequency regularisation is computed (docs/architecture.md, "Objective").
enum class FrequencyMode {
  /// Paper Eq. 6 on the rain probability P against the labels Y of each sample, the points in
  /// serialization order 0 (z-order) with ignored points left out:
  ///   d_i = |F(P)_i - F(Y)_i| (full 1D FFT, i < L), loss = mean_i (d_i / max(max_j d_j, eps) +
  ///   eps')^2, eps = 1e-6, eps' = 1e-8; averaged over the samples. Differentiable.
  Paper,
  /// As Paper with d_i = ||F(P)_i| - |F(Y)_i|| (amplitudes only).
  Amplitude,
  /// The value of the official FrequencyLoss (losses/misc.py:39-71): argmax labels under
  /// no_grad, an FFT over a length-1 axis (the identity) and an elementwise max, so it is
  /// mean((d / (max(d, 1e-6) + 1e-8))^2) with d = |argmax - target| over ALL points (its
  /// ignore_index -1 masks nothing): the error rate. No gradient.
  Official,
};
FrequencyMode parse_frequency_mode(const std::string& s);  // "paper", "amplitude", "official"
std::string to_string(FrequencyMode m);

/// The frequency term. logits [n, 2], target [n] int64 (-1 ignored), order [n] int64: the points
/// in serialization order (batch-major, as Serialization::order[0]); offset [B] cumulative point
/// counts of the batch. For Paper/Amplitude the per-sample losses are summed (divide by the
/// number of samples for the mean; the trainer divides by the global batch size).
torch::Tensor frequency_loss_sum(const torch::Tensor& logits, const torch::Tensor& target,
                                 const torch::Tensor& order, const torch::Tensor& offset,
                                 FrequencyMode mode);

/// Lovasz-softmax (Berman et al. 2018; pointcept losses/lovasz.py, mode "multiclass", classes
/// "present", per_image False) over the labelled points. logits [n, C] -> scalar.
torch::Tensor lovasz_softmax_loss(const torch::Tensor& logits, const torch::Tensor& target,
                                  int64_t ignore = -1);

/// How the cross-entropy weighs the labelled points of a batch.
enum class CeBalance {
  /// The official loss: the mean over the labelled points of the batch (pointcept
  /// CrossEntropyLoss), so a window's weight grows with its point count and the rain class
  /// weighs its share of the points.
  Points,
  /// Per-sample class balance: in each sample the rain points and the background points weigh
  /// half the sample each (one class absent: the other weighs all of it), and every sample
  /// weighs the same. DA is a per-sample balanced accuracy ((SR + NR) / 2), so this is the
  /// cross-entropy aligned with it: light rain (a few rain points among many background ones)
  /// counts as much as heavy rain, instead of the model learning that rain is rare there.
  Sample,
};
CeBalance parse_ce_balance(const std::string& s);  // "points", "sample"
std::string to_string(CeBalance b);

/// Sum over the samples of each sample's class-balanced mean cross-entropy (CeBalance::Sample;
/// divide by the number of samples for the mean). logits [n, 2] floating, target [n] int64
/// (-1 ignored), offset [B] cumulative point counts. Differentiable in logits.
torch::Tensor balanced_cross_entropy_sum(const torch::Tensor& logits, const torch::Tensor& target,
                                         const torch::Tensor& offset);

struct LossOptions {
  CeBalance ce_balance = CeBalance::Points;
  double ce_weight = 1.0;
  double frequency_weight = 1.0;  // lambda
  FrequencyMode frequency = FrequencyMode::Paper;
  double lovasz_weight = 0.0;  // the EVK4 config uses 1.0
};

/// The terms of one step (values for logging; `total` carries the graph).
struct LossTerms {
  torch::Tensor total;
  double ce = 0, frequency = 0, lovasz = 0, frequency_official = 0;
};

/// The objective of a (local) batch, normalised by global counts so that data-parallel ranks can
/// sum their gradients: CE as sum over labelled points / `global_labelled` (CeBalance::Sample:
/// sum over samples / `global_samples`), the frequency term as sum over samples /
/// `global_samples` (with one rank these are the official means). Lovasz is
/// computed over the local batch (not decomposable). The official frequency value is always
/// reported.
LossTerms training_loss(const torch::Tensor& logits, const torch::Tensor& target,
                        const torch::Tensor& order, const torch::Tensor& offset,
                        const LossOptions& opt, int64_t global_labelled, int64_t global_samples);

// ---------------------------------------------------------------------------------------------
// Training samples

/// The official training transforms (pointcept/datasets/transform.py), in this order:
/// RandomRotate(angle [-1, 1] pi, axis z = the time axis, center (0, 0, 0), p 0.5),
/// RandomScale(0.9, 1.1, isotropic), RandomFlip(p 0.5 per axis x, y), RandomJitter(sigma 0.005,
/// clip 0.02), GridSample(grid 0.1, train mode: one random point per cell), SphereCrop(sample
/// rate 0.8, random centre). `point_max` > 0 caps SphereCrop further (pointcept's point_max; not
/// in the official config: a CPU training budget). `dry_p` > 0 first drops the rain of that
/// share of samples (not official either). Draws from `rng` only what the options enable, so a
/// config without dry_p gives the samples it gave before the option existed.
struct AugmentOptions {
  bool augment = true;                        // false: the val pipeline (GridSample only)
  double rotate_p = 0.5, rotate_angle = 1.0;  // angle drawn in [-a, a] * pi
  double scale_lo = 0.9, scale_hi = 1.1;
  double flip_p = 0.5;
  double jitter_sigma = 0.005, jitter_clip = 0.02;
  double grid_size = 0.1;
  double crop_rate = 0.8;  // <= 0 or >= 1: no crop
  int64_t point_max = 0;   // 0: no cap
  // Not official: the share of training samples shown without their rain (without_rain, before
  // the official transforms). The official data has no rain-free window, and a rain-free scene
  // must keep every event (the dry recordings of issue 12).
  double dry_p = 0.0;
};

/// One sample as the network takes it (Collect(keys=(coord, grid_coord, segment, tn),
/// feat_keys=(coord, strength, tn))).
struct TrainSample {
  torch::Tensor feat;        // [n, 5] float32 x, y, z, strength (-1/+1), tn
  torch::Tensor grid_coord;  // [n, 3] int64
  torch::Tensor tn;          // [n] int64
  torch::Tensor segment;     // [n] int64 label, -1 unknown
  int64_t events = 0;        // input events before voxelization
};

/// Applies the transforms to a 4D sample with draws from `rng` (deterministic for a seed).
TrainSample make_train_sample(const Sample& s, const AugmentOptions& opt, std::mt19937_64& rng);

/// Offset-concatenated batch (pointcept's point_collate_fn).
struct TrainBatch {
  torch::Tensor feat, grid_coord, tn, segment;  // concatenated
  torch::Tensor offset;                         // [B] int64 cumulative counts
  int64_t events = 0;
  int64_t size() const { return offset.defined() ? offset.size(0) : 0; }
};
TrainBatch collate(const std::vector<TrainSample>& samples);

// ---------------------------------------------------------------------------------------------
// Schedule

/// torch.optim.lr_scheduler.OneCycleLR (anneal "cos", three_phase False, cycle_momentum on beta1
/// of Adam-type optimisers), one instance for all parameter groups. lr(step, g) and beta1(step)
/// for step = 0 .. total_steps - 1 (step 0 = the lr of the first optimiser step, as after
/// torch's construction-time step()).
class OneCycleSchedule {
 public:
  OneCycleSchedule() = default;
  OneCycleSchedule(std::vector<double> max_lr, int64_t total_steps, double pct_start = 0.05,
                   double div_factor = 10.0, double final_div_factor = 1000.0,
                   double base_momentum = 0.85, double max_momentum = 0.95,
                   bool cycle_momentum = true);
  double lr(int64_t step, size_t group) const;
  double beta1(int64_t step) const;
  int64_t total_steps() const { return total_; }
  const std::vector<double>& max_lr() const { return max_lr_; }
  double initial_lr(size_t g) const { return max_lr_.at(g) / div_; }
  double min_lr(size_t g) const { return initial_lr(g) / final_div_; }
  double pct_start() const { return pct_; }
  double base_momentum() const { return base_m_; }
  double max_momentum() const { return max_m_; }
  bool cycle_momentum() const { return cycle_; }
  /// end_step of the warm-up phase (float, as torch stores it) and of the annealing phase.
  double warmup_end() const { return pct_ * double(total_) - 1.0; }
  double anneal_end() const { return double(total_) - 1.0; }

 private:
  double phase_value(int64_t step, double w0, double w1, double a1) const;
  std::vector<double> max_lr_;
  int64_t total_ = 1;
  double pct_ = 0.05, div_ = 10, final_div_ = 1000, base_m_ = 0.85, max_m_ = 0.95;
  bool cycle_ = true;
};

// ---------------------------------------------------------------------------------------------
// Configuration

struct TrainConfig {
  // Data: EventRain-27K roots (synthetic or EVK4 layout, as `premamba simulate` writes).
  std::vector<std::string> train_roots, val_roots;
  std::string train_split = "train", val_split = "val";
  int num_windows = 5;  // gather_num
  /// Decoded windows kept in memory for the samples and epochs that read them again (one
  /// WindowCache for all roots, train and val; per process). 0: every sample decodes its files.
  int64_t data_cache_mib = 2048;
  // Optimisation (official: lr_per_sample 8e-5 x batch 6).
  int64_t batch_size = 6;  // global batch (all ranks)
  int64_t accumulate = 1;  // shards per process and step (gradient accumulation)
  int64_t epochs = 50;     // trainer epochs (the official 200 epochs / eval_epoch 50 = 50
                           // epochs over a 4x looped dataset)
  int64_t data_loop = 1;   // the dataset is repeated this many times per epoch
  int64_t max_steps = 0;   // > 0: stop after this many optimiser steps (smoke runs)
  /// > 0: model_last.pth is also saved every this many optimiser steps inside an epoch, and a
  /// --resume continues from that step of the epoch (runs longer than a session lose at most
  /// this many steps, not the epoch in progress). 0: saved at epoch ends only.
  int64_t checkpoint_steps = 0;
  double lr = 4.8e-4, weight_decay = 5e-3, block_lr_scale = 0.1;
  double pct_start = 0.05, div_factor = 10, final_div_factor = 1000;
  double drop_path = 0.3;
  double stdf_dropout = 0.3;  // the Dropout(0.3) after STDF's stem (PRE_Mamba.py:513)
  AugmentOptions augment;
  /// Not official: augment.dry_p for the samples of one training root (a path as train_roots
  /// spells it); roots not named take augment.dry_p. Rain-free samples belong where rain-free
  /// scenes must keep every event (real backgrounds), not where faint rain must still go.
  std::map<std::string, double> dry_p_by_root;
  LossOptions loss;
  int64_t eval_every = 1;       // epochs between validations (0: never)
  int64_t max_val_samples = 0;  // 0: the whole val split
  /// What makes a checkpoint model_best.pth: "da", the validation DA of the argmax (threshold
  /// 0.5, the official choice); "calibrated_da", the best validation DA over
  /// calibration_thresholds() among those keeping SR >= val_min_sr (the threshold `premamba
  /// calibrate` would store, by its rule, on the val pipeline's points), for a model shipped
  /// with a calibrated threshold. A --resume that changes it re-scores model_best.pth by the new
  /// rule.
  std::string best_by = "da";
  double val_min_sr = 0.95;
  /// How the calibrated figures apply each threshold to a window (threshold.hpp): the rule the
  /// model will be calibrated and shipped with, so that best_by "calibrated_da" keeps the
  /// checkpoint that is best under it.
  ThresholdRule val_threshold_rule = ThresholdRule::Fixed;
  /// Not official: rain-free recordings (any format read_events reads; a labelled one must hold
  /// no rain) that the calibrated choice must leave nearly whole, as `premamba calibrate --dry`
  /// does: a threshold qualifies only if each recording keeps a share >= val_dry_min_sr of its
  /// current-window points on the val pipeline, pooled over val_dry_windows windows of 100 ms
  /// spread evenly over it (0: all). So that model_best.pth is never a model that deletes a
  /// dry scene.
  std::vector<std::string> val_dry;
  double val_dry_min_sr = 0.98;
  int64_t val_dry_windows = 40;
  int64_t seed = 1024;
  std::string out_dir = "exp/premamba";
  std::string finetune;  // checkpoint to start from (weights only)
  bool resume = false;   // continue from <out_dir>/model/model_last.pth
  bool progress = true;
  // Distributed (world_size 1: single process).
  int world_size = 1, rank = 0;
  std::string master = "127.0.0.1:29500";
};

/// The transforms of one training root's samples: c.augment, with c.dry_p_by_root's share for
/// that root where it names one.
AugmentOptions augment_for_root(const TrainConfig& c, const std::string& root);

/// The rule that scores model_best.pth, as checkpoints record it ("da; val <roots> (...)";
/// "calibrated_da, SR >= 0.95, per-root means; val <roots> (...)"): a --resume under a different
/// rule or other val data re-scores model_best.pth.
std::string best_rule(const TrainConfig& c);
/// The config as JSON (every field; nested objects "augment" and "loss").
std::string config_to_json(const TrainConfig& c);
/// Reads JSON over the defaults; unknown keys throw std::invalid_argument naming the key.
TrainConfig config_from_json(const std::string& text, const std::string& origin,
                             TrainConfig base = {});
/// Sets one field by its JSON path ("loss.frequency_weight=0.5", "augment.point_max=20000"),
/// as CLI `--set` overrides do.
void config_set(TrainConfig& c, const std::string& assignment);

// ---------------------------------------------------------------------------------------------
// Trainer

/// The official parameter groups: group 0 every parameter whose name lacks "block" (lr), group 1
/// those with "block" (lr * block_lr_scale), in named_parameters order.
struct ParamGroups {
  std::vector<std::string> names[2];
  std::vector<torch::Tensor> params[2];
};
ParamGroups official_param_groups(torch::nn::Module& model);

/// Sets every Block's DropPath rate as the official init_backbone does: linspace(0, rate, 6)
/// over the encoder blocks, linspace(0, rate, 2) reversed over the decoder blocks.
void set_drop_path(PreMamba& model, double rate);

struct EpochRecord {
  int64_t epoch = 0, steps = 0;
  double loss = 0, ce = 0, frequency = 0, lovasz = 0, frequency_official = 0;
  double events_per_s = 0, points_per_s = 0, seconds = 0;
  // Wall seconds of the epoch's steps by phase, summed: sample loading and collation, forward
  // (network and loss), backward, optimiser (with the all-reduce). Not kept across a resume.
  double t_data = 0, t_forward = 0, t_backward = 0, t_optim = 0;
  std::optional<double> val_sr, val_nr, val_da;
};

/// Where a checkpoint saved inside an epoch stands: the next iteration of the epoch and the sums
/// of the iterations before it (EpochRecord's loss terms summed, not averaged; events, points
/// and seconds so far). next_it 0: the checkpoint ends an epoch.
struct EpochProgress {
  int64_t next_it = 0;
  EpochRecord sums;
  double events = 0, points = 0;
};

/// Validation scores on the current window's points (tn = 0) of the val pipeline: of the argmax
/// (threshold 0.5) pooled over the val samples, and of the rain probability at each of
/// calibration_thresholds() as `premamba calibrate` scores them (official per-sample scores
/// averaged per val root, then over the roots), with the one choose_threshold() picks for
/// TrainConfig::val_min_sr.
struct ValScores {
  double sr = 0, nr = 0, da = 0;  // pooled, argmax
  int64_t points = 0;
  std::vector<ThresholdScores> thresholds;  // per_set: one per val root, in order
  std::optional<size_t> chosen;             // none: no threshold keeps val_min_sr
  /// The figure TrainConfig::best_by names (calibrated with none chosen: -1, never the best).
  double metric(const std::string& best_by) const;
};

class Trainer {
 public:
  explicit Trainer(TrainConfig cfg);
  ~Trainer();
  /// Runs the epochs (from the resumed epoch), validating, logging (<out>/log.jsonl,
  /// <out>/curves.png) and checkpointing (<out>/model/model_last.pth, model_best.pth).
  void run();
  /// One optimiser step. `shards`: this process's parts of the global batch, run one after the
  /// other with their gradients accumulated (rank r of W processes holds shard r; one process
  /// with `accumulate` = W holds all W, which gives the same step). The loss normalisers
  /// (labelled points, samples) are summed over all shards of all ranks first. Returns the
  /// loss terms of the whole global batch.
  LossTerms step(const std::vector<TrainBatch>& shards);
  ValScores validate();
  PreMamba& model() { return model_; }
  torch::optim::AdamW& optimizer() { return *optim_; }
  int64_t global_step() const { return global_step_; }
  const TrainConfig& config() const { return cfg_; }
  /// Receives the progress lines (iteration, loss terms, lr, events/s, ETA) when
  /// config().progress is on; the library itself never prints (the CLI sets stderr).
  std::function<void(const std::string&)> on_progress;
  /// Asked after every optimiser step (and its checkpoint, if one is due): true makes run()
  /// return at once, as if the process were stopped there (tests; a graceful stop).
  std::function<bool()> should_stop;
  /// Writes the official checkpoint layout (+ our resume state) to `path` (temp + rename).
  /// `epoch` counts the finished epochs; `partial` (inside an epoch) where the next one stands.
  /// `best` is model_best.pth's score by config().best_by (recorded as best_metric_value, with
  /// best_rule() in the extra data's best_by).
  void save(const std::string& path, int64_t epoch, double best,
            const EpochProgress& partial = {}) const;
  /// Restores a save(): model, optimiser, schedule position, and where an epoch stood
  /// (resume_point()); returns (epoch, best) with the rule that scored `best` in
  /// loaded_best_by() (a best_rule(); "da" for checkpoints from before rules were recorded).
  std::pair<int64_t, double> load(const std::string& path);
  const std::string& loaded_best_by() const { return loaded_best_by_; }
  /// Validation scores of the weights in `checkpoint` (the model's own weights are restored
  /// afterwards).
  ValScores validate_checkpoint(const std::string& checkpoint);
  const EpochProgress& resume_point() const { return resume_point_; }

 private:
  struct StepShards {
    std::vector<TrainBatch> shards;
    double events = 0, points = 0;
  };
  /// The shards of step `it` of `epoch` on this rank, its samples made in parallel.
  StepShards make_step_shards(const std::vector<size_t>& order, int64_t epoch, int64_t it) const;
  struct Impl;
  std::unique_ptr<Impl> impl_;
  TrainConfig cfg_;
  PreMamba model_{nullptr};
  std::unique_ptr<torch::optim::AdamW> optim_;
  ParamGroups groups_;
  OneCycleSchedule schedule_;
  int64_t global_step_ = 0;
  EpochProgress resume_point_;
  std::string loaded_best_by_ = "da";
};

}  // namespace premamba
