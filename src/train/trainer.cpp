// Trainer: the official DefaultTrainer loop (pointcept/engines/train.py) in C++: AdamW with the
// `block` parameter group, OneCycle per iteration, offset-concatenated batches, validation,
// JSONL log and curves, checkpoints, data-parallel ranks.
#include <ATen/Parallel.h>
#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <exception>
#include <filesystem>
#include <fstream>
#include <numeric>
#include <optional>
#include <stdexcept>

#include "premamba/atomic_file.hpp"
#include "premamba/checkpoint.hpp"
#include "premamba/cloud.hpp"
#include "premamba/distributed.hpp"
#include "premamba/engine.hpp"
#include "premamba/eventrain.hpp"
#include "premamba/metrics.hpp"
#include "premamba/process.hpp"
#include "premamba/train.hpp"
#include "premamba/viz.hpp"

namespace premamba {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

// Independent, reproducible streams from (seed, a, b, c) (splitmix64 over the words).
uint64_t mix(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}
uint64_t stream_seed(int64_t seed, uint64_t a, uint64_t b = 0, uint64_t c = 0) {
  return mix(mix(mix(mix(uint64_t(seed)) ^ a) ^ b) ^ c);
}

struct SampleRef {
  size_t dataset = 0, index = 0;
};

/// A "Key:   123 kB" line of a /proc file, in MiB; 0 where the file or the key is absent.
double proc_kib_field_mib(const char* file, const std::string& key) {
  std::ifstream f(file);
  std::string line;
  while (std::getline(f, line))
    if (line.rfind(key, 0) == 0) return std::stod(line.substr(key.size())) / 1024.0;
  return 0;
}
double peak_rss_mib() {
  return proc_kib_field_mib("/proc/self/status", "VmHWM:");
}
/// Anonymous memory on transparent huge pages now (restart_with_huge_pages; 0 where the
/// kernel's THP mode is never).
double anon_huge_mib() {
  return proc_kib_field_mib("/proc/self/smaps_rollup", "AnonHugePages:");
}
}  // namespace

struct Trainer::Impl {
  std::vector<EventRainDataset> train, val;
  std::shared_ptr<WindowCache> cache;  // shared by train and val
  // TrainConfig::val_dry: each recording's 100 ms windows and the ones validation scores.
  struct DryRecording {
    std::string path;
    std::vector<Window> windows;
    std::vector<size_t> picked;
  };
  std::vector<DryRecording> dry;
  std::vector<SampleRef> train_refs, val_refs;
  std::vector<AugmentOptions> train_augment;  // [train dataset]: augment, with its root's dry_p
  std::unique_ptr<DataParallel> dp;
  std::ofstream log;
  // Wall time of the last step's phases (s): forward (network and loss), backward, optimiser
  // (all-reduce included).
  double t_forward = 0, t_backward = 0, t_optim = 0;
};

namespace {
double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}
}  // namespace

Trainer::~Trainer() = default;

