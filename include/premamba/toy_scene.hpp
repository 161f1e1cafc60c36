// A small procedural recording with labelled rain: moving bright and dark blocks (background
// events at their edges), falling rain streaks (ON at the head, OFF at the tail, label 1) and
// background activity noise (label 0). Deterministic for a seed. Used for the sample that ships
// in samples/ and for tests; the physically based simulator is `premamba simulate` (sim/).
#pragma once

#include <cstdint>

#include "premamba/events.hpp"

namespace premamba {

struct ToySceneOptions {
  Geometry geometry{346, 260};
  int64_t duration_us = 1000000;
  int blocks = 8;
  double rain_drops_per_s = 250;
  double noise_hz_per_pixel = 0.05;
  uint64_t seed = 1;
};

/// Time-sorted events with labels (0 background, 1 rain), t starting at 0.
EventBuffer toy_rain_scene(const ToySceneOptions& opt = {});

}  // namespace premamba
