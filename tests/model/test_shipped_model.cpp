// The model that ships in models/ (the default of derain and eval): a checkpoint in the official
// layout that loads strictly into the network and is our own training, not the official weights.
#include <gtest/gtest.h>

#include "premamba/checkpoint.hpp"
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

}  // namespace
}  // namespace premamba