Trainer::Trainer(TrainConfig cfg) : impl_(std::make_unique<Impl>()), cfg_(std::move(cfg)) {
  if (cfg_.train_roots.empty())
    throw std::invalid_argument("train: no training data (train_roots is empty)");
  for (const std::string& root : cfg_.train_roots) {
    impl_->train.emplace_back(root, cfg_.train_split);
    impl_->train_augment.push_back(augment_for_root(cfg_, root));
  }
  for (const std::string& root : cfg_.val_roots) impl_->val.emplace_back(root, cfg_.val_split);
  for (const std::string& path : cfg_.val_dry) {
    Impl::DryRecording d;
    d.path = path;
    EventBuffer ev = read_events(path);
    if (ev.has_labels())
      for (size_t i = 0; i < ev.size(); ++i)
        if (ev.label[i] == kLabelRain)
          throw std::invalid_argument(fmt::format(
              "val_dry: {}: event {} is labelled rain; a dry recording has none", path, i));
    ev.label.assign(ev.size(), kLabelBackground);  // every event is background
    d.windows = split_windows(ev, 100000);
    const size_t nw = d.windows.size(), want = size_t(cfg_.val_dry_windows);
    const size_t count = want == 0 ? nw : std::min(nw, want);
    for (size_t k = 0; k < count; ++k) d.picked.push_back(k * nw / count);  // evenly spread
    if (d.picked.empty())
      throw std::invalid_argument("val_dry: " + path + ": the recording has no events");
    impl_->dry.push_back(std::move(d));
  }
  if (cfg_.data_cache_mib > 0) {
    impl_->cache = std::make_shared<WindowCache>(size_t(cfg_.data_cache_mib) << 20);
    for (auto* sets : {&impl_->train, &impl_->val})
      for (EventRainDataset& d : *sets) d.set_cache(impl_->cache);
  }
  for (size_t d = 0; d < impl_->train.size(); ++d)
    for (size_t i = 0; i < impl_->train[d].size(); ++i) impl_->train_refs.push_back({d, i});
  for (size_t d = 0; d < impl_->val.size(); ++d)
    for (size_t i = 0; i < impl_->val[d].size(); ++i) impl_->val_refs.push_back({d, i});
  if (impl_->train_refs.empty())
    throw std::invalid_argument("train: the '" + cfg_.train_split + "' split of " +
                                cfg_.train_roots.front() + " has no windows");
  if (cfg_.world_size > 1)
    impl_->dp = std::make_unique<DataParallel>(cfg_.world_size, cfg_.rank, cfg_.master);

  // LibTorch 1.13's oneDNN (mkldnn) conv1d backward returns garbage weight gradients now and then
  // (counted::native_convolutions_if_differentiated). The model's differentiated forwards switch
  // to the native kernels themselves; the trainer does it up front so that every forward, the
  // validation before the first step included, runs on the same kernels (bit-exact --resume).
  at::globalContext().setUserEnabledMkldnn(false);
  torch::manual_seed(uint64_t(cfg_.seed));  // parameter initialisation
  model_ = PreMamba();
  set_drop_path(model_, cfg_.drop_path);
  model_->embedding->dropout = cfg_.stdf_dropout;
  if (!cfg_.finetune.empty()) load_into(*model_, load_checkpoint(cfg_.finetune));
  if (impl_->dp) {
    // Every rank starts from rank 0's parameters and buffers.
    std::vector<torch::Tensor> state;
    for (auto& p : model_->parameters()) state.push_back(p.data());
    for (auto& b : model_->buffers()) state.push_back(b);
    impl_->dp->broadcast(state, 0);
  }
  model_->train();

  groups_ = official_param_groups(*model_);
  const double lr_block = cfg_.lr * cfg_.block_lr_scale;
  std::vector<torch::optim::OptimizerParamGroup> pg;
  for (int g = 0; g < 2; ++g) {
    auto opt = std::make_unique<torch::optim::AdamWOptions>(g == 0 ? cfg_.lr : lr_block);
    opt->weight_decay(cfg_.weight_decay);
    pg.emplace_back(groups_.params[g], std::move(opt));
  }
  optim_ = std::make_unique<torch::optim::AdamW>(
      pg, torch::optim::AdamWOptions(cfg_.lr).weight_decay(cfg_.weight_decay));
  const int64_t steps_per_epoch =
      int64_t(impl_->train_refs.size()) * cfg_.data_loop / cfg_.batch_size;
  if (steps_per_epoch < 1)
    throw std::invalid_argument(
        fmt::format("train: {} training samples x data_loop {} do not fill one batch of {}",
                    impl_->train_refs.size(), cfg_.data_loop, cfg_.batch_size));
  schedule_ = OneCycleSchedule({cfg_.lr, lr_block}, steps_per_epoch * cfg_.epochs, cfg_.pct_start,
                               cfg_.div_factor, cfg_.final_div_factor);
}

