// Labelled rain (and snow) event data from video: the EventRain-27K recipe (render rain into a
// clean video, turn frames into events with an ESIM-style simulator, label by membership) in C++.
//
//   VideoSource (procedural scene or PNG sequence, linear intensity at any time t)
//     + ParticleField (drops / flakes in 3D in front of a pinhole camera, motion-blurred streaks)
//     --> composite frames I = (1 - alpha) I_clean + alpha I_particle
//     --EventSimulator (log intensity, contrast thresholds with mismatch, crossings
//       interpolated in time, refractory period, shot / leak noise)--> events
//
// Units: time in seconds inside the simulator (event times in microseconds), lengths in metres,
// drop diameters in millimetres, image coordinates in pixels (x right, y down, pixel centres at
// integer + 0.5). Camera frame: X right, Y down, Z forward (depth), so rain falls towards +Y.
// Intensities are linear, in (0, 1]; frames are row-major [height, width] float32.
// Everything random takes an explicit seed: same seed and thread count, same bits (and results
// do not depend on the thread count either).
#pragma once

#include <algorithm>

#include <cstdint>
#include <functional>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "premamba/events.hpp"
#include "premamba/streak_rain.hpp"

namespace premamba::sim {

// ------------------------------------------------------------------------------------------------
// Camera

struct PinholeCamera {
  int width = 460, height = 352;  // the paper's synthetic data
  double focal_px = 400;          // fx = fy, pixels
  double cx = 230, cy = 176;      // principal point, pixels
  double exposure_s = 1e-3;       // exposure of each internal frame (streak length)
  double aperture_f = 2.0;        // f-number, for depth-of-field blur
  double focus_m = 8.0;           // focus distance
  double pixel_pitch_m = 15e-6;   // sensor pixel size (focal length in metres = focal_px * pitch)
  /// A camera of the given size with the principal point at the centre and a 60 degree
  /// horizontal field of view (other fields keep their defaults). Throws std::invalid_argument
  /// unless both sizes are > 0.
  static PinholeCamera with_size(int width, int height);
  /// Diameter of the circle of confusion, pixels, for a point at depth z_m (thin lens):
  /// F^2 / (N (s - F)) * |z - s| / z / pixel_pitch with F = focal_px * pixel_pitch_m,
  /// N = aperture_f, s = focus_m. Throws std::invalid_argument for z_m <= 0.
  double blur_px(double z_m) const;
};

// ------------------------------------------------------------------------------------------------
// Clean video

/// A clean video that can be rendered at any time (seconds). Implementations are immutable after
/// construction, so render() may run from several threads at once.
class VideoSource {
 public:
  virtual ~VideoSource() = default;
  virtual int width() const = 0;
  virtual int height() const = 0;
  virtual double duration_s() const = 0;  // +inf for procedural scenes
  /// Linear intensity in (0, 1] at time t into rows [y0, y1) of out [height, width].
  virtual void render(double t_s, float* out, int y0, int y1) const = 0;
  /// Upper bound of the image motion in pixels per second (picks the internal frame rate).
  virtual double max_motion_px_s() const = 0;
  void render(double t_s, float* out) const { render(t_s, out, 0, height()); }
};

enum class SceneKind {
  Drive,   // driving: textured road in perspective, facades, poles, cars crossing; camera moves
  Slide,   // static scene, camera on a slide rail moving slowly sideways (the paper's EVK4 set-up)
  Fast,    // textured background with fast objects (balls, bars) crossing
  Street,  // static camera (surveillance): pedestrians and cars walking / driving by
  Night,   // Drive at night: dark street, headlights with glow, street lamps, some lit windows
};
/// "drive", "slide", "fast", "street", "night"; throws otherwise.
SceneKind parse_scene(const std::string& name);
std::string scene_name(SceneKind k);

/// Procedural scene, reproducible for a seed (layout, tones and speeds come from the seed),
/// smooth in time and anti-aliased (analytic box filtering of edges, texture octaves faded out
/// where they would be finer than a pixel), so intensity changes come from sub-pixel motion.
///   Drive: camera 1.65 m above a road, moving forward at 9-11 m/s (60 degree field of view at
///     460 px: up to ~850 px/s at the bottom corners, 100-400 px/s over most of the frame).
///   Slide: three static layers at 1.5-3 m seen by a camera sliding sideways (20-60 px/s).
///   Fast: static textured background, balls and bars crossing at 500-1500 px/s.
///   Street: Fast's kind of background seen by a static camera, 3-8 pedestrians (15-60 px/s)
///     and cars (60-160 px/s) crossing the lower part of the frame (sizes and speeds scaled with
///     the width from 346 px), someone almost always in view.
///   Night: Drive with every surface's light scaled by 0.06 (sky, road, facades: 0.01-0.05),
///     and lamps kept bright: oncoming cars' headlights with a glow, tail lights, a lamp with a
///     glow on every pole, a third of the buildings with lit windows.
/// Throws std::invalid_argument unless width, height > 0.
std::unique_ptr<VideoSource> make_scene(SceneKind kind, int width, int height, uint64_t seed);

/// The source seen by a hand-held camera: the image translated by a smooth random offset (per
/// axis three sinusoids of amplitude_px / 3 each at 1.5-9 Hz, random phases from the seed),
/// resampled bilinearly with the border pixels repeated. max_motion_px_s() grows by the shake's
/// peak speed. amplitude_px = 0 returns src itself; < 0 or not finite throws
/// std::invalid_argument.
std::unique_ptr<VideoSource> with_shake(std::unique_ptr<VideoSource> src, double amplitude_px,
                                        uint64_t seed);

/// The source played `speed` times as fast: its frame at time t is src's frame at speed * t, so
/// every motion of the scene is `speed` times faster (a street's cars at the speeds of a race, a
/// slide rail at panning speeds) while the particles keep their physical speeds. duration_s() is
/// src's over speed, max_motion_px_s() src's times speed. speed = 1 returns src itself; <= 0 or
/// not finite throws std::invalid_argument.
std::unique_ptr<VideoSource> with_speed(std::unique_ptr<VideoSource> src, double speed);

/// A folder of PNG frames (sorted by file name) played at `fps`, converted to linear intensity
/// (sRGB decoding, Rec. 709 luma, floored at 1/255) and interpolated linearly in time between
/// frames. Frame k is shown at k / fps; after the last frame the last one holds; duration_s() is
/// frames / fps. max_motion_px_s() is an estimate from the normal flow between frames (at least
/// fps: one pixel per frame). Frames are held in memory as 16-bit linear values (2 bytes per
/// pixel and frame). Throws std::invalid_argument naming the folder when it is missing,
/// has no PNG or the frames differ in size, and for fps <= 0.
std::unique_ptr<VideoSource> image_sequence(const std::string& folder, double fps);

// ------------------------------------------------------------------------------------------------
// Rain and snow physics

/// Marshall-Palmer drop size distribution N(D) = N0 exp(-Lambda D) (m^-3 mm^-1) for a rain rate
/// R (mm/h): Lambda = 4.1 R^-0.21 mm^-1, N0 = 8000 m^-3 mm^-1.
constexpr double kMarshallPalmerN0 = 8000.0;
double marshall_palmer_lambda(double rate_mm_h);
/// Drops per cubic metre with diameter in [d_min, d_max] mm (the integral of N(D)).
double marshall_palmer_density(double rate_mm_h, double d_min_mm = 0.0, double d_max_mm = 1e9);
/// Mean diameter (mm) of the distribution truncated to [d_min, d_max].
double marshall_palmer_mean_diameter(double rate_mm_h, double d_min_mm = 0.0,
                                     double d_max_mm = 1e9);
/// One diameter (mm) drawn from the distribution truncated to [d_min, d_max] (inverse CDF).
double sample_drop_diameter(double rate_mm_h, double d_min_mm, double d_max_mm,
                            std::mt19937_64& rng);
/// Terminal fall velocity (m/s) of a drop of diameter D (mm): 9.65 - 10.3 exp(-0.6 D)
/// (Atlas et al. 1973), clamped at 0 for tiny drops.
double terminal_velocity(double diameter_mm);
/// Snowflake fall speed (m/s): about 1 m/s, weakly growing with size (Locatelli and Hobbs 1974,
/// aggregates of unrimed dendrites: v = 0.8 D^0.16, D in mm).
double snow_fall_velocity(double diameter_mm);

enum class ParticleKind { Rain, Snow };

struct ParticleOptions {
  ParticleKind kind = ParticleKind::Rain;
  double rate_mm_h = 50;            // rain rate (snow: water-equivalent rate)
  double wind_x_mps = 0;            // horizontal wind across the image (camera X), m/s
  double wind_z_mps = 0;            // wind along the optical axis, m/s (-speed for a moving car)
  double near_m = 0.5, far_m = 20;  // the slab of space in front of the camera that holds drops
  double d_min_mm = 0.5, d_max_mm = 6.0;  // rain diameters (snow: sets the flake count only)
  double brightness = 1.0;      // scales the particle radiance (see ParticleField::render)
  double environment = 0.8;     // radiance of the environment the drop refracts (sky), linear
  double attenuation_m = 60;    // visibility: a particle's contrast falls as exp(-z / this)
  double snow_drift_mps = 0.5;  // snow: amplitude of the sideways flutter velocity
  double snow_d_min_mm = 2, snow_d_max_mm = 10;  // snow: flake diameters
  double snow_scale_mm = 2.5;  // snow: e-folding diameter of the exponential flake sizes
  /// Culling (cost bound): particles whose brightest pixel would get an opacity below this are
  /// not simulated (for each diameter, the slab ends at the depth where that happens); 0 keeps
  /// every particle of the slab.
  double min_alpha = 0.01;
  /// Cap on the simulated particles: when the culled slab still holds more, min_alpha is raised
  /// until it fits (the faintest particles go first).
  size_t max_particles = 250000;
};

/// One particle in camera coordinates at the field's current time.
struct Particle {
  double X, Y, Z;         // metres
  double diameter_mm;     // D
  double vx, vy, vz;      // m/s (vy = fall speed), instantaneous
  double phase;           // snow flutter phase (radians)
  double flutter_hz = 0;  // snow flutter frequency (0 for rain)
};

/// The particles inside the camera's view slab, advanced in time; drops that leave the slab are
/// respawned where the flow brings new ones in (the top, the side the wind comes from, the far
/// face when moving forward), at a random point of that face weighted by the particle flux, so
/// that the density stays at the Marshall-Palmer number density for the rate. The slab is the
/// view frustum between near_m and far_m, widened by a margin that holds the streaks entering
/// the frame. Everything random comes from the seed. Rain: terminal_velocity(D) plus the wind.
/// Snow: as many flakes as rain drops at the same (water-equivalent) rate, diameters exponential
/// (e-folding snow_scale_mm) on [snow_d_min_mm, snow_d_max_mm], falling at snow_fall_velocity(D)
/// with a flutter vx += drift sin(2 pi f t + phase), vz += drift / 2 cos(...), f in 0.3-1.2 Hz.
/// particles() is re-ordered by image position every 20 ms of simulated time (render speed).
class ParticleField {
 public:
  /// Throws std::invalid_argument for rate <= 0, near <= 0, near >= far, d_min >= d_max, camera
  /// sizes <= 0, exposure <= 0, a focus inside the focal length, attenuation <= 0 (naming the
  /// value).
  ParticleField(const PinholeCamera& cam, const ParticleOptions& opt, uint64_t seed);
  /// Moves every particle to time t_s (monotonically increasing; throws std::invalid_argument
  /// for a time before time()).
  void advance_to(double t_s);
  double time() const { return t_; }
  const std::vector<Particle>& particles() const { return particles_; }
  /// Replaces the particles (tests, hand-made scenes); they are advanced and respawned as usual
  /// (one placed beyond its culling depth keeps a slab reaching its depth).
  void set_particles(std::vector<Particle> p);
  /// Renders the streaks of the exposure [t - exposure, t] (the current time t) over `clean`
  /// ([height, width]): writes the composite intensity and the particle layer's opacity alpha
  /// in [0, 1] (0 where no particle is seen). The streak of a particle is the path its image
  /// traces during the exposure: an axis-aligned square of the drop's projected area (side
  /// 0.886 D f / Z) swept along the segment between its projections at t - exposure and t
  /// (sampled every 0.4 px, each sample's box stretched to the step so that they tile the
  /// streak), box-filtered over each pixel; the square is widened to the
  /// depth-of-field blur with the opacity scaled by (size / blurred size)^2 (energy conserving).
  /// A pixel's opacity from one particle is the share of the exposure the drop covers it, which
  /// is min(1, tau / exposure) on a long streak (tau = D / v, Garg and Nayar 2007), times
  /// exp(-Z / attenuation); particles combine as alpha = 1 - prod(1 - alpha_i).
  /// Radiance of a drop (flake) at a pixel with background B: min(1, brightness * (0.94 E +
  /// 0.06 B)) with E = max(environment, 90th percentile of the clean frame): a drop refracts a
  /// ~165 degree field of view, mostly the sky and the bright parts of the scene, so it is
  /// brighter than most of its background and depends weakly on it.
  /// composite = (1 - alpha) clean + alpha * radiance.
  void render(const float* clean, float* composite, float* alpha) const;
  /// The radiance rule of render over a given clean frame: drop(B) = min(1, env + share * B).
  struct Radiance {
    float env, share;  // brightness * 0.94 E, brightness * 0.06
    float over(float background) const { return std::min(1.0f, env + share * background); }
  };
  Radiance radiance(const float* clean) const;
  const PinholeCamera& camera() const { return cam_; }
  const ParticleOptions& options() const { return opt_; }
  /// The opacity threshold in use (options().min_alpha, raised when max_particles bound).
  double min_alpha() const { return min_alpha_; }
  /// The brightest pixel opacity a particle of diameter d_mm at depth z_m gets, falling along
  /// the image's y axis with its wind (the culling rule).
  double peak_alpha(double d_mm, double z_m) const;
  /// The far end of the simulated slab for a diameter (far_m without culling).
  double far_limit(double d_mm) const;

