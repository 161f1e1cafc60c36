// TrainConfig <-> JSON (the file given to `premamba train --config`, and `--set` overrides).
#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <stdexcept>

#include "premamba/train.hpp"

namespace premamba {

namespace {

using nlohmann::json;

json to_json(const TrainConfig& c) {
  const AugmentOptions& a = c.augment;
  const LossOptions& l = c.loss;
  return json{
      {"train_roots", c.train_roots},
      {"val_roots", c.val_roots},
      {"train_split", c.train_split},
      {"val_split", c.val_split},
      {"num_windows", c.num_windows},
      {"data_cache_mib", c.data_cache_mib},
      {"batch_size", c.batch_size},
      {"accumulate", c.accumulate},
      {"epochs", c.epochs},
      {"data_loop", c.data_loop},
      {"max_steps", c.max_steps},
      {"checkpoint_steps", c.checkpoint_steps},
      {"lr", c.lr},
      {"weight_decay", c.weight_decay},
      {"block_lr_scale", c.block_lr_scale},
      {"pct_start", c.pct_start},
      {"div_factor", c.div_factor},
      {"final_div_factor", c.final_div_factor},
      {"drop_path", c.drop_path},
      {"stdf_dropout", c.stdf_dropout},
      {"augment",
       {{"augment", a.augment},
        {"rotate_p", a.rotate_p},
        {"rotate_angle", a.rotate_angle},
        {"scale_lo", a.scale_lo},
        {"scale_hi", a.scale_hi},
        {"flip_p", a.flip_p},
        {"jitter_sigma", a.jitter_sigma},
        {"jitter_clip", a.jitter_clip},
        {"grid_size", a.grid_size},
        {"crop_rate", a.crop_rate},
        {"point_max", a.point_max},
        {"dry_p", a.dry_p}}},
      {"dry_p_by_root", c.dry_p_by_root},
      {"loss",
       {{"ce_balance", to_string(l.ce_balance)},
        {"ce_weight", l.ce_weight},
        {"frequency_weight", l.frequency_weight},
        {"frequency", to_string(l.frequency)},
        {"lovasz_weight", l.lovasz_weight}}},
      {"eval_every", c.eval_every},
      {"max_val_samples", c.max_val_samples},
      {"best_by", c.best_by},
      {"val_min_sr", c.val_min_sr},
      {"val_threshold_rule", to_string(c.val_threshold_rule)},
      {"val_dry", c.val_dry},
      {"val_dry_min_sr", c.val_dry_min_sr},
      {"val_dry_windows", c.val_dry_windows},
      {"seed", c.seed},
      {"out_dir", c.out_dir},
      {"finetune", c.finetune},
      {"resume", c.resume},
      {"progress", c.progress},
      {"world_size", c.world_size},
      {"rank", c.rank},
      {"master", c.master},
  };
}

template <class T>
void take(const json& j, const char* key, T& field, const std::string& where) {
  const auto it = j.find(key);
  if (it == j.end()) return;
  try {
    field = it->get<T>();
  } catch (const json::exception& e) {
    throw std::invalid_argument(where + ": field '" + key + "' has the wrong type (" +
                                it->type_name() + "): " + e.what());
  }
}

// A field holding a name: the area's own parser (one list of names) turns it into the value,
// and its error gains the file and field.
template <class T, class Parse>
void take_named(const json& j, const char* key, T& field, const std::string& name,
                const std::string& where, Parse parse) {
  std::string value = name;
  take(j, key, value, where);
  try {
    field = parse(value);
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(where + ": " + key + " '" + value + "': " + e.what());
  }
}

void check_keys(const json& j, const json& known, const std::string& where) {
  if (!j.is_object()) throw std::invalid_argument(where + ": expected a JSON object");
  for (auto it = j.begin(); it != j.end(); ++it)
    if (!known.contains(it.key()))
      throw std::invalid_argument(where + ": unknown field '" + it.key() + "'");
}

// "<what> <value> is not a share in [0, 1]" unless 0 <= value <= 1 (NaN included).
void require_share(double value, const std::string& what) {
  if (!(value >= 0 && value <= 1))
    throw std::invalid_argument(fmt::format("{} {} is not a share in [0, 1]", what, value));
}

TrainConfig from_json_object(const json& j, const std::string& origin, TrainConfig c) {
  const json known = to_json(c);
  check_keys(j, known, origin);
  take(j, "train_roots", c.train_roots, origin);
  take(j, "val_roots", c.val_roots, origin);
  take(j, "train_split", c.train_split, origin);
  take(j, "val_split", c.val_split, origin);
  take(j, "num_windows", c.num_windows, origin);
  take(j, "data_cache_mib", c.data_cache_mib, origin);
  take(j, "batch_size", c.batch_size, origin);
  take(j, "accumulate", c.accumulate, origin);
  take(j, "epochs", c.epochs, origin);
  take(j, "data_loop", c.data_loop, origin);
  take(j, "max_steps", c.max_steps, origin);
  take(j, "checkpoint_steps", c.checkpoint_steps, origin);
  take(j, "lr", c.lr, origin);
  take(j, "weight_decay", c.weight_decay, origin);
  take(j, "block_lr_scale", c.block_lr_scale, origin);
  take(j, "pct_start", c.pct_start, origin);
  take(j, "div_factor", c.div_factor, origin);
  take(j, "final_div_factor", c.final_div_factor, origin);
  take(j, "drop_path", c.drop_path, origin);
  take(j, "stdf_dropout", c.stdf_dropout, origin);
  if (j.contains("augment")) {
    const json& a = j["augment"];
    const std::string w = origin + ": augment";
    check_keys(a, known["augment"], w);
    AugmentOptions& o = c.augment;
    take(a, "augment", o.augment, w);
    take(a, "rotate_p", o.rotate_p, w);
    take(a, "rotate_angle", o.rotate_angle, w);
    take(a, "scale_lo", o.scale_lo, w);
    take(a, "scale_hi", o.scale_hi, w);
    take(a, "flip_p", o.flip_p, w);
    take(a, "jitter_sigma", o.jitter_sigma, w);
    take(a, "jitter_clip", o.jitter_clip, w);
    take(a, "grid_size", o.grid_size, w);
    take(a, "crop_rate", o.crop_rate, w);
    take(a, "point_max", o.point_max, w);
    take(a, "dry_p", o.dry_p, w);
  }
  take(j, "dry_p_by_root", c.dry_p_by_root, origin);
  if (j.contains("loss")) {
    const json& l = j["loss"];
    const std::string w = origin + ": loss";
    check_keys(l, known["loss"], w);
    take(l, "ce_weight", c.loss.ce_weight, w);
    take(l, "frequency_weight", c.loss.frequency_weight, w);
    take(l, "lovasz_weight", c.loss.lovasz_weight, w);
    take_named(l, "frequency", c.loss.frequency, to_string(c.loss.frequency), w,
               parse_frequency_mode);
    take_named(l, "ce_balance", c.loss.ce_balance, to_string(c.loss.ce_balance), w,
               parse_ce_balance);
  }
  take(j, "eval_every", c.eval_every, origin);
  take(j, "max_val_samples", c.max_val_samples, origin);
  take(j, "best_by", c.best_by, origin);
  take(j, "val_min_sr", c.val_min_sr, origin);
  take(j, "val_dry", c.val_dry, origin);
  take(j, "val_dry_min_sr", c.val_dry_min_sr, origin);
  take(j, "val_dry_windows", c.val_dry_windows, origin);
  take_named(j, "val_threshold_rule", c.val_threshold_rule, to_string(c.val_threshold_rule), origin,
             parse_threshold_rule);
  take(j, "seed", c.seed, origin);
  take(j, "out_dir", c.out_dir, origin);
  take(j, "finetune", c.finetune, origin);
  take(j, "resume", c.resume, origin);
  take(j, "progress", c.progress, origin);
  take(j, "world_size", c.world_size, origin);
  take(j, "rank", c.rank, origin);
  take(j, "master", c.master, origin);
  if (c.batch_size < 1) throw std::invalid_argument(origin + ": batch_size must be >= 1");
  if (c.epochs < 1) throw std::invalid_argument(origin + ": epochs must be >= 1");
  if (c.num_windows < 1) throw std::invalid_argument(origin + ": num_windows must be >= 1");
  if (c.data_cache_mib < 0)
    throw std::invalid_argument(origin + ": data_cache_mib must be >= 0, got " +
                                std::to_string(c.data_cache_mib));
  if (c.world_size < 1 || c.rank < 0 || c.rank >= c.world_size)
    throw std::invalid_argument(origin + ": rank " + std::to_string(c.rank) +
                                " is outside world_size " + std::to_string(c.world_size));
  if (c.best_by != "da" && c.best_by != "calibrated_da")
    throw std::invalid_argument(origin + ": best_by '" + c.best_by +
                                "' (expected da or calibrated_da)");
  require_share(c.val_min_sr, origin + ": val_min_sr");
  require_share(c.val_dry_min_sr, origin + ": val_dry_min_sr");
  if (c.val_dry_windows < 0)
    throw std::invalid_argument(origin + ": val_dry_windows must be >= 0, got " +
                                std::to_string(c.val_dry_windows));
  require_share(c.augment.dry_p, origin + ": augment: dry_p");
  for (const auto& [root, p] : c.dry_p_by_root) {
    if (std::find(c.train_roots.begin(), c.train_roots.end(), root) == c.train_roots.end())
      throw std::invalid_argument(
          fmt::format("{}: dry_p_by_root: '{}' is not one of train_roots", origin, root));
    require_share(p, fmt::format("{}: dry_p_by_root: '{}':", origin, root));
  }
  if (c.accumulate < 1) throw std::invalid_argument(origin + ": accumulate must be >= 1");
  if (c.batch_size % (c.world_size * c.accumulate) != 0)
    throw std::invalid_argument(origin + ": batch_size " + std::to_string(c.batch_size) +
                                " is not divisible by world_size x accumulate = " +
                                std::to_string(c.world_size * c.accumulate));
  return c;
}

}  // namespace

std::string best_rule(const TrainConfig& c) {
  // The val data are part of the rule: a figure on other data is not comparable.
  const std::string val = fmt::format("; val {} (split {}, max_val_samples {})",
                                      fmt::join(c.val_roots, ", "), c.val_split, c.max_val_samples);
  if (c.best_by == "da") return "da" + val;
  // (The fixed rule's text is that of the runs from before the rule was a setting.)
  const std::string rule =
      c.val_threshold_rule == ThresholdRule::Fixed ? "" : ", adaptive threshold rule";
  // (Without dry recordings the text of the runs from before they were a setting.)
  const std::string dry =
      c.val_dry.empty() ? ""
                        : fmt::format(", dry SR >= {} on {} ({} windows each)", c.val_dry_min_sr,
                                      fmt::join(c.val_dry, ", "), c.val_dry_windows);
  return fmt::format("{}, SR >= {}{}{}, per-root means{}", c.best_by, c.val_min_sr, rule, dry, val);
}

AugmentOptions augment_for_root(const TrainConfig& c, const std::string& root) {
  AugmentOptions a = c.augment;
  if (const auto it = c.dry_p_by_root.find(root); it != c.dry_p_by_root.end()) a.dry_p = it->second;
  return a;
}

std::string config_to_json(const TrainConfig& c) {
  return to_json(c).dump(2);
}

TrainConfig config_from_json(const std::string& text, const std::string& origin, TrainConfig base) {
  json j;
  try {
    j = json::parse(text);
  } catch (const json::parse_error& e) {
    throw std::invalid_argument(origin + ": not valid JSON at byte " + std::to_string(e.byte) +
                                ": " + e.what());
  }
  return from_json_object(j, origin, std::move(base));
}

void config_set(TrainConfig& c, const std::string& assignment) {
  const size_t eq = assignment.find('=');
  if (eq == std::string::npos || eq == 0)
    throw std::invalid_argument("--set '" + assignment + "': expected key=value");
  const std::string key = assignment.substr(0, eq), text = assignment.substr(eq + 1);
  json value;
  try {
    value = json::parse(text);
  } catch (const json::parse_error&) {
    value = text;  // a bare string
  }
  json j = to_json(c);
  json* node = &j;
  size_t start = 0;
  for (size_t dot; (dot = key.find('.', start)) != std::string::npos; start = dot + 1) {
    const std::string part = key.substr(start, dot - start);
    if (!node->contains(part) || !(*node)[part].is_object())
      throw std::invalid_argument("--set: unknown section '" + part + "' in '" + key + "'");
    node = &(*node)[part];
  }
  const std::string leaf = key.substr(start);
  if (!node->contains(leaf)) throw std::invalid_argument("--set: unknown field '" + key + "'");
  // A comma-separated string sets a list field.
  if ((*node)[leaf].is_array() && value.is_string()) {
    json list = json::array();
    const std::string s = value.get<std::string>();
    for (size_t b = 0, e; b <= s.size(); b = e + 1) {
      e = s.find(',', b);
      if (e == std::string::npos) e = s.size();
      if (e > b) list.push_back(s.substr(b, e - b));
    }
    value = list;
  }
  (*node)[leaf] = value;
  c = from_json_object(j, "--set " + key, c);
}

}  // namespace premamba