LossTerms Trainer::step(const std::vector<TrainBatch>& shards) {
  TORCH_CHECK(!shards.empty(), "Trainer::step: no shards");
  // The schedule sets lr and beta1 of the step (OneCycleLR with cycle_momentum, use_beta1).
  const int64_t s = std::min(global_step_, schedule_.total_steps() - 1);
  for (size_t g = 0; g < optim_->param_groups().size(); ++g) {
    auto& o = static_cast<torch::optim::AdamWOptions&>(optim_->param_groups()[g].options());
    o.lr(schedule_.lr(s, g));
    o.betas({schedule_.beta1(s), std::get<1>(o.betas())});
  }
  // Global normalisers: labelled points and samples of the whole global batch.
  double counts[2] = {0, 0};
  for (const TrainBatch& b : shards) {
    counts[0] += double((b.segment != -1).sum().item<int64_t>());
    counts[1] += double(b.size());
  }
  if (impl_->dp) {
    counts[0] = impl_->dp->all_reduce_sum(counts[0]);
    counts[1] = impl_->dp->all_reduce_sum(counts[1]);
  }
  optim_->zero_grad();
  LossTerms sum;
  sum.total = torch::zeros({});
  double official_points = 0;
  impl_->t_forward = impl_->t_backward = 0;
  for (size_t k = 0; k < shards.size(); ++k) {
    auto t0 = std::chrono::steady_clock::now();
    const TrainBatch& b = shards[k];
    // Shard index across ranks: rank r of W holds shard r; one process with accumulate A holds
    // shards 0..A-1. Dropout / DropPath and the stage-1 order draws depend only on it.
    const uint64_t shard = uint64_t(cfg_.rank) * shards.size() + k;
    torch::manual_seed(stream_seed(cfg_.seed, 0x70726e67, uint64_t(global_step_), shard));
    std::mt19937_64 perm_rng(stream_seed(cfg_.seed, 0x7065726d, uint64_t(global_step_), shard));
    OrderPermutation perm;
    perm.rng = &perm_rng;
    const torch::Tensor logits =
        model_->forward(b.feat, b.grid_coord, b.tn, b.offset, perm);  // [n, 2]
    const torch::Tensor order =
        serialize(b.grid_coord, batch_from_offset(b.offset), {CurveOrder::Z}).order[0];
    const LossTerms t = training_loss(logits, b.segment, order, b.offset, cfg_.loss,
                                      int64_t(counts[0]), int64_t(counts[1]));
    impl_->t_forward += seconds_since(t0);
    t0 = std::chrono::steady_clock::now();
    t.total.backward();
    impl_->t_backward += seconds_since(t0);
    sum.total = sum.total + t.total.detach();
    sum.ce += t.ce;
    sum.frequency += t.frequency;
    sum.lovasz += t.lovasz / double(shards.size());
    sum.frequency_official += t.frequency_official * double(b.feat.size(0));
    official_points += double(b.feat.size(0));
  }
  const auto t_opt = std::chrono::steady_clock::now();
  if (impl_->dp) {
    // Each rank's loss is normalised by the global counts, so the gradient is the sum.
    std::vector<torch::Tensor> grads;
    for (auto& p : model_->parameters())
      if (p.grad().defined()) grads.push_back(p.grad());
    impl_->dp->all_reduce_mean(grads);
    for (auto& g : grads) g.mul_(double(cfg_.world_size));
    sum.total = torch::tensor(impl_->dp->all_reduce_sum(sum.total.item<double>()));
    sum.ce = impl_->dp->all_reduce_sum(sum.ce);
    sum.frequency = impl_->dp->all_reduce_sum(sum.frequency);
    sum.lovasz = impl_->dp->all_reduce_sum(sum.lovasz) / cfg_.world_size;
    sum.frequency_official = impl_->dp->all_reduce_sum(sum.frequency_official);
    official_points = impl_->dp->all_reduce_sum(official_points);
  }
  sum.frequency_official /= std::max(official_points, 1.0);
  optim_->step();
  impl_->t_optim = seconds_since(t_opt);
  ++global_step_;
  return sum;
}

