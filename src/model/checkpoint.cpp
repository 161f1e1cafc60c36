#include "premamba/checkpoint.hpp"

#include <cstring>
#include <filesystem>
#include <set>
#include <sstream>

#include "io/io_internal.hpp"
#include "io/zip.hpp"
#include "model/pickle.hpp"
#include "premamba/error.hpp"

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

/// The archive folder inside the zip: torch.save names it after the file's stem.
std::string archive_name(const std::string& path) {
  std::string stem = std::filesystem::path(path).stem().string();
  if (stem.empty() || stem.find_first_of("/\\") != std::string::npos) stem = "archive";
  return stem;
}

pickle::ValuePtr read_root(const std::string& path) {
  auto src = open_file_source(path);
  const auto entries = io::zip_list(*src, "a torch.save checkpoint (.pth)");
  const io::ZipEntry* pkl = nullptr;
  for (const auto& e : entries)
    if (e.name == "data.pkl" ||
        (e.name.size() > 9 && e.name.compare(e.name.size() - 9, 9, "/data.pkl") == 0))
      pkl = &e;
  if (!pkl)
    throw FormatError(path, "", "zip archive without data.pkl: not a torch.save checkpoint");
  const std::string prefix = pkl->name.substr(0, pkl->name.size() - 8);  // "archive/"
  auto find_entry = [&](const std::string& name) -> const io::ZipEntry* {
    for (const auto& e : entries)
      if (e.name == name) return &e;
    return nullptr;
  };
  const auto program = io::zip_read(*src, *pkl);
  const pickle::StorageLoader load = [&](const std::string& key, torch::ScalarType dt,
                                         int64_t numel) {
    const io::ZipEntry* e = find_entry(prefix + "data/" + key);
    if (!e) throw FormatError(path, "storage " + key, "missing from the archive");
    const auto bytes = io::zip_read(*src, *e);
    const int64_t elem = int64_t(c10::elementSize(dt));
    if (int64_t(bytes.size()) != numel * elem)
      throw FormatError(path, "storage " + key,
                        std::to_string(bytes.size()) + " bytes, expected " + std::to_string(numel) +
                            " elements of " + std::to_string(elem) + " bytes");
    torch::Tensor t = torch::empty({numel}, torch::TensorOptions().dtype(dt));
    std::memcpy(t.data_ptr(), bytes.data(), bytes.size());
    return t;
  };
  return pickle::unpickle(program, path + ":" + pkl->name, load);
}

std::vector<std::pair<std::string, torch::Tensor>> read_state_dict(const std::string& path,
                                                                   const pickle::Value& sd) {
  if (sd.kind != pickle::Value::Kind::Dict)
    throw FormatError(path, "data.pkl",
                      "expected a dict with a state_dict, found a " + sd.describe());
  std::vector<std::pair<std::string, torch::Tensor>> out;
  for (size_t k = 0; k + 1 < sd.items.size(); k += 2) {
    const auto& key = sd.items[k];
    const auto& val = sd.items[k + 1];
    if (key->kind != pickle::Value::Kind::String || val->kind != pickle::Value::Kind::Tensor)
      throw FormatError(
          path, "state_dict entry " + std::to_string(k / 2),
          "expected str -> tensor, found " + key->describe() + " -> " + val->describe());
    std::string name = key->s;
    if (name.rfind("module.", 0) == 0) name.erase(0, 7);  // DataParallel / DDP prefix
    out.emplace_back(std::move(name), val->tensor);
  }
  if (out.empty()) throw FormatError(path, "state_dict", "is empty");
  return out;
}

// load_checkpoint's checks and fields, on a root already read (write_calibrated_checkpoint reads
// its input once).
Checkpoint checkpoint_from_root(const std::string& path, const pickle::ValuePtr& root) {
  Checkpoint ck;
  ck.path = path;
  pickle::ValuePtr sd = root->get("state_dict");
  if (!sd) sd = root;  // a bare state dict
  if (auto e = root->get("epoch"); e && e->kind == pickle::Value::Kind::Int) ck.epoch = e->i;
  ck.state_dict = read_state_dict(path, *sd);
  if (const auto ours = root->get("premamba"))
    if (const auto t = ours->get("threshold"); t && t->kind != pickle::Value::Kind::None) {
      double v = -1;
      try {
        v = t->as_float();
      } catch (const std::invalid_argument&) {
      }
      if (!is_rain_threshold(v))
        throw FormatError(path, "premamba.threshold",
                          "expected a probability in [0, 1), found " + t->describe() +
                              (t->kind == pickle::Value::Kind::Float ? " " + std::to_string(t->f)
                                                                     : std::string()));
      ck.threshold = v;
      if (const auto r = ours->get("threshold_rule"); r && r->kind != pickle::Value::Kind::None) {
        const std::string name = r->kind == pickle::Value::Kind::String ? r->as_str() : "";
        if (name != "fixed" && name != "adaptive")
          throw FormatError(path, "premamba.threshold_rule",
                            "expected 'fixed' or 'adaptive', found " + r->describe() +
                                (name.empty() ? std::string() : " '" + name + "'"));
        ck.threshold_rule = parse_threshold_rule(name);
      }
    }
  return ck;
}

}  // namespace

pickle::ValuePtr load_pickle(const std::string& path) {
  return read_root(path);
}

Checkpoint load_checkpoint(const std::string& path) {
  return checkpoint_from_root(path, read_root(path));
}

void write_calibrated_checkpoint(const std::string& in, const std::string& out, double threshold,
                                 pickle::ValuePtr calibration, ThresholdRule rule) {
  if (!is_rain_threshold(threshold))
    throw std::invalid_argument(out + ": threshold " + std::to_string(threshold) +
                                " is not a probability in [0, 1)");
  const pickle::ValuePtr src = read_root(in);
  checkpoint_from_root(in, src);  // the same checks as a model load: a state dict of tensors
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
  ck.root = read_root(path);
  const auto& root = *ck.root;
  if (root.kind != pickle::Value::Kind::Dict || !root.get("state_dict"))
    throw FormatError(path, "data.pkl",
                      "expected a dict with a state_dict, found a " + root.describe());
  ck.state_dict = read_state_dict(path, *root.get("state_dict"));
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

void save_pickle(const std::string& path, const pickle::Value& root, const std::string& archive) {
  if (archive.empty() || archive.find('/') != std::string::npos)
    throw std::invalid_argument(path + ": archive name '" + archive + "' must be one path part");
  pickle::Pickled p;
  try {
    p = pickle::dump(root);
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(path + ": " + e.what());
  }
  io::ZipBuilder z;
  // Order and alignment as torch.save: data.pkl, the storages (64-byte aligned), version.
  z.add_stored(archive + "/data.pkl", p.program.data(), p.program.size(), 64);
  for (const auto& [key, t] : p.storages)
    z.add_stored(archive + "/data/" + key, static_cast<const uint8_t*>(t.data_ptr()),
                 size_t(t.numel()) * t.element_size(), 64);
  const std::string version = "3\n";
  z.add_stored(archive + "/version", reinterpret_cast<const uint8_t*>(version.data()),
               version.size(), 64);
  const auto image = z.finish();
  io::AtomicFile f(path);
  f.write(image.data(), image.size());
  f.commit();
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
