#include "premamba/checkpoint.hpp"

#include <cstring>
#include <filesystem>
#include <set>
#include <sstream>

#include "io/io_internal.hpp"
#include "io/zip.hpp"
#include "premamba/error.hpp"
#include "premamba/pickle_torch.hpp"
#include "runtime/pickle.hpp"

namespace premamba {

const torch::Tensor* Checkpoint::find(const std::string& key) const {
  for (const auto& kv : state_dict)
    if (kv.first == key) return &kv.second;
  return nullptr;
}

int64_t Checkpoint::parameter_count() const {
  int64_t n = 0;
  for (const auto& [k, t] : state_dict) {
    const bool bn_stat = k.size() > 13 && (k.rfind(".running_mean") == k.size() - 13 ||
                                           k.rfind(".running_var") == k.size() - 12);
    const bool tracked = k.find("num_batches_tracked") != std::string::npos;
    if (t.is_floating_point() && !bn_stat && !tracked) n += t.numel();
  }
  return n;
}

void load_into(torch::nn::Module& module, const Checkpoint& ck, const std::string& prefix,
               bool strict) {
  std::vector<std::string> missing, misshaped, unexpected, wrong_dtype;
  std::set<std::string> used;
  torch::NoGradGuard no_grad;
  auto copy = [&](const std::string& name, torch::Tensor& dst) {
    const std::string key = prefix + name;
    const torch::Tensor* src = ck.find(key);
    if (!src) {
      missing.push_back(key);
      return;
    }
    used.insert(key);
    if (src->sizes() != dst.sizes()) {
      std::ostringstream os;
      os << key << " (checkpoint " << src->sizes() << ", model " << dst.sizes() << ")";
      misshaped.push_back(os.str());
      return;
    }
    if (src->scalar_type() != dst.scalar_type()) {
      wrong_dtype.push_back(key + " (checkpoint " + std::string(c10::toString(src->scalar_type())) +
                            ", model " + std::string(c10::toString(dst.scalar_type())) + ")");
      return;
    }
    dst.copy_(*src);
  };
  for (auto& p : module.named_parameters(true)) copy(p.key(), p.value());
  for (auto& b : module.named_buffers(true)) copy(b.key(), b.value());
  for (const auto& kv : ck.state_dict)
    if (kv.first.rfind(prefix, 0) == 0 && !used.count(kv.first)) unexpected.push_back(kv.first);
  if (!strict && misshaped.empty() && wrong_dtype.empty()) return;
  if (missing.empty() && misshaped.empty() && unexpected.empty() && wrong_dtype.empty()) return;
  std::string msg = ck.path + ": checkpoint does not fit the model (prefix '" + prefix + "'):";
  auto list = [&](const char* what, const std::vector<std::string>& v) {
    if (v.empty()) return;
    msg += std::string(" ") + what + " " + std::to_string(v.size()) + ":";
    for (const auto& k : v) msg += " " + k;
    msg += ";";
  };
  list("missing", missing);
  list("unexpected", unexpected);
  list("mis-shaped", misshaped);
  list("of the wrong dtype", wrong_dtype);
  throw std::invalid_argument(msg);
}

namespace {
Checkpoint checkpoint_of(ModelFile f) {
  Checkpoint ck;
  ck.path = std::move(f.path);
  ck.epoch = f.epoch;
  ck.threshold = f.threshold;
  ck.threshold_rule = f.threshold_rule;
  for (auto& [name, a] : f.state_dict) ck.state_dict.emplace_back(name, pickle::to_tensor(*a));
  return ck;
}
std::vector<std::pair<std::string, torch::Tensor>> tensors_of(
    const std::vector<std::pair<std::string, pickle::ArrayPtr>>& arrays) {
  std::vector<std::pair<std::string, torch::Tensor>> out;
  for (const auto& [name, a] : arrays) out.emplace_back(name, pickle::to_tensor(*a));
  return out;
}
}  // namespace

Checkpoint load_checkpoint(const std::string& path) {
  return checkpoint_of(read_model_file(path));
}

void write_calibrated_checkpoint(const std::string& in, const std::string& out, double threshold,
                                 pickle::ValuePtr calibration, ThresholdRule rule) {
  if (!is_rain_threshold(threshold))
    throw std::invalid_argument(out + ": threshold " + std::to_string(threshold) +
                                " is not a probability in [0, 1)");
  const pickle::ValuePtr src = load_pickle(in);
  model_file_from_root(in, src);  // the same checks as a model load: a state dict of tensors
  // The model and our own data only: an official file's scheduler pickles objects that refer
  // back to themselves, and the copy is for inference (training resumes from the original).
  auto root = pickle::dict();
  const pickle::ValuePtr sd = src->get("state_dict");
  for (const char* key : {"epoch", "best_metric_value"})
    if (sd && src->get(key)) root->set(key, src->get(key));
  root->set("state_dict", sd ? sd : src);  // a bare state dict is wrapped
  pickle::ValuePtr ours = sd ? src->get("premamba") : nullptr;
  if (!ours || ours->kind != pickle::Value::Kind::Dict) ours = pickle::dict();
  root->set("premamba", ours);
  ours->set("threshold", pickle::real(threshold));
  ours->set("threshold_rule", pickle::str(to_string(rule)));
  ours->set("calibration", calibration ? calibration : pickle::none());
  save_pickle(out, *root, archive_name(out));
}

TrainingCheckpoint load_training_checkpoint(const std::string& path) {
  TrainingCheckpoint ck;
  ck.root = load_pickle(path);
  const auto& root = *ck.root;
  if (root.kind != pickle::Value::Kind::Dict || !root.get("state_dict"))
    throw FormatError(path, "data.pkl",
                      "expected a dict with a state_dict, found a " + root.describe());
  ck.state_dict = tensors_of(state_dict_arrays(path, *root.get("state_dict")));
  auto field = [&](const char* key) -> pickle::ValuePtr {
    auto v = root.get(key);
    return v && v->kind != pickle::Value::Kind::None ? v : nullptr;
  };
  try {
    if (auto e = field("epoch")) ck.epoch = e->as_int();
    if (auto b = field("best_metric_value")) ck.best_metric_value = b->as_float();
  } catch (const std::invalid_argument& e) {
    throw FormatError(path, "data.pkl", std::string("epoch / best_metric_value: ") + e.what());
  }
  ck.optimizer = field("optimizer");
  ck.scheduler = field("scheduler");
  ck.extra = field("premamba");
  return ck;
}

std::vector<std::pair<std::string, torch::Tensor>> state_dict_of(const torch::nn::Module& module) {
  std::vector<std::pair<std::string, torch::Tensor>> out;
  for (const auto& p : module.named_parameters(true)) out.emplace_back(p.key(), p.value());
  for (const auto& b : module.named_buffers(true)) out.emplace_back(b.key(), b.value());
  return out;
}

void save_checkpoint(const std::string& path, const TrainingCheckpoint& ck) {
  using namespace pickle;
  auto sd = ordered_dict();
  for (const auto& [k, t] : ck.state_dict) {
    if (!t.defined())
      throw std::invalid_argument(path + ": state_dict entry '" + k + "' is undefined");
    sd->items.push_back(str("module." + k));
    sd->items.push_back(tensor(t));
  }
  auto root = dict();
  root->set("epoch", integer(ck.epoch));
  root->set("state_dict", sd);
  root->set("optimizer", ck.optimizer ? ck.optimizer : none());
  root->set("scheduler", ck.scheduler ? ck.scheduler : none());
  root->set("scaler", none());  // no AMP grad scaler (the official key, None when unused)
  root->set("best_metric_value", real(ck.best_metric_value));
  if (ck.extra) root->set("premamba", ck.extra);
  save_pickle(path, *root, archive_name(path));
}

}  // namespace premamba
