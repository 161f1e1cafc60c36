// Classic streaming event denoisers: the baselines PRE-Mamba is compared against (BAF, STCF,
// Knoise, Ynoise, TS, DWF / FWF). They plug in where the model does (events in, one keep/remove
// decision per event out), so `filter`, `derain` and `eval` share every other stage.
//
// Common rules (every method; a method's own section says where it deviates):
//  * Streaming and stateful. Events are fed in time order, chunk by chunk; the state carries
//    over between calls, so cutting a stream into chunks differently gives the same decisions.
//    Deterministic (no random choice anywhere). reset() forgets the past: call it before each
//    window when the windows are independent samples (EventRain-27K), not within a recording.
//  * O(1) work per event: a bounded neighbourhood of flat int32 timestamp maps (or row/column
//    memories, or fixed FIFOs). One virtual call per chunk, none per event.
//  * "Within dt": a past event at time s supports an event at time t when t - s <= dt
//    (inclusive: support exactly dt old counts, dt + 1 us old does not). jAER's filters test
//    `t - s < dt` (so jAER's dt equals ours + 1 us); E-MLB's test `t - s <= dt` like ours. A past
//    event "from the future" (t < s: input slightly out of order) counts as recent.
//  * Borders: neighbours outside the sensor do not exist (no wrap, no padding). An event outside
//    the filter's geometry is removed and does not touch the state.
//  * Empty history: a pixel (row, column, window slot) that never had an event supports
//    nothing. jAER's `letFirstEventThrough` (pass each pixel's first event after a reset, on by
//    default there) is not reproduced: the first event of a pixel is judged like any other, so
//    that a window's first events are not let through wholesale.
//  * Polarity: BAF, DWF and FWF ignore it (their sources do); STCF, Knoise, Ynoise and TS
//    require the supporting event to have the same polarity (their sources do), with
//    `match_polarity` to switch either way. Maps that store one event per pixel keep the last
//    event's polarity (as jAER's STCF and E-MLB do): a pixel whose last event had the other
//    polarity supports nothing even if it had a same-polarity event earlier within dt.
//  * Timestamps in the maps are int32 microseconds relative to a base that moves with the
//    stream (re-based every ~9 minutes of stream time, O(map size) then), so dt is limited to
//    2^28 us (268 s). A backwards jump of more than ~9 minutes resets the state.
//
// Sources (read for the definitions; the code here is our own):
//  * jAER (github.com/SensorsINI/jaer), net.sf.jaer.eventprocessing.filter:
//    BackgroundActivityFilter, SpatioTemporalCorrelationFilter, DoubleWindowFilter,
//    OrderNBackgroundActivityFilter, AbstractNoiseFilter (defaults: correlationTimeS 25 ms,
//    sigmaDistPixels 1, filterHotPixels on, letFirstEventThrough on).
//  * E-MLB benchmark code (github.com/KugaMaxx/cuke-emlb, include/denoisors/*.hpp and
//    configs/denoisors.py: Ding et al. 2023, "E-MLB: Multilevel benchmark for event-based camera
//    denoising"), which defines Knoise, Ynoise, TS, DWF and RED as evaluated in that benchmark;
//    its Python configs are the defaults below where noted (2 ms correlation time).
//
// RED (E-MLB's "reclusive event denoisor") is not implemented. The only public definition we
// found is E-MLB's code (include/denoisors/reclusive_event_denoisor.hpp): every samplarT
// (10 ms x 10^-0.8 = 1.58 ms) it advances a 4-pole state-space filter of every pixel (matrices
// given as unexplained numeric constants, one set per sigmaT bucket) and Deriche-blurs the whole
// W x H frame, then keeps an event when that frame plus the pending counts at its pixel reach
// exp(threshold). That is O(W x H) work per sample period, not O(1) per event; its coefficients
// have no published derivation we could check; and the reference code has evident slips (in
// every blur pass `mPrevOut3 = mPrevOut2` is assigned twice and `mPrevOut4` never updated, so
// the 4th-order recursion is not the Deriche filter its comments name). A port would reproduce
// those slips or depart from the only source, so we leave RED out rather than ship an
// unverifiable number under its name.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "premamba/events.hpp"