ValScores Trainer::validate() {
  ValScores v;
  if (impl_->val_refs.empty()) return v;
  torch::NoGradGuard no_grad;
  model_->eval();
  AugmentOptions opt = cfg_.augment;
  opt.augment = false;  // the val pipeline: GridSample (train mode) only
  opt.crop_rate = 0;
  opt.point_max = 0;
  Confusion total;  // pooled over the val samples
  // The calibrated figures follow `premamba calibrate`: per-sample official scores averaged per
  // val root, the roots then averaged, each once.
  const std::vector<double> thresholds = calibration_thresholds();
  const size_t roots = impl_->val.size();
  std::vector<double> sums(roots * thresholds.size() * 3, 0.0);  // [root, threshold, sr/nr/da]
  std::vector<double> samples(roots, 0.0);                       // [root]
  // One val-pipeline forward: the sample's batch and logits, its augmentation and order draws
  // from the two seeds.
  const auto forward_val = [&](const Sample& s, uint64_t sample_seed, uint64_t perm_seed) {
    std::mt19937_64 rng(sample_seed);
    TrainBatch b = collate({make_train_sample(s, opt, rng)});
    std::mt19937_64 perm_rng(perm_seed);
    OrderPermutation perm;
    perm.rng = &perm_rng;
    torch::Tensor logits = model_->forward(b.feat, b.grid_coord, b.tn, b.offset, perm);
    return std::make_pair(std::move(b), std::move(logits));
  };
  size_t count = impl_->val_refs.size();
  if (cfg_.max_val_samples > 0) count = std::min(count, size_t(cfg_.max_val_samples));
  // Ranks split the val samples; counts are summed.
  for (size_t j = size_t(cfg_.rank); j < count; j += size_t(cfg_.world_size)) {
    // Evenly spread over the split when it is capped.
    const size_t idx = j * impl_->val_refs.size() / count;
    const SampleRef& r = impl_->val_refs[idx];
    const Sample s = impl_->val[r.dataset].load_sample(r.index, cfg_.num_windows);
    if (s.size() == 0) continue;
    const auto [b, logits] =
        forward_val(s, stream_seed(cfg_.seed, 0x76616c, idx), stream_seed(cfg_.seed, 0x7670, idx));
    // The current window's points (tn = 0), counted by eval's confusion() (-1 labels ignored).
    const torch::Tensor cur = b.tn == 0;
    const torch::Tensor label_t = b.segment.index({cur}).to(torch::kInt8).contiguous();
    const std::vector<int8_t> label(label_t.data_ptr<int8_t>(),
                                    label_t.data_ptr<int8_t>() + label_t.numel());
    const auto count_removed = [&](const torch::Tensor& removed_t) {  // [n] bool
      const torch::Tensor r = removed_t.to(torch::kUInt8).contiguous();
      return confusion(
          label, std::vector<uint8_t>(r.data_ptr<uint8_t>(), r.data_ptr<uint8_t>() + r.numel()));
    };
    total += count_removed(logits.argmax(1).index({cur}));
    const torch::Tensor rain_probability =  // [n] float
        torch::softmax(logits, 1).select(1, 1).index({cur}).to(torch::kFloat).contiguous();
    for (size_t k = 0; k < thresholds.size(); ++k) {
      // As the Derainer decides: rain when the probability exceeds the window's threshold.
      const double th =
          window_threshold(cfg_.val_threshold_rule, thresholds[k],
                           rain_probability.data_ptr<float>(), size_t(rain_probability.numel()));
      const Score at = official_score(count_removed(rain_probability > th));
      double* sum = &sums[(r.dataset * thresholds.size() + k) * 3];
      sum[0] += at.sr, sum[1] += at.nr, sum[2] += at.da;
    }
    samples[r.dataset] += 1;
  }
  // The dry recordings: points kept at each threshold, and all points, pooled per recording.
  std::vector<double> dry_kept(impl_->dry.size() * thresholds.size(), 0.0);  // [rec, threshold]
  std::vector<double> dry_points(impl_->dry.size(), 0.0);                    // [rec]
  for (size_t d = 0; d < impl_->dry.size(); ++d) {
    const Impl::DryRecording& rec = impl_->dry[d];
    for (size_t j = size_t(cfg_.rank); j < rec.picked.size(); j += size_t(cfg_.world_size)) {
      const int64_t k = int64_t(rec.picked[j]);
      std::vector<const Window*> ws;  // window k and its predecessors, the first repeated
      for (int i = 0; i < cfg_.num_windows; ++i)
        ws.push_back(&rec.windows[size_t(std::max<int64_t>(0, k - i))]);
      const Sample s = make_sample(ws);
      if (s.current_size() == 0) continue;
      const auto [b, logits] = forward_val(s, stream_seed(cfg_.seed, 0x647279, d, uint64_t(k)),
                                           stream_seed(cfg_.seed, 0x64707279, d, uint64_t(k)));
      const torch::Tensor p =  // [current points] rain probability
          torch::softmax(logits, 1).select(1, 1).index({b.tn == 0}).to(torch::kFloat).contiguous();
      const float* pp = p.data_ptr<float>();
      const size_t m = size_t(p.numel());
      dry_points[d] += double(m);
      for (size_t t = 0; t < thresholds.size(); ++t) {
        const double th = window_threshold(cfg_.val_threshold_rule, thresholds[t], pp, m);
        dry_kept[d * thresholds.size() + t] += double(std::count_if(pp, pp + m, [&](float x) {
          return !(x > th);  // kept: not above the window's threshold
        }));
      }
    }
  }
  if (impl_->dp) {
    for (uint64_t* x : {&total.bg_kept, &total.bg_removed, &total.rain_kept, &total.rain_removed})
      *x = uint64_t(impl_->dp->all_reduce_sum(double(*x)));
    for (std::vector<double>* part : {&sums, &samples, &dry_kept, &dry_points})
      for (double& x : *part) x = impl_->dp->all_reduce_sum(x);
  }
  const Score score = official_score(total);
  v.sr = score.sr;
  v.nr = score.nr;
  v.da = score.da;
  v.points = int64_t(total.events());
  for (size_t k = 0; k < thresholds.size(); ++k) {
    ThresholdScores row;
    row.threshold = thresholds[k];
    for (size_t d = 0; d < roots; ++d) {
      if (samples[d] == 0) continue;  // a root capped out by max_val_samples
      const double* sum = &sums[(d * thresholds.size() + k) * 3];
      row.per_set.push_back({sum[0] / samples[d], sum[1] / samples[d], sum[2] / samples[d]});
    }
    row.mean = mean_score(row.per_set);
    for (size_t d = 0; d < impl_->dry.size(); ++d)
      row.dry_sr.push_back(dry_points[d] > 0 ? dry_kept[d * thresholds.size() + k] / dry_points[d]
                                             : 1.0);
    v.thresholds.push_back(row);
  }
  v.chosen = choose_threshold(v.thresholds, cfg_.val_min_sr, cfg_.val_dry_min_sr);
  model_->train();
  return v;
}