 private:
  double fall_speed(double d_mm) const;
  void build_far_table(double min_alpha);
  double expected_count() const { return count_cdf_.empty() ? 0 : count_cdf_.back(); }
  void build_count_table();
  double sample_diameter(std::mt19937_64& rng) const;
  void spawn_in_volume(Particle& p, std::mt19937_64& rng) const;
  void respawn(Particle& p, double dt);
  void set_velocity(Particle& p, double t) const;
  void sort_by_image_position();

  PinholeCamera cam_;
  ParticleOptions opt_;
  std::mt19937_64 rng_;
  double t_ = 0;
  std::vector<Particle> particles_;
  double min_alpha_ = 0;
  double a0_ = 0, a1_ = 0, b0_ = 0, b1_ = 0;  // slab X/Z and Y/Z bounds (with the margin)
  double d_lo_ = 0, d_hi_ = 0, lambda_ = 0;   // diameter range and exponential rate (1/mm)
  double blur_k_ = 0;                         // blur_px(z) = blur_k |z - focus| / z
  std::vector<double> far_table_;             // far limit on a diameter grid over [d_lo, d_hi]
  std::vector<double> count_cdf_;             // particles with D below each bin edge (sampling)
  std::vector<double> far_;                   // far end of the slab of each particle
};

// ------------------------------------------------------------------------------------------------
// Events from frames (ESIM, Rebecq et al. 2018; noise as v2e, Hu et al. 2021)

struct EsimOptions {
  double c_pos = 0.2, c_neg = 0.2;  // contrast thresholds in log intensity
  double sigma = 0.03;              // per-pixel threshold mismatch (std. dev., fixed per pixel)
  double refractory_us = 100;       // an event suppresses the next at the pixel for this long
  double log_eps = 1e-3;            // log(I + eps): keeps dark pixels finite
  double shot_noise_hz = 0;         // per pixel, v2e's shot noise (random ON/OFF events)
  double leak_hz = 0;               // per pixel, v2e's leak events (ON)
};

/// "No event yet" in EsimState::last_event.
constexpr int64_t kEsimNoEvent = INT64_MIN;

/// Everything EventSimulator carries from one frame to the next (what esim_add_frame_ref
/// advances). Pixel i = y * width + x.
struct EsimState {
  int width = 0, height = 0;
  EsimOptions opt;
  uint64_t seed = 0;
  bool started = false;             // the first frame has been seen
  int64_t t_prev = 0;               // time of the previous frame, us
  uint64_t frame = 0;               // frames seen so far (keys the noise hash)
  std::vector<float> cp, cn;        // [h*w] per-pixel thresholds C+ / C-
  std::vector<double> ref;          // [h*w] reference level (log) of the next crossing
  std::vector<double> last_log;     // [h*w] log intensity of the previous frame
  std::vector<int64_t> last_event;  // [h*w] time of the last emitted event, or kEsimNoEvent
};

/// Converts a sequence of frames into events (ESIM). L = log(I + log_eps) per pixel.
///  - Thresholds: C+ = N(c_pos, sigma), C- = N(c_neg, sigma), clamped at >= 0.01, drawn once at
///    construction from std::mt19937_64(seed) in pixel order (C+ then C- for each pixel).
///  - The first frame sets ref = L (no events). Each further frame at t walks every pixel from
///    the previous L0 (at t_prev) to the new L1: while L1 >= ref + C+, an ON event and
///    ref += C+ (while L1 <= ref - C-, OFF and ref -= C-); reaching a level counts as crossing
///    it. Event time: t_prev + floor((level - L0) / (L1 - L0) * (t - t_prev)), clamped to
///    (t_prev, t] (integer us).
///  - Refractory (ESIM / v2e): an event less than refractory_us after the pixel's last emitted
///    event is dropped, but the reference still moves to the crossed level (so a pixel never
///    owes events after its refractory period; the brightness change is simply lost).
///  - Shot noise (v2e): per pixel and frame interval a Poisson(shot_noise_hz * dt) number of
///    events at uniform integer times in (t_prev, t], ON or OFF with probability 1/2. They do
///    not move the reference (v2e resets it to the current log intensity; we keep shot events
///    pure additions, so they never shift the pixel's signal events). They pass the same
///    refractory filter as signal events and reset its clock; at equal times signal comes first.
///  - Leak (v2e): the reference drifts down by leak_hz * C+ per second, so a pixel of constant
///    brightness emits ON events at leak_hz; crossings are computed against the drifting
///    reference (walk from L0 to L1 + drift over the interval, then ref -= drift). The first
///    frame then sets ref = L - u * C+ with u uniform in [0, 1) per pixel: a random leak phase,
///    so that pixels do not leak in lockstep.
///  - Noise randomness is a counter-based hash (splitmix64 of seed, frame index, pixel index),
///    so it does not depend on the thread count or on the order pixels are processed in.
/// Events of one call are appended to `out` unlabelled, sorted by (t, y, x) stably (within a
/// pixel in crossing order): output is reproducible and independent of the thread count. If
/// `out` has label / probability columns they are padded with unknown / 0, as append() does.
class EventSimulator {
 public:
  /// Throws std::invalid_argument naming the bad value: width / height not in [1, 65536],
  /// c_pos / c_neg not > 0, sigma / refractory_us / log_eps / noise rates negative or not finite.
  EventSimulator(int width, int height, const EsimOptions& opt, uint64_t seed);
  /// intensity: [height, width] linear, > -log_eps and finite (else std::invalid_argument naming
  /// the pixel). t_us must increase strictly from call to call (else std::invalid_argument).
  void add_frame(int64_t t_us, const float* intensity, EventBuffer& out);
  int width() const { return s_.width; }
  int height() const { return s_.height; }
  const std::vector<float>& pos_threshold() const { return s_.cp; }  // [height * width]
  const std::vector<float>& neg_threshold() const { return s_.cn; }
  const EsimState& state() const { return s_; }