namespace premamba::filters {

/// Parameters of the filters. Unset fields take the method's default (see the method's
/// section). Setting a field the method does not take is an error (std::invalid_argument).
struct FilterOptions {
  /// Correlation window (BAF, STCF, Knoise, Ynoise) or decay constant tau (TS), microseconds.
  std::optional<int64_t> dt_us;
  /// Minimum support: neighbours (STCF), row/column memories (Knoise), window events (DWF/FWF).
  std::optional<int> k;
  /// Density (Ynoise: count of supporting pixels) or surface (TS: mean decayed value) threshold.
  std::optional<double> threshold;
  /// Neighbourhood radius: (2r+1)^2 square (BAF, STCF, Ynoise, TS), or the L1 distance sigma
  /// (DWF/FWF: |dx| + |dy| <= radius).
  std::optional<int> radius;
  /// FIFO length L (DWF: each of the two windows; FWF: the one window).
  std::optional<int> window;
  /// Supporting events must have the event's polarity.
  std::optional<bool> match_polarity;

  /// "dt_us=2000 k=2 radius=1 match_polarity=1" (set fields only).
  std::string to_string() const;
};

/// Sets a numeric field by name: "dt_us", "k", "threshold", "radius", "window" (for sweeps).
/// Throws std::invalid_argument for another name.
FilterOptions with_param(FilterOptions o, const std::string& name, double value);

/// The parameter a ROC curve sweeps for a method, with a default list of values (ascending).
struct ParamSweep {
  std::string param;           // a with_param name
  std::vector<double> values;  // ascending
  /// true: a larger value keeps more events (dt_us, radius); false: fewer (threshold, k).
  bool larger_keeps_more = true;
};

/// What a method is, takes and sweeps.
struct MethodInfo {
  std::string name;                 // "baf", as make_filter takes it
  std::string title;                // "Background Activity Filter"
  std::string source;               // short citation
  std::vector<std::string> params;  // the FilterOptions fields it takes ("dt_us", ...)
  FilterOptions defaults;           // every field it takes, set
  ParamSweep sweep;
  /// Meaning of the per-event score (classify's optional output); every method has one, and
  /// keep[i] == (score[i] >= EventFilter::score_cut()).
  std::string score;
  /// true when one run gives the whole sweep: for every sweep value v, the decisions of a
  /// filter run at v equal (score >= sweep_cut(v)) of a run at any value (the state does not
  /// depend on the swept parameter). baf, stcf (dt_us; cut -v) and ts (threshold; cut v).
  bool score_spans_sweep = false;
  double sweep_cut(double v) const { return sweep.param == "dt_us" ? -v : v; }
};

/// Every method, in table order: baf, stcf, knoise, ynoise, ts, dwf, fwf.
const std::vector<MethodInfo>& filter_method_infos();
std::vector<std::string> filter_methods();
/// Throws std::invalid_argument naming the methods for an unknown name.
const MethodInfo& filter_method_info(const std::string& method);

/// A stateful denoiser. Feed events in time order, chunk by chunk.
class EventFilter {
 public:
  virtual ~EventFilter() = default;
  EventFilter(const EventFilter&) = delete;
  EventFilter& operator=(const EventFilter&) = delete;

  virtual std::string name() const = 0;
  /// Options in effect (the method's defaults filled in).
  const FilterOptions& options() const { return opt_; }
  const Geometry& geometry() const { return geometry_; }
  /// "stcf dt_us=2000 k=2 radius=1 match_polarity=1"
  std::string describe() const { return name() + " " + opt_.to_string(); }

  /// keep[i] = 1 (signal, keep) or 0 (noise, remove) for every event of the chunk, in order
  /// (keep is resized to chunk.size()). With `score`, also the method's continuous score per
  /// event (higher = more signal-like; see MethodInfo::score). The chunk's own geometry is not
  /// used: the filter's is.
  void classify(const EventBuffer& chunk, std::vector<uint8_t>& keep,
                std::vector<float>* score = nullptr);
  /// The score value at and above which an event is kept (keep == score >= score_cut()).
  virtual double score_cut() const = 0;
  /// Forgets every past event (a fresh filter).
  virtual void reset() = 0;

