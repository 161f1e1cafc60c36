// The threshold rules (threshold.hpp): the fixed one, and the adaptive one's floor, mean and cap.
#include <gtest/gtest.h>

#include <vector>

#include "premamba/error.hpp"
#include "premamba/threshold.hpp"

using namespace premamba;

TEST(ThresholdRule, TheAdaptiveCutIsTheWindowsMeanBetweenTheFloorAndTheCap) {
  const std::vector<float> rare = {0.0f, 0.1f, 0.2f, 0.1f};   // mean 0.1
  const std::vector<float> rainy = {0.9f, 0.5f, 0.7f, 0.3f};  // mean 0.6
  const std::vector<float> all_rain(8, 1.0f);                 // mean 1
  EXPECT_EQ(window_threshold(ThresholdRule::Fixed, 0.4, rainy.data(), rainy.size()), 0.4);
  EXPECT_EQ(window_threshold(ThresholdRule::Adaptive, 0.4, rare.data(), rare.size()), 0.4);
  EXPECT_NEAR(window_threshold(ThresholdRule::Adaptive, 0.4, rainy.data(), rainy.size()), 0.6,
              1e-7);
  EXPECT_NEAR(window_threshold(ThresholdRule::Adaptive, 0.05, rare.data(), rare.size()), 0.1, 1e-7);
  // Capped: a window that is all rain stays removable (1 > 0.9).
  EXPECT_EQ(window_threshold(ThresholdRule::Adaptive, 0.4, all_rain.data(), all_rain.size()),
            kAdaptiveThresholdCap);
  // A floor above the cap is kept; an empty window has the floor.
  EXPECT_EQ(window_threshold(ThresholdRule::Adaptive, 0.95, all_rain.data(), all_rain.size()),
            0.95);
  EXPECT_EQ(window_threshold(ThresholdRule::Adaptive, 0.3, nullptr, 0), 0.3);
}

TEST(ThresholdRule, NamesRoundTripAndAnUnknownOneIsAnOptionError) {
  for (const ThresholdRule r : {ThresholdRule::Fixed, ThresholdRule::Adaptive})
    EXPECT_EQ(parse_threshold_rule(to_string(r)), r);
  try {
    parse_threshold_rule("sometimes");
    FAIL() << "no error";
  } catch (const OptionError& e) {
    EXPECT_EQ(e.option(), "threshold_rule");
    EXPECT_NE(std::string(e.what()).find("'sometimes'"), std::string::npos) << e.what();
  }
}
