#include "cli/common.hpp"

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <vector>

#include <fmt/format.h>
#include <unistd.h>

#include <cmath>
#include <regex>

namespace premamba::cli {

void InputFlags::add_to(CLI::App& app) {
  app.add_option("--format", format,
                 "input format: auto (extension, then magic), npz, npy, text, evt2, evt3, dat, "
                 "aedat4, hdf5")
      ->capture_default_str();
  app.add_option("--geometry", geometry,
                 "sensor size WxH when the file has none (or to override it)");
  app.add_option("--time-unit", time_unit, "text input time column: auto, s, ms, us, ns")
      ->capture_default_str();
  app.add_option("--evt3-time", evt3_time,
                 "EVT3 timestamp rule: openeb (Prophesee's definition) or expelliarmus (that "
                 "tool's output)")
      ->capture_default_str();
}

ReadOptions InputFlags::options() const {
  ReadOptions o;
  o.format = parse_format(format);
  if (!geometry.empty()) o.geometry = parse_geometry(geometry);
  o.text_time_unit = parse_time_unit(time_unit);
  o.evt3_time_rule = parse_evt3_time_rule(evt3_time);
  return o;
}

int64_t parse_duration_us(const std::string& s) {
  static const std::regex re(R"(\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(us|ms|s|min|h)?\s*)");
  std::smatch m;
  if (!std::regex_match(s, m, re))
    throw std::invalid_argument("duration '" + s +
                                "' (expected a number with us, ms, s, min or h)");
  const double v = std::stod(m[1]);
  const std::string u = m[2];
  const double scale = u == "ms" ? 1e3 : u == "s" ? 1e6 : u == "min" ? 6e7 : u == "h" ? 3.6e9 : 1.0;
  const double us = v * scale;
  if (!std::isfinite(us) || us > 9e18)
    throw std::invalid_argument("duration '" + s + "' out of range");
  return int64_t(std::llround(us));
}

Geometry parse_geometry(const std::string& s) {
  static const std::regex re(R"((\d{1,5})[xX](\d{1,5}))");
  std::smatch m;
  if (!std::regex_match(s, m, re))
    throw std::invalid_argument("geometry '" + s + "' (expected WxH, e.g. 1280x720)");
  Geometry g{std::stoi(m[1]), std::stoi(m[2])};
  if (!g.known() || g.width > 65535 || g.height > 65535)
    throw std::invalid_argument("geometry '" + s + "' (each side must be 1..65535)");
  return g;
}

std::vector<std::string> split_commas(const std::string& s) {
  std::vector<std::string> out;
  for (size_t i = 0; i <= s.size();) {
    const size_t j = std::min(s.find(',', i), s.size());
    out.push_back(s.substr(i, j - i));
    i = j + 1;
  }
  return out;
}

std::optional<double> parse_number(const std::string& item) {
  size_t used = 0;
  double v = 0;
  try {
    v = std::stod(item, &used);
  } catch (const std::exception&) {
    return std::nullopt;
  }
  if (used != item.size()) return std::nullopt;
  return v;
}

void refuse_output_over_input(const std::string& in, const std::string& out) {
  if (is_standard_stream(in) || is_standard_stream(out)) return;  // "-": a pipe, not a file
  std::error_code ec;
  if (std::filesystem::equivalent(in, out, ec) && !ec)
    throw std::invalid_argument("OUT '" + out + "' is the input file '" + in +
                                "': refusing to replace the recording (write to another file)");
}

std::string human_count(double n) {
  if (n >= 1e9) return fmt::format("{:.2f} G", n / 1e9);
  if (n >= 1e6) return fmt::format("{:.2f} M", n / 1e6);
  if (n >= 1e3) return fmt::format("{:.2f} k", n / 1e3);
  return fmt::format("{:.0f} ", n);
}

std::string human_duration(double s) {
  if (s >= 3600) return fmt::format("{} h {:02d} min", int(s / 3600), int(std::fmod(s, 3600) / 60));
  if (s >= 60) return fmt::format("{} min {:02d} s", int(s / 60), int(std::fmod(s, 60)));
  if (s >= 1) return fmt::format("{:.3f} s", s);
  return fmt::format("{:.3f} ms", s * 1e3);
}

bool stderr_is_terminal() {
  return ::isatty(2) == 1;
}

Progress::Progress(std::string what, bool enabled)
    : what_(std::move(what)),
      enabled_(enabled),
      start_(std::chrono::steady_clock::now()),
      last_(start_) {}

void Progress::update(uint64_t events, double fraction) {
  if (!enabled_) return;
  const auto now = std::chrono::steady_clock::now();
  if (now - last_ < std::chrono::milliseconds(250)) return;
  last_ = now;
  const double el = std::chrono::duration<double>(now - start_).count();
  std::string line = fmt::format("\r{} {}events  {}ev/s", what_, human_count(double(events)),
                                 human_count(el > 0 ? double(events) / el : 0));
  if (fraction > 0 && fraction <= 1)
    line += fmt::format("  {:3.0f}%  ETA {}", 100 * fraction,
                        human_duration(el * (1 - fraction) / fraction));
  fmt::print(stderr, "{}   ", line);
  std::fflush(stderr);
}

void Progress::done(uint64_t events) {
  if (!enabled_) return;
  const double el =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  fmt::print(stderr, "\r{} {}events in {} ({}ev/s)          \n", what_, human_count(double(events)),
             human_duration(el), human_count(el > 0 ? double(events) / el : 0));
}

void print_label_scores(const Confusion& c, std::FILE* out) {
  if (!c.events()) return;
  const Score s = official_score(c);
  fmt::print(
      out,
      "labels in the input: SR {:.4f} (background kept), NR {:.4f} (rain removed), DA {:.4f}\n",
      s.sr, s.nr, s.da);
}

}  // namespace premamba::cli

