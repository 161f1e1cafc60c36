// torch.save archives without LibTorch (model_file.hpp).
#include "premamba/model_file.hpp"

#include <cstring>
#include <filesystem>

#include "io/io_internal.hpp"
#include "io/zip.hpp"
#include "premamba/atomic_file.hpp"
#include "premamba/error.hpp"
#include "runtime/pickle.hpp"

namespace premamba {

/// The archive folder inside the zip: torch.save names it after the file's stem.
std::string archive_name(const std::string& path) {
  std::string stem = std::filesystem::path(path).stem().string();
  if (stem.empty() || stem.find_first_of("/\\") != std::string::npos) stem = "archive";
  return stem;
}

namespace {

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
  const pickle::StorageLoader load = [&](const std::string& key, pickle::DType dt, int64_t numel) {
    const io::ZipEntry* e = find_entry(prefix + "data/" + key);
    if (!e) throw FormatError(path, "storage " + key, "missing from the archive");
    const auto bytes = io::zip_read(*src, *e);
    const int64_t elem = int64_t(pickle::element_size(dt));
    if (int64_t(bytes.size()) != numel * elem)
      throw FormatError(path, "storage " + key,
                        std::to_string(bytes.size()) + " bytes, expected " + std::to_string(numel) +
                            " elements of " + std::to_string(elem) + " bytes");
    auto storage = std::make_shared<pickle::Array>();
    storage->dtype = dt;
    storage->shape = {numel};
    storage->bytes = bytes;
    return pickle::ArrayPtr(std::move(storage));
  };
  return pickle::unpickle(program, path + ":" + pkl->name, load);
}

}  // namespace

std::vector<std::pair<std::string, pickle::ArrayPtr>> state_dict_arrays(const std::string& path,
                                                                        const pickle::Value& sd) {
  if (sd.kind != pickle::Value::Kind::Dict)
    throw FormatError(path, "data.pkl",
                      "expected a dict with a state_dict, found a " + sd.describe());
  std::vector<std::pair<std::string, pickle::ArrayPtr>> out;
  for (size_t k = 0; k + 1 < sd.items.size(); k += 2) {
    const auto& key = sd.items[k];
    const auto& val = sd.items[k + 1];
    if (key->kind != pickle::Value::Kind::String || val->kind != pickle::Value::Kind::Tensor)
      throw FormatError(
          path, "state_dict entry " + std::to_string(k / 2),
          "expected str -> tensor, found " + key->describe() + " -> " + val->describe());
    std::string name = key->s;
    if (name.rfind("module.", 0) == 0) name.erase(0, 7);  // DataParallel / DDP prefix
    out.emplace_back(std::move(name), val->array);
  }
  if (out.empty()) throw FormatError(path, "state_dict", "is empty");
  return out;
}

// load_checkpoint's checks and fields, on a root already read (write_calibrated_checkpoint reads
// its input once).
ModelFile model_file_from_root(const std::string& path, const pickle::ValuePtr& root) {
  ModelFile ck;
  ck.path = path;
  pickle::ValuePtr sd = root->get("state_dict");
  if (!sd) sd = root;  // a bare state dict
  if (auto e = root->get("epoch"); e && e->kind == pickle::Value::Kind::Int) ck.epoch = e->i;
  ck.state_dict = state_dict_arrays(path, *sd);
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

pickle::ValuePtr load_pickle(const std::string& path) {
  return read_root(path);
}

ModelFile read_model_file(const std::string& path) {
  return model_file_from_root(path, read_root(path));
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
    z.add_stored(archive + "/data/" + key, t->bytes.data(), t->bytes.size(), 64);
  const std::string version = "3\n";
  z.add_stored(archive + "/version", reinterpret_cast<const uint8_t*>(version.data()),
               version.size(), 64);
  const auto image = z.finish();
  io::AtomicFile f(path);
  f.write(image.data(), image.size());
  f.commit();
}

}  // namespace premamba
