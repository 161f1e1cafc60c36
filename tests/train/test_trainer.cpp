// The trainer on a small generated EventRain layout: the loss falls, checkpoints have the
// official layout (and pass the stdlib torch.load checker), --resume is bit-exact, two Gloo
// ranks take the same step as one process holding both shards.
#include <arpa/inet.h>
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>
#include <nlohmann/json.hpp>

#include <filesystem>
#include <fstream>
#include <thread>

#include "premamba/checkpoint.hpp"
#include "premamba/engine.hpp"
#include "premamba/eventrain.hpp"
#include "premamba/io.hpp"
#include "premamba/pickle_value.hpp"
#include "premamba/train.hpp"
#include "test_support.hpp"

namespace premamba {
namespace {

using testing::CmdResult;
using testing::run_cli;
using testing::TempDir;
namespace fs = std::filesystem;

// Window i of a 64x48 scene: a moving vertical edge (background) plus falling two-pixel-wide
// streaks (rain), as the synthetic layout stores them (merge_data + raw_data).
void write_dataset(const fs::path& root, int windows) {
  const fs::path syn = root / "sythetic";
  fs::create_directories(syn / "merge_data" / "10mm");
  fs::create_directories(syn / "raw_data");
  std::mt19937_64 rng(42);
  for (int w = 0; w < windows; ++w) {
    EventBuffer clean, merged;
    clean.geometry = merged.geometry = Geometry{64, 48};
    const int64_t t0 = int64_t(w) * 100000;
    for (int k = 0; k < 300; ++k) {
      const int64_t t = t0 + k * 330;
      const uint16_t x = uint16_t((w * 7 + k / 10) % 64), y = uint16_t(rng() % 48);
      clean.push_back(x, y, t, uint8_t(k % 2));
    }
    merged = clean;
    for (int s = 0; s < 6; ++s) {
      const uint16_t x = uint16_t(rng() % 62);
      const int64_t ts = t0 + int64_t(rng() % 80000);
      for (int j = 0; j < 12; ++j)
        for (int dx = 0; dx < 2; ++dx)
          merged.push_back(uint16_t(x + dx), uint16_t(j * 4), ts + 17 + j * 50, 1);
    }
    char name[32];
    std::snprintf(name, sizeof name, "%010d.npz", w);
    write_events((syn / "raw_data" / name).string(), clean);
    write_events((syn / "merge_data" / "10mm" / name).string(), merged);
  }
}

TrainConfig small_config(const fs::path& data, const fs::path& out) {
  TrainConfig c;
  c.train_roots = {data.string()};
  c.val_roots = {data.string()};
  c.train_split = c.val_split = "all";
  c.batch_size = 2;
  c.epochs = 2;
  c.max_val_samples = 2;
  c.out_dir = out.string();
  c.progress = false;
  return c;
}

// Equal state dicts (parameters only with `params_only`: BatchNorm running statistics are per
// rank in data-parallel training, as in DDP without SyncBN).
bool same_state(const std::string& a, const std::string& b, double tol, std::string* why,
                bool params_only = false) {
  const Checkpoint ca = load_checkpoint(a), cb = load_checkpoint(b);
  if (ca.state_dict.size() != cb.state_dict.size()) return false;
  for (size_t i = 0; i < ca.state_dict.size(); ++i) {
    const std::string& key = ca.state_dict[i].first;
    if (params_only && (key.find("running_") != std::string::npos ||
                        key.find("num_batches_tracked") != std::string::npos))
      continue;
    const torch::Tensor x = ca.state_dict[i].second.to(torch::kFloat64);
    const torch::Tensor y = cb.state_dict[i].second.to(torch::kFloat64);
    const bool ok = tol == 0 ? torch::equal(x, y) : torch::allclose(x, y, tol, tol);
    if (!ok) {
      *why = ca.state_dict[i].first + " differs by " +
             std::to_string((x - y).abs().max().item<double>());
      return false;
    }
  }
  return true;
}

TEST(Trainer, LossFallsOnAFixedBatch) {
  TempDir dir;
  write_dataset(dir.path() / "data", 4);
  TrainConfig c = small_config(dir.path() / "data", dir.path() / "out");
  c.drop_path = 0;
  c.stdf_dropout = 0;
  c.lr = 2e-3;
  c.block_lr_scale = 1;
  c.epochs = 30;  // a long schedule: the first steps are in warm-up
  Trainer t(c);
  EventRainDataset ds((dir.path() / "data").string(), "all");
  AugmentOptions val;
  val.augment = false;
  std::mt19937_64 rng(1);
  const TrainBatch b = collate({make_train_sample(ds.load_sample(2), val, rng),
                                make_train_sample(ds.load_sample(3), val, rng)});
  double first = 0, last = 0;
  for (int k = 0; k < 25; ++k) {
    const LossTerms l = t.step({b});
    ASSERT_TRUE(std::isfinite(l.total.item<double>()));
    if (k == 0) first = l.ce;
    last = l.ce;
  }
  EXPECT_LT(last, 0.7 * first) << "first " << first << " last " << last;
  EXPECT_EQ(t.global_step(), 25);
}

TEST(Trainer, CheckpointsHaveTheOfficialLayoutAndResumeIsBitExact) {
  TempDir dir;
  write_dataset(dir.path() / "data", 6);
  // A: two epochs straight. B: the first epoch, then --resume for the second.
  TrainConfig a = small_config(dir.path() / "data", dir.path() / "a");
  Trainer(a).run();
  TrainConfig b = small_config(dir.path() / "data", dir.path() / "b");
  b.max_steps = 3;  // 6 windows / batch 2 = 3 steps per epoch
  Trainer(b).run();
  const std::string b_last = (dir.path() / "b" / "model" / "model_last.pth").string();
  EXPECT_EQ(load_checkpoint(b_last).epoch, 1);
  b.max_steps = 0;
  b.resume = true;
  Trainer(b).run();
  const std::string a_last = (dir.path() / "a" / "model" / "model_last.pth").string();
  std::string why;
  EXPECT_TRUE(same_state(a_last, b_last, 0, &why)) << why;

  // The official layout: module. keys, epoch, AdamW groups (block at the scaled lr), OneCycle.
  const TrainingCheckpoint ck = load_training_checkpoint(a_last);
  EXPECT_EQ(ck.epoch, 2);
  ASSERT_TRUE(ck.root->get("state_dict"));
  EXPECT_TRUE(ck.root->at("state_dict")->get("module.seg_head.0.weight"));
  const auto groups = ck.optimizer->at("param_groups");
  ASSERT_EQ(groups->size(), 2u);
  EXPECT_NEAR(groups->items[1]->at("max_lr")->as_float(),
              0.1 * groups->items[0]->at("max_lr")->as_float(), 1e-15);
  EXPECT_EQ(ck.scheduler->at("total_steps")->as_int(), 6);
  EXPECT_EQ(ck.scheduler->at("last_epoch")->as_int(), 6);
  const auto st = ck.optimizer->at("state")->get(int64_t(0));
  ASSERT_TRUE(st);
  EXPECT_EQ(st->at("step")->as_float(), 6.0);
  EXPECT_TRUE(fs::exists(dir.path() / "a" / "model" / "model_best.pth"));
  EXPECT_TRUE(fs::exists(dir.path() / "a" / "curves.png"));
  // log.jsonl: 6 step lines and 2 epoch lines; B's resumed log has the same count.
  for (const char* run : {"a", "b"}) {
    std::ifstream f(dir.path() / run / "log.jsonl");
    int steps = 0, epochs = 0;
    for (std::string line; std::getline(f, line);) {
      steps += line.find("\"type\":\"step\"") != std::string::npos;
      epochs += line.find("\"type\":\"epoch\"") != std::string::npos;
    }
    EXPECT_EQ(steps, 6) << run;
    EXPECT_EQ(epochs, 2) << run;
  }
  if (std::system("python3 --version > /dev/null 2>&1") == 0) {
    const std::string cmd = "python3 " + std::string(PREMAMBA_SOURCE_DIR) +
                            "/scripts/check_pth.py --strict " + a_last + " > /dev/null 2>&1";
    EXPECT_EQ(std::system(cmd.c_str()), 0) << cmd;
  }
}

// Issue 12: a run stopped inside an epoch resumes from its last checkpoint_steps checkpoint and
// ends bit-exact with one that never stopped; the steps logged after that checkpoint (run again
// on resume) are logged once, and the resumed epoch's record equals the uninterrupted one.
TEST(Trainer, ResumeInsideAnEpochIsBitExact) {
  TempDir dir;
  write_dataset(dir.path() / "data", 6);
  TrainConfig a = small_config(dir.path() / "data", dir.path() / "a");
  Trainer(a).run();
  TrainConfig b = small_config(dir.path() / "data", dir.path() / "b");
  b.checkpoint_steps = 2;  // steps 2 (epoch 1) and 4 (epoch 2, iteration 1 of 3)
  {
    Trainer t(b);
    t.should_stop = [&t] { return t.global_step() == 5; };  // stopped after step 5
    t.run();
  }
  const std::string b_last = (dir.path() / "b" / "model" / "model_last.pth").string();
  {
    Trainer probe(b);
    probe.load(b_last);
    EXPECT_EQ(probe.global_step(), 4);
    EXPECT_EQ(probe.resume_point().next_it, 1);
    EXPECT_EQ(probe.resume_point().sums.steps, 1);
  }
  b.resume = true;
  Trainer(b).run();
  const std::string a_last = (dir.path() / "a" / "model" / "model_last.pth").string();
  std::string why;
  EXPECT_TRUE(same_state(a_last, b_last, 0, &why)) << why;
  EXPECT_EQ(load_checkpoint(b_last).epoch, 2);
  std::vector<nlohmann::json> lines[2];
  for (int r = 0; r < 2; ++r) {
    std::ifstream f(dir.path() / (r ? "b" : "a") / "log.jsonl");
    for (std::string line; std::getline(f, line);) lines[r].push_back(nlohmann::json::parse(line));
  }
  ASSERT_EQ(lines[0].size(), lines[1].size());  // 6 steps and 2 epochs each, step 5 once
  for (size_t i = 0; i < lines[0].size(); ++i) {
    EXPECT_EQ(lines[0][i]["type"], lines[1][i]["type"]) << i;
    EXPECT_EQ(lines[0][i]["step"], lines[1][i]["step"]) << i;
    EXPECT_EQ(lines[0][i]["loss"].get<double>(), lines[1][i]["loss"].get<double>()) << i;
  }
}

int free_port() {
  const int s = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ::bind(s, reinterpret_cast<sockaddr*>(&addr), sizeof addr);
  socklen_t len = sizeof addr;
  ::getsockname(s, reinterpret_cast<sockaddr*>(&addr), &len);
  const int port = ntohs(addr.sin_port);
  ::close(s);
  return port;
}

TEST(Trainer, TwoGlooRanksTakeTheSingleProcessStep) {
  TempDir dir;
  write_dataset(dir.path() / "data", 4);
  const std::string data = (dir.path() / "data").string();
  const std::string common =
      "--threads 1 train --data " + data +
      " --split all --batch-size 4 --epochs 1 --max-steps 1 --eval-every 0 -q "
      "--out ";
  const CmdResult single = run_cli(common + (dir.path() / "single").string() + " --accumulate 2");
  ASSERT_EQ(single.code, 0) << single.out;
#if defined(__GLIBC__) && defined(__linux__)
  {  // `train` restarts itself on huge pages (restart_with_huge_pages), and says so
    std::ifstream log(dir.path() / "single" / "log.jsonl");
    std::string line;
    int epochs = 0;
    while (std::getline(log, line)) {
      const nlohmann::json j = nlohmann::json::parse(line);
      if (j["type"] != "epoch") continue;
      ++epochs;
      EXPECT_EQ(j.value("huge_pages", false), true) << line;
    }
    EXPECT_EQ(epochs, 1);
  }
#endif
  const std::string master = "127.0.0.1:" + std::to_string(free_port());
  CmdResult r0, r1;
  std::thread t0([&] {
    r0 = run_cli(common + (dir.path() / "dist").string() + " --world-size 2 --rank 0 --master " +
                 master);
  });
  std::thread t1([&] {
    r1 = run_cli(common + (dir.path() / "dist1").string() + " --world-size 2 --rank 1 --master " +
                 master);
  });
  t0.join();
  t1.join();
  ASSERT_EQ(r0.code, 0) << r0.out;
  ASSERT_EQ(r1.code, 0) << r1.out;
  std::string why;
  EXPECT_TRUE(same_state((dir.path() / "single" / "model" / "model_last.pth").string(),
                         (dir.path() / "dist" / "model" / "model_last.pth").string(), 1e-5, &why,
                         true))
      << why;
  // And the step did change the parameters.
  Trainer fresh(small_config(dir.path() / "data", dir.path() / "unused"));
  const Checkpoint stepped =
      load_checkpoint((dir.path() / "single" / "model" / "model_last.pth").string());
  const torch::Tensor* w = stepped.find("seg_head.0.weight");
  ASSERT_NE(w, nullptr);
  EXPECT_FALSE(torch::equal(*w, fresh.model()->seg_head->weight.detach()));
}

TEST(Trainer, FinetuneStartsFromTheOfficialWeights) {
  TempDir dir;
  write_dataset(dir.path() / "data", 2);
  TrainConfig c = small_config(dir.path() / "data", dir.path() / "out");
  c.finetune = testing::shared_dir() + "/weights/premamba_synthetic_official.pth";
  Trainer t(c);
  const Checkpoint ck = load_checkpoint(c.finetune);
  size_t checked = 0;
  for (const auto& item : t.model()->named_parameters()) {
    const torch::Tensor* w = ck.find(item.key());
    ASSERT_NE(w, nullptr) << item.key();
    EXPECT_TRUE(torch::equal(*w, item.value().detach())) << item.key();
    ++checked;
  }
  EXPECT_EQ(checked, t.model()->parameters().size());
}

// Validation scores the rain probability at every calibration threshold from the same pass: the
// 0.5 row is the argmax, SR rises and NR falls with the threshold, and the chosen row is the one
// `premamba calibrate` would choose. best_by calibrated_da on a --resume re-scores model_best.pth
// (from a run that kept the best by DA at 0.5) and the new rule is recorded.
TEST(Trainer, CalibratedValidationAndBestByOnResume) {
  TempDir dir;
  write_dataset(dir.path() / "data", 6);
  TrainConfig c = small_config(dir.path() / "data", dir.path() / "out");
  c.max_val_samples = 6;
  c.epochs = 2;
  c.max_steps = 3;  // the first epoch
  Trainer(c).run();
  const fs::path best = dir.path() / "out" / "model" / "model_best.pth";
  ASSERT_TRUE(fs::exists(best));
  {
    // Two val roots (the same data twice): one score per root, the roots averaged.
    TrainConfig two = c;
    two.val_roots = {c.val_roots[0], c.val_roots[0]};
    two.max_val_samples = 0;
    Trainer t(two);
    const ValScores v = t.validate_checkpoint(best.string());
    ASSERT_EQ(v.thresholds.size(), calibration_thresholds().size());
    for (size_t k = 0; k < v.thresholds.size(); ++k) {
      const ThresholdScores& r = v.thresholds[k];
      ASSERT_EQ(r.per_set.size(), 2u);
      // (The roots' samples draw their own val randomness, so the two differ a little.)
      EXPECT_NEAR(r.per_set[0].da, r.per_set[1].da, 0.05);
      EXPECT_NEAR(r.mean.da, (r.per_set[0].da + r.per_set[1].da) / 2, 1e-12);
      EXPECT_NEAR(r.mean.sr, (r.per_set[0].sr + r.per_set[1].sr) / 2, 1e-12);
      if (k == 0) continue;  // SR rises and NR falls with the threshold
      EXPECT_GE(r.mean.sr, v.thresholds[k - 1].mean.sr);
      EXPECT_LE(r.mean.nr, v.thresholds[k - 1].mean.nr);
    }
    EXPECT_EQ(v.chosen, choose_threshold(v.thresholds, two.val_min_sr));
    EXPECT_EQ(v.metric("da"), v.da);
    EXPECT_EQ(v.metric("calibrated_da"), v.chosen ? v.thresholds[*v.chosen].mean.da : -1.0);
    // The adaptive rule on the same samples only raises each window's cut: SR never lower, NR
    // never higher, and the same scores from 0.9 up (its cap); the argmax figures unchanged.
    TrainConfig adaptive = two;
    adaptive.val_threshold_rule = ThresholdRule::Adaptive;
    EXPECT_EQ(best_rule(adaptive), best_rule(two));  // best by DA at 0.5: the rule plays no part
    TrainConfig calibrated = two;
    calibrated.best_by = "calibrated_da";
    adaptive.best_by = "calibrated_da";
    EXPECT_NE(best_rule(adaptive), best_rule(calibrated));  // a resume re-scores model_best.pth
    const ValScores a = Trainer(adaptive).validate_checkpoint(best.string());
    ASSERT_EQ(a.thresholds.size(), v.thresholds.size());
    EXPECT_EQ(a.da, v.da);
    bool raised = false;
    for (size_t k = 0; k < a.thresholds.size(); ++k) {
      const Score &fa = a.thresholds[k].mean, &fv = v.thresholds[k].mean;
      EXPECT_GE(fa.sr, fv.sr - 1e-12);
      EXPECT_LE(fa.nr, fv.nr + 1e-12);
      raised = raised || fa.sr > fv.sr;
      if (a.thresholds[k].threshold >= kAdaptiveThresholdCap) {
        EXPECT_DOUBLE_EQ(fa.da, fv.da);
      }
    }
    EXPECT_TRUE(raised) << "no window's cut rose above a low threshold";
    EXPECT_EQ(a.chosen, choose_threshold(a.thresholds, adaptive.val_min_sr));
  }
  {
    // One sample: its own score is the pooled one, and the 0.5 row is the argmax.
    TrainConfig one = c;
    one.max_val_samples = 1;
    Trainer t(one);
    const ValScores v = t.validate_checkpoint(best.string());
    const auto half = std::find_if(v.thresholds.begin(), v.thresholds.end(),
                                   [](const ThresholdScores& r) { return r.threshold == 0.5; });
    ASSERT_NE(half, v.thresholds.end());
    EXPECT_NEAR(half->mean.sr, v.sr, 1e-9);
    EXPECT_NEAR(half->mean.nr, v.nr, 1e-9);
  }
  c.best_by = "calibrated_da";
  c.val_min_sr = 0;  // every threshold qualifies: a calibrated point always exists
  double rescored = 0;
  {
    Trainer t(c);
    rescored = t.validate_checkpoint(best.string()).metric("calibrated_da");
  }
  EXPECT_GE(rescored, 0);
  const std::string val_rule =
      fmt::format("; val {} (split {}, max_val_samples 6)", c.val_roots[0], c.val_split);
  EXPECT_EQ(load_training_checkpoint(best.string()).extra->at("best_by")->as_str(),
            "da" + val_rule);
  {
    // Other val data make another rule (their figures are not comparable): re-scored on resume.
    TrainConfig more = c;
    more.val_roots.push_back(c.val_roots[0]);
    EXPECT_NE(best_rule(more), best_rule(c));
    more = c;
    more.max_val_samples = 5;
    EXPECT_NE(best_rule(more), best_rule(c));
  }
  c.max_steps = 0;
  c.resume = true;
  Trainer(c).run();
  // The second epoch's record carries the calibrated point; model_last's best is the larger of
  // the re-scored first epoch and the second, by the new rule, and says so.
  std::ifstream log(dir.path() / "out" / "log.jsonl");
  nlohmann::json second;
  for (std::string line; std::getline(log, line);) {
    const auto j = nlohmann::json::parse(line);
    if (j["type"] == "epoch") second = j;
  }
  ASSERT_EQ(second["epoch"], 2);
  ASSERT_TRUE(second.contains("val_calibrated_da")) << second.dump();
  EXPECT_TRUE(second.contains("val_threshold"));
  const TrainingCheckpoint last =
      load_training_checkpoint((dir.path() / "out" / "model" / "model_last.pth").string());
  EXPECT_EQ(last.extra->at("best_by")->as_str(),
            "calibrated_da, SR >= 0, per-root means" + val_rule);
  EXPECT_NEAR(last.best_metric_value, std::max(rescored, second["val_calibrated_da"].get<double>()),
              1e-12);
}

// val_dry: rain-free recordings bound the calibrated choice as `premamba calibrate --dry` does.
// Every threshold row carries each recording's share of points kept, which rises with the
// threshold; no row below the dry floor is chosen; the rule names the recordings; a recording
// with rain is refused by name. Breaks it catches: the floor not passed to choose_threshold (a
// row below it chosen at floor 1), kept and removed swapped (the share falls with the threshold).
TEST(Trainer, DryRecordingsBoundTheCalibratedChoice) {
  TempDir dir;
  write_dataset(dir.path() / "data", 6);
  // The dry recording: the background windows of the data set, 0.6 s rain-free.
  EventBuffer dry;
  dry.geometry = Geometry{64, 48};
  for (int w = 0; w < 6; ++w) {
    char name[32];
    std::snprintf(name, sizeof name, "%010d.npz", w);
    const EventBuffer e =
        read_events((dir.path() / "data" / "sythetic" / "raw_data" / name).string());
    for (size_t i = 0; i < e.size(); ++i) dry.push_back(e.x[i], e.y[i], e.t[i], e.p[i]);
  }
  const fs::path dry_path = dir.path() / "dry.npz";
  write_events(dry_path.string(), dry);
  TrainConfig c = small_config(dir.path() / "data", dir.path() / "out");
  c.max_steps = 2;
  c.epochs = 1;
  Trainer(c).run();
  const std::string best = (dir.path() / "out" / "model" / "model_best.pth").string();
  c.best_by = "calibrated_da";
  c.val_min_sr = 0;
  c.val_dry = {dry_path.string()};
  c.val_dry_windows = 0;  // all 6 windows
  bool some_below_one = false;
  for (const double floor : {0.0, 1.0}) {
    c.val_dry_min_sr = floor;
    Trainer t(c);
    const ValScores v = t.validate_checkpoint(best);
    ASSERT_EQ(v.thresholds.size(), calibration_thresholds().size());
    for (size_t k = 0; k < v.thresholds.size(); ++k) {
      const ThresholdScores& r = v.thresholds[k];
      ASSERT_EQ(r.dry_sr.size(), 1u);
      EXPECT_GE(r.dry_sr[0], 0.0);
      EXPECT_LE(r.dry_sr[0], 1.0);
      if (k > 0) EXPECT_GE(r.dry_sr[0], v.thresholds[k - 1].dry_sr[0]) << r.threshold;
      if (r.dry_sr[0] < floor) EXPECT_NE(v.chosen, std::optional<size_t>(k)) << r.threshold;
      some_below_one |= r.dry_sr[0] < 1.0;
    }
    EXPECT_EQ(v.chosen, choose_threshold(v.thresholds, c.val_min_sr, floor));
    if (floor == 0.0) EXPECT_TRUE(v.chosen.has_value());  // every row qualifies
  }
  EXPECT_TRUE(some_below_one) << "the 2-step model removes no dry point at any threshold";
  EXPECT_NE(best_rule(c).find("dry SR >= 1 on " + dry_path.string()), std::string::npos)
      << best_rule(c);
  // A recording with rain in it is not dry.
  EventBuffer rainy = dry;
  rainy.label.assign(rainy.size(), kLabelBackground);
  rainy.label[3] = kLabelRain;
  const fs::path rainy_path = dir.path() / "rainy.npz";
  write_events(rainy_path.string(), rainy);
  c.val_dry = {rainy_path.string()};
  try {
    Trainer bad(c);
    ADD_FAILURE() << "a rainy val_dry recording was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find(rainy_path.string() + ": event 3 is labelled rain"),
              std::string::npos)
        << e.what();
  }
}

// The fused MS3M (the default engine) and the reference modules train alike: the same losses
// step by step from one seed, to float32 summation order (issue 32: within 1e-4 relative), and
// every step line says how long its phases took. Breaks it catches: a fused gradient that is
// wrong (the losses part after the first step) or a path that ignores --engine (equal bits).
TEST(Trainer, FusedAndReferenceEnginesTrainAlike) {
  TempDir dir;
  write_dataset(dir.path() / "data", 6);
  std::vector<double> losses[2];
  for (int e = 0; e < 2; ++e) {
    const InferenceEngine before = inference_engine();
    set_inference_engine(e ? InferenceEngine::fast : InferenceEngine::reference);
    TrainConfig c = small_config(dir.path() / "data", dir.path() / (e ? "fast" : "ref"));
    c.epochs = 2;
    c.eval_every = 0;
    Trainer(c).run();
    set_inference_engine(before);
    std::ifstream log(dir.path() / (e ? "fast" : "ref") / "log.jsonl");
    for (std::string line; std::getline(log, line);) {
      const auto j = nlohmann::json::parse(line);
      if (j["type"] == "epoch") {
        EXPECT_EQ(j["engine"], e ? "fast" : "reference");
        continue;
      }
      losses[e].push_back(j["loss"].get<double>());
      for (const char* k : {"t_data", "t_forward", "t_backward", "t_optim"}) {
        ASSERT_TRUE(j.contains(k)) << k;
        EXPECT_GE(j[k].get<double>(), 0.0) << k;
      }
      EXPECT_GT(j["t_forward"].get<double>() + j["t_backward"].get<double>(), 0.0);
    }
  }
  ASSERT_EQ(losses[0].size(), 6u);
  ASSERT_EQ(losses[1].size(), losses[0].size());
  bool any_differs = false;
  for (size_t i = 0; i < losses[0].size(); ++i) {
    EXPECT_NEAR(losses[1][i], losses[0][i], 1e-4 * std::abs(losses[0][i])) << "step " << i + 1;
    any_differs |= losses[1][i] != losses[0][i];
  }
  EXPECT_TRUE(any_differs) << "both runs took the same path";
}

TEST(Trainer, BadDataGivesClearErrors) {
  TempDir dir;
  TrainConfig c = small_config(dir.path() / "nowhere", dir.path() / "out");
  EXPECT_THROW(Trainer{c}, std::invalid_argument);
  write_dataset(dir.path() / "data", 1);
  c = small_config(dir.path() / "data", dir.path() / "out");
  c.batch_size = 4;  // one window cannot fill a batch of 4
  try {
    Trainer t(c);
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("batch"), std::string::npos) << e.what();
  }
  const CmdResult r =
      run_cli("train --data " + (dir.path() / "data").string() +
              " --split all --batch-size 1 --resume -q --out " + (dir.path() / "empty").string());
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.out.find("model_last.pth"), std::string::npos) << r.out;
}

}  // namespace
}  // namespace premamba