namespace premamba::cli {

void add_threshold_rule_option(CLI::App& cmd, std::string& rule) {
  cmd.add_option("--threshold-rule", rule,
                 "how the threshold applies to each window: fixed, or adaptive (it rises to the "
                 "window's mean rain probability, capped at 0.9: rarely rain, a lower cut); "
                 "default: the model's calibrated rule, else fixed")
      ->check(CLI::IsMember({"fixed", "adaptive"}));
}

std::optional<ThresholdRule> threshold_rule_flag(const std::string& rule) {
  if (rule.empty()) return std::nullopt;
  return parse_threshold_rule(rule);
}

std::vector<double> parse_numbers(const std::string& text, const std::string& flag) {
  std::vector<double> out;
  for (const std::string& item : split_commas(text)) {
    const std::optional<double> v = parse_number(item);
    if (!v) throw std::invalid_argument(flag + " '" + text + "': '" + item + "' is not a number");
    out.push_back(*v);
  }
  return out;
}

void print_op_profile(const OpProfile& ops, std::FILE* out) {
  double total = 0;
  for (const auto& [name, st] : ops.ops) total += st.seconds;
  std::vector<std::pair<std::string, OpStats>> rows(ops.ops.begin(), ops.ops.end());
  std::sort(rows.begin(), rows.end(),
            [](const auto& a, const auto& b) { return a.second.seconds > b.second.seconds; });
  fmt::print(out, "{:<66} {:>8} {:>6} {:>8} {:>8} {:>7} {:>6}\n", "op", "s", "%", "GFLOP",
             "GFLOP/s", "GB/s", "F/B");
  for (const auto& [name, st] : rows) {
    const double s = std::max(st.seconds, 1e-12);
    fmt::print(out, "{:<66} {:>8.3f} {:>6.1f} {:>8.3f} {:>8.2f} {:>7.2f} {:>6.2f}\n", name,
               st.seconds, 100 * st.seconds / std::max(total, 1e-12), st.flops * 1e-9,
               st.flops * 1e-9 / s, st.bytes * 1e-9 / s, st.bytes > 0 ? st.flops / st.bytes : 0.0);
  }
}

ReferenceDerainer& reference_derainer() {
  static ReferenceDerainer f;
  return f;
}

}  // namespace premamba::cli
