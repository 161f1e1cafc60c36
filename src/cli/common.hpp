// Flags and helpers shared by the subcommands (thin layer: parse, call the library, report).
// Nothing here needs LibTorch: the runtime binary (`premamba`) is built from it; what the
// model commands share on top is cli/model_flags.hpp.
#pragma once

#include <cstdio>

#include <CLI/CLI.hpp>

#include <chrono>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <functional>
#include <memory>

#include "premamba/derainer.hpp"
#include "premamba/io.hpp"
#include "premamba/metrics.hpp"
#include "premamba/profile.hpp"
#include "premamba/threshold.hpp"

namespace premamba::cli {

/// Input flags every command that reads events takes.
struct InputFlags {
  std::string format = "auto";
  std::string geometry;  // "WxH"
  std::string time_unit = "auto";
  std::string evt3_time = "openeb";
  void add_to(CLI::App& app);
  ReadOptions options() const;
};

/// Events per read_chunk of the commands that stream a file: a reader sizes (and zero-fills) its
/// chunk for this many, so 1 M cost a 5 000-event file 20 ms and 13 MB; 64 K stays in the
/// cache and takes the same time per event on long files.
constexpr size_t kChunkEvents = size_t(1) << 16;

/// "100ms", "0.5s", "2500us", "3min"; a bare number is microseconds. Throws std::invalid_argument.
int64_t parse_duration_us(const std::string& s);
Geometry parse_geometry(const std::string& s);  // "1280x720"
/// The items of a comma-separated list, in order ("" is one empty item).
std::vector<std::string> split_commas(const std::string& s);
/// All of `item` as a number (std::stod), or nothing: empty, not a number, characters after it.
std::optional<double> parse_number(const std::string& item);
/// "0.3,0.5,0.7" -> numbers, in the order given (the library checks their range: thresholds,
/// weights). Throws std::invalid_argument naming `flag` for an item that is not a number (""
/// included).
std::vector<double> parse_numbers(const std::string& text, const std::string& flag = "--threshold");
/// --threshold-rule fixed|adaptive (derain, eval) into `rule`, "" when not given; the flag's
/// value as the library's option (none: the model's rule).
void add_threshold_rule_option(CLI::App& cmd, std::string& rule);
std::optional<ThresholdRule> threshold_rule_flag(const std::string& rule);
/// Throws std::invalid_argument when OUT names the same file as IN (also through links or
/// another spelling of the path): the output would replace the user's recording.
void refuse_output_over_input(const std::string& in, const std::string& out);
std::string human_count(double n);           // 1.23 M
std::string human_duration(double seconds);  // 1 h 02 min, 3.2 s, 850 ms

/// Progress on stderr (only when stderr is a terminal, or forced): events, events/s, ETA.
class Progress {
 public:
  explicit Progress(std::string what, bool enabled);
  void update(uint64_t events, double fraction);  // fraction in [0, 1] or < 0 if unknown
  void done(uint64_t events);

 private:
  std::string what_;
  bool enabled_;
  std::chrono::steady_clock::time_point start_, last_;
};
bool stderr_is_terminal();

/// "labels in the input: SR ... NR ... DA ..." for a command's decisions on a labelled input
/// (nothing when the input had no labels).
/// To `out` (stdout; stderr where stdout carries the events: OUT "-").
void print_label_scores(const Confusion& c, std::FILE* out = stdout);

/// The per-op table of a profile: time, share, GFLOP, GFLOP/s, GB/s, FLOP per byte.
void print_op_profile(const premamba::OpProfile& ops, std::FILE* out = stdout);

/// `--profile`: while `on`, every op's time and FLOPs are recorded into `ops` (the scopes of
/// premamba/profile.hpp and flops.hpp for the object's lifetime).
struct ProfileRecording {
  premamba::OpProfile ops;
  premamba::FlopCount flops;
  std::optional<premamba::OpProfileScope> op_scope;
  std::optional<premamba::FlopScope> flop_scope;
  explicit ProfileRecording(bool on) {
    if (on) {
      op_scope.emplace(ops);
      flop_scope.emplace(flops);
    }
  }
};

using Command = std::function<int()>;
// The commands of the runtime binary (no LibTorch).
void register_info(CLI::App& app, Command& run);
void register_convert(CLI::App& app, Command& run);
void register_render(CLI::App& app, Command& run);
void register_filter(CLI::App& app, Command& run);
void register_derain(CLI::App& app, Command& run);

/// How `derain --engine reference` builds its Derainer (on the LibTorch modules): set by
/// premamba-torch's main; empty in premamba, which hands such runs over.
using ReferenceDerainer =
    std::function<std::unique_ptr<Derainer>(const std::string& model, const DerainerOptions&)>;
ReferenceDerainer& reference_derainer();

}  // namespace premamba::cli
