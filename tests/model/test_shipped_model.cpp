// The model that ships in models/ (the default of derain and eval): a checkpoint in the official
// layout that loads strictly into the network and is our own training, not the official weights.
#include <gtest/gtest.h>

#include "premamba/checkpoint.hpp"
#include "premamba/derainer.hpp"
#include "premamba/io.hpp"
#include "premamba/metrics.hpp"
#include "premamba/pre_mamba.hpp"
#include "test_support.hpp"

namespace premamba {
namespace {

TEST(ShippedModel, LoadsStrictlyAndIsOurOwn) {
  const std::string path = std::string(PREMAMBA_SOURCE_DIR) + "/models/premamba_sim.pth";
  const TrainingCheckpoint ck = load_training_checkpoint(path);
  EXPECT_GE(ck.epoch, 1);
  ASSERT_TRUE(ck.extra);  // written by premamba train (global step, config)
  EXPECT_GT(ck.extra->at("global_step")->as_int(), 0);
  EXPECT_NE(ck.extra->at("config")->as_str().find("train_roots"), std::string::npos);
  PreMamba m;
  load_into(*m, load_checkpoint(path));  // strict: every key, shape and dtype
  const Checkpoint official =
      load_checkpoint(testing::shared_dir() + "/weights/premamba_synthetic_official.pth");
  const torch::Tensor* w = official.find("seg_head.0.weight");
  ASSERT_NE(w, nullptr);
  EXPECT_FALSE(torch::allclose(*w, m->seg_head->weight.detach()));
  for (const auto& p : m->parameters()) EXPECT_TRUE(torch::isfinite(p).all().item<bool>());
}

/// The default Derainer (the shipped model, the CLI's defaults) over a whole recording:
/// the confusion against its labels, or (no labels) everything counted as background.
Confusion derain_with_the_shipped_model(const std::string& path) {
  const EventBuffer ev = read_events(path);
  Derainer d;  // default model, default options, as `premamba derain IN OUT`
  std::vector<int8_t> label;
  std::vector<uint8_t> removed;
  auto take = [&](const DerainedEvents& part) {
    for (size_t i = 0; i < part.size(); ++i) {
      label.push_back(part.events.has_labels() ? part.events.label[i] : kLabelBackground);
      removed.push_back(part.rain[i]);
    }
  };
  take(d.push(ev));
  take(d.finish());
  EXPECT_EQ(label.size(), ev.size());
  return confusion(label, removed);
}

// Quality floors of the shipped model, a little under what it measures (issue 33: the phase-3j
// model, results/general_phase3j/model_calibrated.pth, threshold 0.8 adaptive; on the shipped
// labelled sample SR 0.936, NR 0.900, DA 0.918). The previous default (SR 0.749, NR 0.688, DA 0.719
// here) fails these floors.
TEST(ShippedModel, KeepsItsMeasuredQuality) {
  const Score sample = official_score(derain_with_the_shipped_model(
      std::string(PREMAMBA_SOURCE_DIR) + "/samples/rainy_street_labelled.npz"));
  EXPECT_GE(sample.sr, 0.92);
  EXPECT_GE(sample.nr, 0.88);
  EXPECT_GE(sample.da, 0.90);
}

// The ship rule's first half (issue 33): a default never deletes a rain-free scene. It keeps
// >= 0.98 of every dry real recording in ../shared at its shipped threshold (the previous default
// kept 0.44 of evt3_1280x720 and 0.57 of evt3_pedestrians).
TEST(ShippedModel, KeepsEveryDryRecordingOfTheSharedData) {
  for (const char* name : {"dvxplorer_320x240.aedat4", "evt3_1280x720.raw", "evt3_pedestrians.raw",
                           "ncars_sample.dat"}) {
    const Confusion dry = derain_with_the_shipped_model(testing::real_data(name));
    ASSERT_EQ(dry.rain_kept + dry.rain_removed, 0u) << name;
    ASSERT_GT(dry.events(), 1000u) << name;
    EXPECT_GE(double(dry.bg_kept) / double(dry.events()), 0.98) << name;
  }
}

}  // namespace
}  // namespace premamba