 private:
  struct Candidate {  // one event of the frame interval before ordering
    int64_t t;
    uint16_t x, y;
    uint8_t p;
  };
  EsimState s_;
  std::vector<std::vector<Candidate>> blocks_;  // [row blocks] events of each block, reused
  std::vector<size_t> bins_;                    // [t - t_prev] counting-sort bins, reused
};

/// The plain, single-threaded definition of EventSimulator::add_frame (same state, same output,
/// bit for bit): what the parallel version is tested against. Advances `state` (which a
/// simulator's state() copy can start from); throws std::invalid_argument if t_us does not
/// increase.
void esim_add_frame_ref(EsimState& state, int64_t t_us, const float* intensity, EventBuffer& out);

// ------------------------------------------------------------------------------------------------
// The whole simulation (premamba simulate)

enum class LabelRule {
  /// The official layout's rule (EventRain-27K): the clean video's events (raw_data) merged with
  /// the events of the rain layer alone (the particles rendered over a uniform grey at the clean
  /// scene's mean intensity, no noise, the same sensor); label = 0 when the exact (x, y, t)
  /// occurs among the clean events, else 1. Exact by construction, except that a rain event that
  /// coincides with a clean event at the same pixel and microsecond is labelled background (the
  /// summary counts these collisions).
  Membership,
  /// Events of the composite video (rain occluding the scene, as a camera sees it); an event is
  /// rain when the particle layer's opacity at its pixel exceeded `alpha_threshold` in either
  /// frame bounding the interval that produced it and the rain's part of the pixel's
  /// log-intensity change over that interval, |dL_composite - dL_clean|, exceeds the clean
  /// video's own change |dL_clean| (rain is its dominant cause). raw_data then holds the
  /// background-labelled
  /// events (so the official loader reproduces the labels). The summary estimates the error
  /// against the clean video's own events (SimulatedRun::suspect_*).
  Composite,
};
LabelRule parse_label_rule(const std::string& name);  // "membership", "composite"

/// Which model makes the rain (issue 33: a second generator family for cross-generator tests).
enum class RainGenerator {
  /// Particles in a 3D volume rendered into frames, through ESIM (ParticleField, EventSimulator).
  Physics,
  /// Event-space streaks of drop trajectories with per-sequence domain randomisation
  /// (streak_rain.hpp); no frames. Membership labels only; over a recording it also adds the
  /// draw's sensor noise (shot noise, leak, hot pixels) to the background, labelled background.
  Streak,
};
RainGenerator parse_rain_generator(const std::string& name);  // "physics", "streak"
std::string rain_generator_name(RainGenerator g);

struct SimulateOptions {
  PinholeCamera camera;  // sensor size and the particles' camera (460x352, 60 degree FOV)
  SceneKind scene = SceneKind::Drive;
  std::string images;  // a PNG folder instead of a procedural scene (played at images_fps)
  double images_fps = 30;
  double shake_px = 0;  // hand-held shake of the scene or images (with_shake), pixels
  /// Playback speed of the scene or images (with_speed, before the shake): every motion times
  /// speed. For the Drive and Night scenes the camera then drives at about 10 * speed m/s, and
  /// the default wind_z_mps follows.
  double speed = 1;
  std::vector<double> rates_mm_h = {5, 20, 50, 80, 125, 150};
  ParticleKind particle = ParticleKind::Rain;
  RainGenerator generator = RainGenerator::Physics;
  /// The streak generator's ranges; each sequence (a recording segment, or the video) draws its
  /// StreakDraw from them once, shared by the intensity runs (one camera in different rains).
  /// `particle` = Snow sets streak.snow.
  StreakRanges streak;
  /// rate_mm_h and kind are set per run from the fields above; for the Drive scene wind_z_mps
  /// defaults to -10 (the camera drives forward at about 10 m/s) unless set here.
  ParticleOptions particles;
  EsimOptions esim;
  LabelRule labels = LabelRule::Membership;
  double alpha_threshold = 0.02;
  double duration_s = 10;
  /// Internal frames per second; 0 = from the source's motion bound (at most one pixel of
  /// motion per frame), at least 1000 and at most 5000. The exposure of each internal frame is
  /// its interval, so the streaks of consecutive frames tile a drop's path.
  double frame_rate_hz = 0;
  int64_t window_us = 100000;  // one EventRain file per window
  double preview_s = -1;       // time of the preview frames (< 0: the middle of the run)
  uint64_t seed = 1;
  /// Real recordings as the clean events instead of a video (`simulate --background`; the
  /// scene, images and camera size are then unused). Each file (any readable format) is one
  /// segment: its events from `background_start_s` after its first event, for at most
  /// duration_s, shifted to start at a window boundary after the previous segment (so window
  /// indices run on across files). Its sensor size is the file's (else the events' extent);
  /// the particles get a 60 degree camera of that size. The events are kept as they are (the
  /// recording's own noise is background) and time-sorted within each window; an event whose
  /// time falls in a window already written (times going back across a window boundary) is
  /// dropped and counted in SimulatedRun::late. Only membership labels: the
  /// rain layer is the particles over a uniform grey of `background_level` (linear) through
  /// a noiseless sensor with `esim`'s thresholds, so the rain events' contrast is tied to
  /// the thresholds, the level and the particles' brightness / environment, not to the
  /// recording (an event stream has no intensity to composite with). A file that carries
  /// rain labels is refused (a background must be dry).
  std::vector<std::string> backgrounds;
  double background_start_s = 0;
  double background_level = 0.25;
  /// Augmentations of a recording background (issue 33): played `background_speed` times as
  /// fast (its times divided by it: a faster scene, a denser stream), and thinned to a share
  /// `background_keep` of its events (each kept or not by a hash of the seed, the recording and
  /// the event's place in it, so every pass keeps the same ones). Flips are the trainer's.
  double background_speed = 1;
  double background_keep = 1;