 protected:
  EventFilter(const Geometry& g, const FilterOptions& resolved) : geometry_(g), opt_(resolved) {}
  /// Classifies n = chunk.size() >= 1 events into keep[0..n) (and score[0..n) when non-null).
  virtual void run(const EventBuffer& chunk, uint8_t* keep, float* score) = 0;

 private:
  Geometry geometry_;
  FilterOptions opt_;
};

/// A filter for a sensor of geometry `g` (must be known). Throws std::invalid_argument for an
/// unknown method (the message lists the methods), an option the method does not take, or a
/// value out of range.
std::unique_ptr<EventFilter> make_filter(const std::string& method, const Geometry& g,
                                         const FilterOptions& opt = {});

// ---------------------------------------------------------------------------------------------
// The methods. Defaults are in brackets; "sweep" is MethodInfo::sweep.
// ---------------------------------------------------------------------------------------------

/// baf - Background Activity Filter.
/// Source: T. Delbruck, "Frame-free dynamic digital vision", Intl. Symp. on Secure-Life
/// Electronics 2008; jAER BackgroundActivityFilter (current form, on AbstractNoiseFilter).
/// State: one int32 per pixel: the time (and polarity) of that pixel's own last event.
/// (The original 2008 code instead wrote each event's timestamp into its 8 neighbours' cells
/// and tested the event's own cell; jAER replaced it with this equivalent "own cell, read the
/// neighbours" form, which also handles the border pixels the old form skipped.)
/// Rule: keep the event if at least one pixel of its (2r+1)^2 neighbourhood other than itself
/// had an event within dt; then store the event's time at its own pixel (kept or not). The
/// pixel's own previous event is not support (jAER's filterHotPixels, on by default).
/// Polarity: ignored [match_polarity = false] (jAER's BAF has no polarity test).
/// Parameters: dt_us [2000], radius [1], match_polarity [false]. jAER's default dt is 25 ms;
/// we use E-MLB's 2 ms correlation time for every timestamp-map filter so that they compare at
/// the same window (rain and fast motion; 25 ms lets ~20 % of 1 Hz/pixel noise through).
/// Score: -(age in us of the newest neighbour event, of any age), -inf if none ever; cut -dt.
/// The state does not depend on dt, so thresholding the score at -dt' reproduces a run at dt'.
/// Sweep: dt_us (score_spans_sweep).

/// stcf - Spatio-Temporal Correlation Filter.
/// Source: jAER SpatioTemporalCorrelationFilter (Delbruck et al., Telluride 2017; published in
/// S. Guo and T. Delbruck, "Low cost and latency event camera background activity denoising",
/// IEEE T-PAMI 2022, doi:10.1109/TPAMI.2022.3152999).
/// State: per pixel, the time and polarity of its last event (one int32: time << 1 | p).
/// Rule: count the pixels of the (2r+1)^2 neighbourhood, itself excluded, whose last event is
/// within dt (and of the same polarity when matching); keep the event if the count >= k; then
/// store the event at its pixel (kept or not).
/// Parameters: dt_us [2000] (jAER: 25 ms), k [2] (jAER numMustBeCorrelated 2), radius [1],
/// match_polarity [true] (jAER polaritiesMustMatch true).
/// Score: -(age in us of the k-th newest (same-polarity) neighbour event), -inf with fewer than
/// k ever; cut -dt. Sweep: dt_us (score_spans_sweep, as for BAF).

/// knoise - Khodamoradi's O(N)-space filter.
/// Source: A. Khodamoradi and R. Kastner, "O(N)-space spatiotemporal filter for reducing noise
/// in neuromorphic vision sensors", IEEE Trans. Emerging Topics in Computing 2018,
/// doi:10.1109/TETC.2017.2788865; jAER OrderNBackgroundActivityFilter; E-MLB KhodamoradiNoise
/// (the rule used here).
/// State: O(W + H): for every column x the last event in that column (its row y, time,
/// polarity), for every row y the last event in that row (its column x, time, polarity).
/// Rule: look at the memories of columns x-1, x, x+1 and rows y-1, y, y+1 (those that exist).
/// Each memory whose event is within dt (same polarity when matching) and lies in the event's
/// 8-neighbourhood (for columns x-1/x+1 a row within y-1..y+1, for column x the row y-1 or y+1,
/// likewise for rows) adds one support; keep the event if support >= k. Then the event replaces
/// the memories of its column and row. A pixel's own previous event is not support (column x
/// at row y is excluded). One past event can add two supports (via its row and its column), as
/// in E-MLB. Unlike jAER's version, border events are judged (jAER removes them all).
/// Parameters: dt_us [2000] (E-MLB 2 ms; jAER 10 ms), k [1] (E-MLB intThreshold),
/// match_polarity [true] (E-MLB and the paper compare polarities).
/// Score: support count (0..6); cut k. Sweep: dt_us.

/// ynoise - event density filter ("YNoise" in E-MLB).
/// Source: Y. Feng, H. Lv, H. Liu, Y. Zhang, Y. Xiao, C. Han, "Event density based denoising
/// method for dynamic vision sensor", Applied Sciences 10(6), 2020; E-MLB YangNoise (the rule
/// used here: the density step; the paper's second, hot-pixel step is not part of it).
/// State: per pixel, the time and polarity of its last event.
/// Rule: density = number of pixels of the (2r+1)^2 neighbourhood, the event's own pixel
/// included (as in E-MLB), whose last event is within dt (same polarity when matching); keep
/// the event if density >= threshold. Then store the event at its pixel.
/// Parameters: dt_us [2000], radius [1], threshold [1] (E-MLB duration 2 ms, searchRadius 1,
/// intThreshold 1), match_polarity [true] (E-MLB).
/// Score: the density; cut threshold. Sweep: dt_us.

/// ts - time-surface filter (as in E-MLB's TimeSurface).
/// Source: E-MLB TimeSurface (time surfaces after Lagorce et al., HOTS, IEEE TPAMI 2017).
/// State: one timestamp surface per polarity (a single shared surface when polarity is not
/// matched): the time of each pixel's last event of that polarity.
/// Rule: over the (2r+1)^2 neighbourhood on the event's polarity surface, its own pixel
/// included, take the pixels that ever had an event; surface = mean of exp(-(t - T)/tau) over
/// them (0 if none; a future T counts as age 0). Keep the event if surface >= threshold. Then
/// store the event's time on its polarity's surface. (Pixels that fired long ago stay in the
/// mean with a value near 0, so old structure dilutes support: E-MLB's definition.)
/// Parameters: dt_us = tau [2000] (E-MLB config duration 2 ms), radius [1], threshold [0.2],
/// match_polarity [true] (separate surfaces, as E-MLB).
/// exp is evaluated by a polynomial (relative error < 3e-7, arguments below -87 taken as -87).
/// Score: the surface value; cut threshold. Sweep: threshold (score_spans_sweep).

/// dwf - Double Window Filter; fwf - Fixed Window Filter (its single-window variant).
/// Source: S. Guo and T. Delbruck, "Low cost and latency event camera background activity
/// denoising", IEEE T-PAMI 2022; jAER DoubleWindowFilter; E-MLB DoubleWindowFilter.
/// State: DWF: two FIFOs of the addresses (x, y) of the last L events classified as signal and
/// the last L classified as noise; FWF: one FIFO of the last L events. No timestamps: the
/// windows' recency is their memory.
/// Rule: count the stored events within L1 distance |dx| + |dy| <= radius of the event (both
/// windows for DWF); keep the event if count >= k. Then DWF pushes the event into the signal
/// FIFO if kept, else the noise FIFO; FWF pushes every event. The oldest entry falls out. A
/// stored event at the event's own pixel counts (distance 0), as in both sources. Empty slots
/// (start, reset) count as nothing: E-MLB starts with its windows full of (0, 0) events and
/// jAER removes the first L events to fill them; neither is reproduced.
/// Parameters: window L [36] (E-MLB bufferSize 36 per window; jAER 512 in all), radius sigma
/// [9] (E-MLB searchRadius 9, inclusive; jAER disThr 5, strict), k [1].
/// Polarity: ignored (not stored by either source).
/// Score: the count of nearby stored events; cut k. Sweep: radius.

}  // namespace premamba::filters