double ValScores::metric(const std::string& best_by) const {
  if (best_by == "calibrated_da") return chosen ? thresholds[*chosen].mean.da : -1;
  return da;
}

ValScores Trainer::validate_checkpoint(const std::string& checkpoint) {
  torch::NoGradGuard no_grad;
  std::vector<torch::Tensor> saved;  // the model's own weights and buffers, restored below
  for (const auto& kv : state_dict_of(*model_)) saved.push_back(kv.second.clone());
  load_into(*model_, load_checkpoint(checkpoint));
  const ValScores v = validate();
  const auto now = state_dict_of(*model_);
  for (size_t i = 0; i < now.size(); ++i) now[i].second.copy_(saved[i]);
  return v;
}

namespace {

void plot_curves(const fs::path& log_path, const fs::path& png) {
  std::ifstream f(log_path);
  std::string line;
  PlotSeries loss{"LOSS", series_colour(0), {}, {}}, ce{"CE", series_colour(1), {}, {}},
      freq{"FREQUENCY", series_colour(2), {}, {}}, da{"VAL DA", series_colour(3), {}, {}},
      cal{"VAL DA CALIBRATED", series_colour(4), {}, {}};
  double xmax = 1, ymax = 1e-9;
  while (std::getline(f, line)) {
    const json j = json::parse(line, nullptr, false);
    if (j.is_discarded()) continue;
    const double x = j.value("step", 0.0);
    xmax = std::max(xmax, x);
    if (j.value("type", "") == "step") {
      loss.x.push_back(x), loss.y.push_back(j.value("loss", 0.0));
      ce.x.push_back(x), ce.y.push_back(j.value("ce", 0.0));
      freq.x.push_back(x), freq.y.push_back(j.value("frequency", 0.0));
      ymax = std::max({ymax, loss.y.back()});
    } else if (j.value("type", "") == "epoch" && j.contains("val_da")) {
      da.x.push_back(x), da.y.push_back(j["val_da"].get<double>());
      if (j.contains("val_calibrated_da"))
        cal.x.push_back(x), cal.y.push_back(j["val_calibrated_da"].get<double>());
    }
  }
  PlotOptions opt;
  opt.title = "PREMAMBA TRAIN";
  opt.xlabel = "STEP";
  opt.ylabel = "LOSS, VAL DA";
  opt.xmax = xmax;
  opt.ymax = std::max(1.0, std::ceil(ymax * 10) / 10);
  std::vector<PlotSeries> series = {loss, ce, freq};
  for (PlotSeries* v : {&da, &cal})
    if (!v->x.empty()) {
      v->line = v->x.size() > 1;
      series.push_back(*v);
    }
  write_png(png.string(), line_plot(series, opt));
}

/// After a resume: the log lines of steps beyond the checkpoint's (run before the process
/// stopped, and about to be run again) are dropped, so that every step is logged once.
void drop_log_lines_after(const fs::path& log, int64_t global_step) {
  std::ifstream in(log);
  if (!in) return;
  std::string kept, line;
  bool dropped = false;
  while (std::getline(in, line)) {
    const json j = json::parse(line, nullptr, false);
    if (!j.is_discarded() && j.contains("step") && j["step"].get<int64_t>() > global_step) {
      dropped = true;
      continue;
    }
    kept += line + "\n";
  }
  if (dropped) write_file_atomically(log.string(), kept);
}

}  // namespace

