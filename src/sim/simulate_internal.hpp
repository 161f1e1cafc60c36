// Pieces shared by the two simulations of sim.hpp: over a video (simulate.cpp) and over real
// recordings (background.cpp).
#pragma once

#include <algorithm>
#include <cstdint>

#include "premamba/events.hpp"
#include "premamba/sim.hpp"

namespace premamba::sim::detail {

/// splitmix64 of a combined key: independent seeds from one.
inline uint64_t mix(uint64_t a, uint64_t b) {
  uint64_t z = a + 0x9E3779B97F4A7C15ULL * (b + 1);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

/// Seed of the sensor (thresholds): one sensor for every pass over the same clean video.
inline uint64_t esim_seed(uint64_t seed) {
  return mix(seed, 0xE51Au);
}
/// Seed of the particles of intensity run `run`.
inline uint64_t particle_seed(uint64_t seed, size_t run) {
  return mix(seed, 1000 + run);
}

/// First event at or after time t of a time-sorted buffer.
inline size_t lower_bound_time(const EventBuffer& ev, int64_t t) {
  return size_t(std::lower_bound(ev.t.begin(), ev.t.end(), t) - ev.t.begin());
}

/// Merges two time-sorted buffers (x, y, t, p only); at equal times the events of `a` come first.
EventBuffer merge_by_time(const EventBuffer& a, const EventBuffer& b);

/// The official layout's window: the clean events merged with the rain layer's, labelled by
/// exact (x, y, t) membership in `clean`; adds the window to `run`'s counts (events, rain,
/// background, collisions: rain events that coincide with a clean one).
EventBuffer membership_window(const EventBuffer& clean, const EventBuffer& rain, SimulatedRun& run);

/// Particle options of one intensity run: `po` (opt.particles, possibly adjusted for the scene)
/// with the run's kind and rate and the environment raised to the clean scene's bright level
/// `p90` (sim.hpp, ParticleField::render).
ParticleOptions run_particles(const SimulateOptions& opt, double rate_mm_h, double p90,
                              ParticleOptions po);

/// The streak generator's draw of sequence `sequence` (same for every intensity run).
inline StreakDraw streak_draw(const SimulateOptions& opt, size_t sequence) {
  StreakRanges r = opt.streak;
  r.snow = r.snow || opt.particle == ParticleKind::Snow;
  return StreakDraw::draw(r, mix(opt.seed, 0x5D0000u + sequence));
}
/// Seed of the streak rain of sequence `sequence` in intensity run `run`, and of its noise.
inline uint64_t streak_seed(uint64_t seed, size_t sequence, size_t run) {
  return mix(mix(seed, 0x5E0000u + sequence), run);
}
inline uint64_t streak_noise_seed(uint64_t seed, size_t sequence) {
  return mix(seed, 0x5F0000u + sequence);
}

/// Simulation over real recordings (SimulateOptions::backgrounds), background.cpp.
std::vector<SimulatedRun> simulate_over_recordings(const SimulateOptions& opt,
                                                   const SimulationSink& sink,
                                                   const SimProgress& progress);

}  // namespace premamba::sim::detail