  /// Throws OptionError (std::invalid_argument) naming the option and its value: a rain rate
  /// (`rain`) that is not a
  /// whole number in 1..10000 mm/h (the layout's folders are <R>mm), drop sizes (`drop_size`)
  /// outside 0 < d_min_mm < d_max_mm <= 20. simulate_layout calls it first; the CLI and the
  /// bindings leave the ranges to it.
  void validate() const;
};

/// Per-intensity figures (what the summary prints).
struct SimulatedRun {
  double rate_mm_h = 0;
  uint64_t events = 0, rain = 0, background = 0;
  uint64_t collisions = 0;         // Membership: rain events labelled background by coincidence
  uint64_t suspect_bg = 0;         // Composite: background-labelled events with no clean event of
                                   // the same polarity at the pixel within one frame interval
  uint64_t suspect_rain = 0;       // Composite: rain-labelled events that have one
  uint64_t particles = 0;          // simulated particles (after culling)
  uint64_t late = 0;               // background recordings: events dropped for arriving late
  uint64_t noise = 0;              // streak generator over recordings: sensor noise events added
  std::vector<std::string> draws;  // streak generator: each sequence's StreakDraw::json()
  double seconds = 0;              // wall time of the run
  double simulated_s = 0;          // simulated time (the recordings' used lengths for backgrounds)
};

/// A frame pair and the events around it, for the preview picture.
struct SimPreview {
  double rate_mm_h = 0;
  int width = 0, height = 0;
  int64_t t_us = 0;
  std::vector<float> clean, rainy;  // [height, width] linear intensity
  EventBuffer events;               // labelled events of [t - 10 ms, t + 10 ms)
};

/// Where the simulation's output goes, window by window (nothing is held for a whole run).
struct SimulationSink {
  /// The clean video's events of window `index` (raw_data; once, before the runs). Membership
  /// rule only.
  std::function<void(int64_t index, const EventBuffer& clean)> clean_window;
  /// The labelled events of window `index` of the run at `rate` (merge_data), time-sorted, and
  /// the events labelled background (raw_data of the composite rule).
  std::function<void(double rate, int64_t index, const EventBuffer& labelled)> window;
  std::function<void(const SimPreview&)> preview;
};

/// Progress callback: (fraction done in [0, 1], events so far). The CLI turns it into a bar.
using SimProgress = std::function<void(double, uint64_t)>;

/// Simulates every requested intensity on the same scene: the same clean video and sensor
/// (thresholds, noise) for all, the particles seeded per intensity. Deterministic for the seed
/// (and independent of the thread count). Returns the per-intensity figures.
std::vector<SimulatedRun> simulate(const SimulateOptions& opt, const SimulationSink& sink,
                                   const SimProgress& progress = {});

/// The simulation written in the EventRain-27K synthetic layout under `out_dir` (what
/// `premamba simulate` and the Python bindings' `simulate` write):
///  * `sythetic/raw_data/<index>.npz`: the clean events of each window (membership rule; the
///    composite rule writes a `composite_<R>mm/` root per intensity, each with its own raw_data);
///  * `sythetic/merge_data/<R>mm/<index>.npz`: the labelled events of each window (x, y, t,
///    p as -1 / +1, no label column: the official loader labels by membership);
///  * with `recordings_ext` ("npz", "raw", "aedat4", ...): one labelled recording per intensity,
///    `recordings/<R>mm.<ext>` (the backgrounds must then share one sensor size);
///  * `preview.png` (clean frame, rainy frame, labelled events per intensity) and
///    `summary.json` (the options and the per-intensity figures).
/// Rates must be whole numbers of mm/h (the folders are named by them). Returns the runs.
std::vector<SimulatedRun> simulate_layout(const SimulateOptions& opt, const std::string& out_dir,
                                          const std::string& recordings_ext = "",
                                          const SimProgress& progress = {});

std::string label_rule_name(LabelRule r);  // "membership" | "composite"
/// The layout's folder of an intensity: "50mm".
std::string rate_folder(double rate_mm_h);

}  // namespace premamba::sim