Trainer::StepShards Trainer::make_step_shards(const std::vector<size_t>& order, int64_t epoch,
                                              int64_t it) const {
  const int64_t per_step = cfg_.batch_size;
  const int64_t shards_here = cfg_.accumulate;
  const int64_t shard_size = cfg_.batch_size / (cfg_.world_size * cfg_.accumulate);
  StepShards out;
  for (int64_t k = 0; k < shards_here; ++k) {
    const int64_t shard = int64_t(cfg_.rank) * shards_here + k;
    // The shard's samples are independent (each its own generator, keyed by epoch and
    // position): made in parallel, kept in order. (A loader thread overlapping the previous
    // step was slower, at every priority and OpenMP wait policy tried: on two cores a third
    // thread stalls the step's OpenMP teams more than the loading it hides.)
    std::vector<std::optional<TrainSample>> made(static_cast<size_t>(shard_size));
    std::vector<std::exception_ptr> failed(static_cast<size_t>(shard_size));
    const auto make = [&](int64_t j0, int64_t j1) {
      for (int64_t j = j0; j < j1; ++j) {
        try {
          const int64_t pos = it * per_step + shard * shard_size + j;  // in the epoch order
          const SampleRef& r = impl_->train_refs[order[size_t(pos)]];
          const Sample s = impl_->train[r.dataset].load_sample(r.index, cfg_.num_windows);
          if (s.size() == 0) continue;
          std::mt19937_64 rng(stream_seed(cfg_.seed, uint64_t(epoch), uint64_t(pos), 0x617567));
          made[size_t(j)] = make_train_sample(s, impl_->train_augment[r.dataset], rng);
        } catch (...) {
          failed[size_t(j)] = std::current_exception();  // never thrown inside the region
        }
      }
    };
    at::parallel_for(0, shard_size, 1, make);
    std::vector<TrainSample> samples;
    for (int64_t j = 0; j < shard_size; ++j) {
      if (failed[size_t(j)]) std::rethrow_exception(failed[size_t(j)]);
      if (made[size_t(j)]) samples.push_back(std::move(*made[size_t(j)]));
    }
    if (samples.empty()) continue;
    out.shards.push_back(collate(samples));
    out.events += double(out.shards.back().events);
    out.points += double(out.shards.back().feat.size(0));
  }
  return out;
}

