// OneCycle schedule against torch's closed form, the JSON config and its overrides, the
// parameter groups and DropPath rates.
#include <gtest/gtest.h>

#include <cmath>

#include "premamba/train.hpp"

namespace premamba {
namespace {

TEST(OneCycle, FollowsTorchOneCycleLR) {
  // total 100, pct 0.05: warm-up phase ends at step 4 (float(0.05 * 100) - 1).
  const OneCycleSchedule s({4.8e-4, 4.8e-5}, 100, 0.05, 10, 1000);
  EXPECT_DOUBLE_EQ(s.lr(0, 0), 4.8e-5);   // initial = max / div
  EXPECT_DOUBLE_EQ(s.lr(4, 0), 4.8e-4);   // the peak
  EXPECT_DOUBLE_EQ(s.lr(0, 1), 4.8e-6);   // the block group
  EXPECT_DOUBLE_EQ(s.lr(99, 0), 4.8e-8);  // min = initial / final_div
  // Half-way through annealing: the mean of peak and minimum.
  EXPECT_NEAR(s.lr(4 + 95 / 2, 0),
              4.8e-8 + (4.8e-4 - 4.8e-8) / 2 * (std::cos(M_PI * 47.0 / 95) + 1), 1e-18);
  EXPECT_NEAR(s.lr(2, 0), 4.8e-4 + (4.8e-5 - 4.8e-4) / 2 * (std::cos(M_PI * 0.5) + 1), 1e-18);
  // beta1 cycles inversely: 0.95 -> 0.85 at the peak -> 0.95.
  EXPECT_DOUBLE_EQ(s.beta1(0), 0.95);
  EXPECT_DOUBLE_EQ(s.beta1(4), 0.85);
  EXPECT_DOUBLE_EQ(s.beta1(99), 0.95);
  for (int64_t k = 5; k < 99; ++k) EXPECT_LT(s.lr(k + 1, 0), s.lr(k, 0)) << k;
  EXPECT_THROW(OneCycleSchedule({1e-3}, 0), std::invalid_argument);
  // A warm-up shorter than one step is complete at once (torch would divide by zero).
  const OneCycleSchedule tiny({1e-3}, 3, 0.05);
  EXPECT_TRUE(std::isfinite(tiny.lr(0, 0)));
}

TEST(TrainConfig, JsonRoundTripAndOverrides) {
  TrainConfig c;
  c.train_roots = {"a", "b"};
  c.loss.lovasz_weight = 1;
  c.augment.point_max = 12345;
  const TrainConfig back = config_from_json(config_to_json(c), "mem");
  EXPECT_EQ(back.train_roots, c.train_roots);
  EXPECT_EQ(back.loss.lovasz_weight, 1);
  EXPECT_EQ(back.augment.point_max, 12345);
  EXPECT_EQ(config_to_json(back), config_to_json(c));
  // Defaults are the official synthetic config.
  const TrainConfig d;
  EXPECT_DOUBLE_EQ(d.lr, 4.8e-4);
  EXPECT_DOUBLE_EQ(d.weight_decay, 5e-3);
  EXPECT_EQ(d.batch_size, 6);
  EXPECT_DOUBLE_EQ(d.augment.crop_rate, 0.8);
  EXPECT_DOUBLE_EQ(d.augment.grid_size, 0.1);

  TrainConfig o;
  config_set(o, "loss.frequency_weight=0.5");
  config_set(o, "augment.point_max=2000");
  config_set(o, "train_roots=x,y");
  config_set(o, "loss.frequency=official");
  EXPECT_DOUBLE_EQ(o.loss.frequency_weight, 0.5);
  EXPECT_EQ(o.augment.point_max, 2000);
  EXPECT_EQ(o.train_roots, (std::vector<std::string>{"x", "y"}));
  EXPECT_EQ(o.loss.frequency, FrequencyMode::Official);
  EXPECT_EQ(o.loss.ce_balance, CeBalance::Points);  // the official loss by default
  config_set(o, "loss.ce_balance=sample");
  EXPECT_EQ(o.loss.ce_balance, CeBalance::Sample);
  EXPECT_EQ(config_from_json(config_to_json(o), "g.json").loss.ce_balance, CeBalance::Sample);
  EXPECT_EQ(o.augment.dry_p, 0);  // no rain-free sample by default (the official data has none)
  config_set(o, "augment.dry_p=0.25");
  EXPECT_DOUBLE_EQ(config_from_json(config_to_json(o), "g.json").augment.dry_p, 0.25);
  // A root's own dry share; the other roots keep augment.dry_p.
  EXPECT_TRUE(o.dry_p_by_root.empty());
  config_set(o, "dry_p_by_root={\"y\": 0.75}");
  const TrainConfig by_root = config_from_json(config_to_json(o), "g.json");
  EXPECT_EQ(by_root.dry_p_by_root, (std::map<std::string, double>{{"y", 0.75}}));
  EXPECT_DOUBLE_EQ(augment_for_root(by_root, "y").dry_p, 0.75);
  EXPECT_DOUBLE_EQ(augment_for_root(by_root, "x").dry_p, 0.25);
  EXPECT_EQ(augment_for_root(by_root, "y").point_max, 2000);
  EXPECT_THROW(config_set(o, "loss.nope=1"), std::invalid_argument);
  EXPECT_THROW(config_set(o, "batch_size"), std::invalid_argument);
  EXPECT_THROW(config_from_json("{\"epochs\": \"many\"}", "f.json"), std::invalid_argument);
  EXPECT_THROW(config_from_json("{\"unknown\": 1}", "f.json"), std::invalid_argument);
  EXPECT_EQ(config_from_json("{\"best_by\": \"calibrated_da\"}", "f.json").best_by,
            "calibrated_da");
  const TrainConfig adaptive = config_from_json("{\"val_threshold_rule\": \"adaptive\"}", "f.json");
  EXPECT_EQ(adaptive.val_threshold_rule, ThresholdRule::Adaptive);
  EXPECT_EQ(config_from_json(config_to_json(adaptive), "g.json").val_threshold_rule,
            ThresholdRule::Adaptive);
  EXPECT_EQ(TrainConfig{}.val_threshold_rule, ThresholdRule::Fixed);
  for (const char* bad :
       {"{\"best_by\": \"loss\"}", "{\"val_min_sr\": 1.5}",
        "{\"val_threshold_rule\": \"sometimes\"}", "{\"loss\": {\"ce_balance\": \"classes\"}}",
        "{\"augment\": {\"dry_p\": 1.5}}", "{\"dry_p_by_root\": {\"z\": 0.5}}",
        "{\"train_roots\": [\"z\"], \"dry_p_by_root\": {\"z\": -0.5}}"}) {
    try {
      config_from_json(bad, "f.json");
      ADD_FAILURE() << bad << " accepted";
    } catch (const std::invalid_argument& e) {
      const std::string what = e.what();
      EXPECT_TRUE(what.find("f.json") != std::string::npos &&
                  (what.find("best_by 'loss'") != std::string::npos ||
                   what.find("val_min_sr 1.5") != std::string::npos ||
                   what.find("val_threshold_rule 'sometimes'") != std::string::npos ||
                   what.find("loss: ce_balance 'classes'") != std::string::npos ||
                   what.find("augment: dry_p 1.5") != std::string::npos ||
                   what.find("dry_p_by_root: 'z' is not one of train_roots") != std::string::npos ||
                   what.find("dry_p_by_root: 'z': -0.5 is not a share") != std::string::npos))
          << what;
    }
  }
  EXPECT_THROW(config_from_json("{\"epochs\": ", "f.json"), std::invalid_argument);
  EXPECT_THROW(config_from_json("{\"world_size\": 4, \"batch_size\": 6}", "f.json"),
               std::invalid_argument);
  try {
    config_from_json("{\"loss\": {\"frequency\": \"fft\"}}", "f.json");
    FAIL();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("fft"), std::string::npos) << e.what();
  }
}

TEST(TrainModel, OfficialParameterGroupsAndDropPath) {
  PreMamba m;
  const ParamGroups g = official_param_groups(*m);
  ASSERT_FALSE(g.names[0].empty());
  ASSERT_FALSE(g.names[1].empty());
  for (const auto& n : g.names[1]) EXPECT_NE(n.find("block"), std::string::npos) << n;
  for (const auto& n : g.names[0]) EXPECT_EQ(n.find("block"), std::string::npos) << n;
  EXPECT_EQ(g.params[0].size() + g.params[1].size(), m->parameters().size());
  set_drop_path(m, 0.3);
  EXPECT_DOUBLE_EQ(m->enc0[0]->drop_path, 0.0);
  EXPECT_NEAR(m->enc0[1]->drop_path, 0.06, 1e-12);
  EXPECT_NEAR(m->enc1[3]->drop_path, 0.3, 1e-12);
  EXPECT_NEAR(m->dec0[0]->drop_path, 0.3, 1e-12);  // reversed within the decoder stage
  EXPECT_DOUBLE_EQ(m->dec0[1]->drop_path, 0.0);
}

}  // namespace
}  // namespace premamba