void Trainer::run() {
  const fs::path out = cfg_.out_dir;
  const bool main_rank = cfg_.rank == 0;
  fs::create_directories(out / "model");
  int64_t start_epoch = 0;
  double best_score = -1;
  const fs::path last = out / "model" / "model_last.pth";
  EpochProgress resumed;
  if (cfg_.resume) {
    if (!fs::exists(last))
      throw std::invalid_argument("--resume: no checkpoint at " + last.string());
    std::tie(start_epoch, best_score) = load(last.string());
    resumed = resume_point_;
    if (main_rank) drop_log_lines_after(out / "log.jsonl", global_step_);
    const fs::path best = out / "model" / "model_best.pth";
    if (loaded_best_by_ != best_rule(cfg_)) {
      // The best so far, scored by the new rule (on every rank: validate() reduces over them).
      const double was = best_score;
      best_score = -1;
      if (fs::exists(best) && !impl_->val_refs.empty())
        best_score = validate_checkpoint(best.string()).metric(cfg_.best_by);
      if (cfg_.progress && on_progress && main_rank)
        on_progress(fmt::format("model_best.pth re-scored by {}: {:.4f} (by {}: {:.4f})\n",
                                best_rule(cfg_), best_score, loaded_best_by_, was));
    }
  }
  if (main_rank) {
    std::ofstream(out / "config.json") << config_to_json(cfg_) << "\n";
    impl_->log.open(out / "log.jsonl", cfg_.resume ? std::ios::app : std::ios::trunc);
  }
  const int64_t steps_per_epoch =
      int64_t(impl_->train_refs.size()) * cfg_.data_loop / cfg_.batch_size;
  const auto t_start = std::chrono::steady_clock::now();
  int64_t steps_done = 0;
  for (int64_t epoch = start_epoch; epoch < cfg_.epochs; ++epoch) {
    // The epoch's sample order: every rank draws the same permutation.
    std::vector<size_t> order(impl_->train_refs.size() * size_t(cfg_.data_loop));
    for (size_t i = 0; i < order.size(); ++i) order[i] = i % impl_->train_refs.size();
    std::mt19937_64 shuffle_rng(stream_seed(cfg_.seed, 0x65706f63, uint64_t(epoch)));
    std::shuffle(order.begin(), order.end(), shuffle_rng);
    EpochRecord rec;
    double events = 0, points = 0;
    int64_t first_it = 0;
    if (epoch == start_epoch && resumed.next_it > 0) {  // a checkpoint saved inside this epoch
      rec = resumed.sums;
      events = resumed.events;
      points = resumed.points;
      first_it = resumed.next_it;
    }
    rec.epoch = epoch + 1;
    const double carried_seconds = rec.seconds;
    const auto t_epoch = std::chrono::steady_clock::now();
    const auto epoch_seconds = [&] { return carried_seconds + seconds_since(t_epoch); };
    for (int64_t it = first_it; it < steps_per_epoch; ++it) {
      if (cfg_.max_steps > 0 && global_step_ >= cfg_.max_steps) break;
      const auto t_data = std::chrono::steady_clock::now();
      StepShards made = make_step_shards(order, epoch, it);
      std::vector<TrainBatch>& shards = made.shards;
      events += made.events;
      points += made.points;
      if (shards.empty()) continue;
      const double data_s = seconds_since(t_data);
      const LossTerms t = step(shards);
      rec.t_data += data_s;
      rec.t_forward += impl_->t_forward;
      rec.t_backward += impl_->t_backward;
      rec.t_optim += impl_->t_optim;
      ++steps_done;
      rec.steps++;
      rec.loss += t.total.item<double>();
      rec.ce += t.ce;
      rec.frequency += t.frequency;
      rec.lovasz += t.lovasz;
      rec.frequency_official += t.frequency_official;
      const double el = epoch_seconds();
      const double total_el = seconds_since(t_start);
      const int64_t left_steps =
          (cfg_.max_steps > 0 ? std::min(cfg_.max_steps, schedule_.total_steps())
                              : schedule_.total_steps()) -
          global_step_;
      const double eta = steps_done ? total_el / double(steps_done) * double(left_steps) : 0;
      const double lr0 = schedule_.lr(std::min(global_step_ - 1, schedule_.total_steps() - 1), 0);
      if (main_rank) {
        impl_->log << json{{"type", "step"},
                           {"epoch", epoch + 1},
                           {"step", global_step_},
                           {"loss", t.total.item<double>()},
                           {"ce", t.ce},
                           {"frequency", t.frequency},
                           {"frequency_official", t.frequency_official},
                           {"lovasz", t.lovasz},
                           {"lr", lr0},
                           {"lr_block", lr0 * cfg_.block_lr_scale},
                           {"events", events},
                           {"points", points},
                           {"seconds", el},
                           {"t_data", data_s},
                           {"t_forward", impl_->t_forward},
                           {"t_backward", impl_->t_backward},
                           {"t_optim", impl_->t_optim}}
                          .dump()
                   << "\n";
        impl_->log.flush();
        if (cfg_.progress && on_progress)
          on_progress(fmt::format(
              "epoch {}/{} it {}/{} loss {:.4f} (ce {:.4f} freq {:.4f}{}) lr {:.2e} "
              "{:.0f} ev/s {:.0f} pts/s ETA {:.0f} s\n",
              epoch + 1, cfg_.epochs, it + 1, steps_per_epoch, t.total.item<double>(), t.ce,
              t.frequency, cfg_.loss.lovasz_weight ? fmt::format(" lovasz {:.4f}", t.lovasz) : "",
              lr0, events * cfg_.world_size / el, points * cfg_.world_size / el, eta));
      }
      // Inside the epoch: a checkpoint every checkpoint_steps steps, so that a stopped run
      // resumes from here (the per-step randomness is keyed by epoch, position and global step).
      if (main_rank && cfg_.checkpoint_steps > 0 && global_step_ % cfg_.checkpoint_steps == 0 &&
          it + 1 < steps_per_epoch) {
        EpochProgress p;
        p.next_it = it + 1;
        p.sums = rec;
        p.sums.seconds = el;
        p.events = events;
        p.points = points;
        save(last.string(), epoch, best_score, p);
      }
      if (should_stop && should_stop()) return;
    }
    if (rec.steps == 0) break;
    rec.seconds = epoch_seconds();
    for (double* v : {&rec.loss, &rec.ce, &rec.frequency, &rec.lovasz, &rec.frequency_official})
      *v /= double(rec.steps);
    rec.events_per_s = events * cfg_.world_size / rec.seconds;
    rec.points_per_s = points * cfg_.world_size / rec.seconds;
    const bool last_epoch =
        epoch + 1 == cfg_.epochs || (cfg_.max_steps > 0 && global_step_ >= cfg_.max_steps);
    bool is_best = false;
    ValScores val;
    if (cfg_.eval_every > 0 && ((epoch + 1) % cfg_.eval_every == 0 || last_epoch) &&
        !impl_->val_refs.empty()) {
      val = validate();
      rec.val_sr = val.sr, rec.val_nr = val.nr, rec.val_da = val.da;
      if (val.metric(cfg_.best_by) > best_score) {
        best_score = val.metric(cfg_.best_by);
        is_best = true;
      }
    }
    if (main_rank) {
      json j{{"type", "epoch"},
             {"epoch", rec.epoch},
             {"step", global_step_},
             {"loss", rec.loss},
             {"ce", rec.ce},
             {"frequency", rec.frequency},
             {"frequency_official", rec.frequency_official},
             {"lovasz", rec.lovasz},
             {"seconds", rec.seconds},
             {"events_per_s", rec.events_per_s},
             {"points_per_s", rec.points_per_s},
             {"engine", to_string(inference_engine())},
             {"t_data", rec.t_data},
             {"t_forward", rec.t_forward},
             {"t_backward", rec.t_backward},
             {"t_optim", rec.t_optim},
             {"peak_rss_mib", peak_rss_mib()},
             {"huge_pages", huge_page_tunable_set()},
             {"anon_huge_mib", anon_huge_mib()}};
      if (impl_->cache) {
        j["cache_mib"] = double(impl_->cache->bytes()) / (1 << 20);
        j["cache_hits"] = impl_->cache->hits();
        j["cache_misses"] = impl_->cache->misses();
      }
      // The calibrated operating point (TrainConfig::best_by), null without one.
      const ThresholdScores* calibrated = val.chosen ? &val.thresholds[*val.chosen] : nullptr;
      if (rec.val_da) {
        j["val_sr"] = *rec.val_sr;
        j["val_nr"] = *rec.val_nr;
        j["val_da"] = *rec.val_da;
        if (calibrated) {
          j["val_threshold"] = calibrated->threshold;
          j["val_threshold_rule"] = to_string(cfg_.val_threshold_rule);
          j["val_calibrated_sr"] = calibrated->mean.sr;
          j["val_calibrated_nr"] = calibrated->mean.nr;
          j["val_calibrated_da"] = calibrated->mean.da;
          if (!calibrated->dry_sr.empty()) j["val_dry_sr"] = calibrated->dry_sr;
        }
      }
      impl_->log << j.dump() << "\n";
      impl_->log.flush();
      if (cfg_.progress && on_progress)
        on_progress(fmt::format(
            "epoch {} done: loss {:.4f} {:.0f} ev/s{}{}{}\n", rec.epoch, rec.loss, rec.events_per_s,
            rec.val_da ? fmt::format(" val (pooled, argmax) SR {:.3f} NR {:.3f} DA {:.3f}",
                                     *rec.val_sr, *rec.val_nr, *rec.val_da)
                       : "",
            // The figure best_by "calibrated_da" keeps the best checkpoint by.
            calibrated
                ? fmt::format(
                      "; calibrated (mean of {} val roots, SR >= {}): DA {:.3f} at "
                      "threshold {}{}",
                      calibrated->per_set.size(), cfg_.val_min_sr, calibrated->mean.da,
                      calibrated->threshold,
                      cfg_.val_threshold_rule == ThresholdRule::Adaptive ? " (adaptive)" : "")
                : "",
            is_best ? " (best so far: model_best.pth)" : ""));
      save(last.string(), epoch + 1, best_score);
      if (is_best)
        fs::copy_file(last, out / "model" / "model_best.pth", fs::copy_options::overwrite_existing);
      plot_curves(out / "log.jsonl", out / "curves.png");
    }
    if (impl_->dp) impl_->dp->barrier();
    if (cfg_.max_steps > 0 && global_step_ >= cfg_.max_steps) break;
  }
}

}  // namespace premamba
