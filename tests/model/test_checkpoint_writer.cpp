// Checkpoint writing: value trees and training checkpoints saved in torch.save's layout, read
// back by our reader, and accepted by a stdlib-only Python check (scripts/check_pth.py) that is
// first shown to accept the official torch.save file.
#include <cmath>
#include <filesystem>
#include <limits>

#include "golden_support.hpp"
#include "io/io_internal.hpp"
#include "io/zip.hpp"
#include "premamba/checkpoint.hpp"
#include "premamba/error.hpp"
#include "runtime/pickle.hpp"

using namespace premamba;
using namespace premamba::testing;
namespace pk = premamba::pickle;
using K = pk::Value::Kind;

namespace {

::testing::AssertionResult same(const pk::Value& a, const pk::Value& b, const std::string& at) {
  auto fail = [&](const std::string& m) {
    return ::testing::AssertionFailure()
           << at << ": " << m << " (" << a.describe() << " vs " << b.describe() << ")";
  };
  if (a.kind != b.kind) return fail("kind");
  switch (a.kind) {
    case K::Bool:
    case K::Int:
      if (a.i != b.i) return fail(std::to_string(a.i) + " != " + std::to_string(b.i));
      break;
    case K::Float:
      if (!(a.f == b.f || (std::isnan(a.f) && std::isnan(b.f))) ||
          std::signbit(a.f) != std::signbit(b.f))
        return fail("float " + std::to_string(a.f) + " != " + std::to_string(b.f));
      break;
    case K::String:
    case K::Bytes:
    case K::Global:
      if (a.s != b.s) return fail("'" + a.s + "' != '" + b.s + "'");
      break;
    case K::Tensor:
      if (a.array->dtype != b.array->dtype) return fail("dtype");
      if (a.array->shape != b.array->shape) return fail("shape");
      if (a.array->bytes != b.array->bytes) return fail("values");
      break;
    case K::Object:
      if (a.s != b.s) return fail("class");
      if (auto r = same(*a.args, *b.args, at + ".args"); !r) return r;
      break;
    default: break;
  }
  if (a.kind == K::Dict && a.ordered != b.ordered) return fail("ordered");
  if (a.items.size() != b.items.size()) return fail("item count");
  for (size_t k = 0; k < a.items.size(); ++k)
    if (auto r = same(*a.items[k], *b.items[k], at + "[" + std::to_string(k) + "]"); !r) return r;
  return ::testing::AssertionSuccess();
}

bool have_python() {
  return std::system("python3 -c 'import zipfile, pickle' >/dev/null 2>&1") == 0;
}

// Exit status of scripts/check_pth.py on `file`, its output in `out`.
int python_check(const std::string& file, const std::string& flags, std::string* out) {
  const std::string cmd =
      "python3 " + source_dir() + "/scripts/check_pth.py '" + file + "' " + flags + " 2>&1";
  std::FILE* p = ::popen(cmd.c_str(), "r");
  std::array<char, 4096> buf;
  size_t n;
  out->clear();
  while ((n = std::fread(buf.data(), 1, buf.size(), p)) > 0) out->append(buf.data(), n);
  const int st = ::pclose(p);
  return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

pk::ValuePtr every_kind() {
  using namespace pk;
  auto d = dict();
  d->set("none", none()).set("true", boolean(true)).set("false", boolean(false));
  auto ints = list();
  for (int64_t v : {int64_t(0), int64_t(1), int64_t(255), int64_t(256), int64_t(65535),
                    int64_t(65536), int64_t(-1), int64_t(-256), int64_t(INT32_MIN),
                    int64_t(INT32_MAX), int64_t(INT32_MAX) + 1, int64_t(INT32_MIN) - 1,
                    int64_t(1) << 40, -(int64_t(1) << 40), std::numeric_limits<int64_t>::max(),
                    std::numeric_limits<int64_t>::min(), int64_t(128), int64_t(-129)})
    ints->push_back(integer(v));
  d->set("ints", ints);
  d->set("floats", tuple({real(0.1), real(-0.0), real(1e300), real(-2.5e-310),
                          real(std::numeric_limits<double>::infinity()), real(std::nan(""))}));
  d->set("str", str("h\xC3\xA9llo \xE2\x82\xAC wörld"));
  d->set("empty", str(""));
  std::string all_bytes;
  for (int c = 0; c < 256; ++c) all_bytes.push_back(char(c));
  d->set("bytes", bytes(all_bytes));
  d->set("no_bytes", bytes(""));
  auto tuples = list();
  for (int n = 0; n <= 5; ++n) {
    std::vector<ValuePtr> t;
    for (int k = 0; k < n; ++k) t.push_back(integer(k * 1000));
    tuples->push_back(tuple(t));
  }
  d->set("tuples", tuples);
  auto big = list();
  for (int k = 0; k < 2500; ++k) big->push_back(integer(k));  // more than one APPENDS batch
  d->set("big_list", big);
  auto by_int = dict();
  for (int k = 0; k < 1200; ++k) by_int->set(integer(k), real(k * 0.5));  // two SETITEMS
  d->set("by_int", by_int);
  auto od = ordered_dict();
  od->set("b", integer(2)).set("a", integer(1));
  d->set("ordered", od);
  d->set("empty_ordered", ordered_dict());
  d->set("empty_dict", dict()).set("empty_list", list());
  d->set(tuple({integer(1), str("k")}), str("tuple key"));
  auto obj = std::make_shared<Value>();
  obj->kind = Value::Kind::Object;
  obj->s = "some.module.Thing";
  obj->args = tuple({integer(3)});
  d->set("object", obj);
  // Tensors of several dtypes, views included (written as contiguous copies).
  torch::manual_seed(7);
  auto m = torch::randn({4, 6});
  auto tensors = dict();
  tensors->set("f32", tensor(m));
  tensors->set("f32_transposed", tensor(m.t()));
  tensors->set("f32_strided",
               tensor(m.index({torch::indexing::Slice(1, 4, 2), torch::indexing::Slice(0, 6, 3)})));
  tensors->set("f32_expanded", tensor(torch::arange(3, torch::kFloat32).expand({5, 3})));
  tensors->set("f64", tensor(torch::randn({2, 3, 2}, torch::kFloat64).permute({2, 0, 1})));
  tensors->set("i64", tensor(torch::arange(-5, 20, torch::kInt64).slice(0, 3, 23, 4)));
  tensors->set("i32", tensor(torch::arange(0, 7, torch::kInt32)));
  tensors->set("u8", tensor(torch::arange(0, 255, torch::kUInt8)));
  tensors->set("bool", tensor(torch::rand({3, 5}) > 0.5));
  tensors->set("scalar", tensor(torch::tensor(12.0f)));
  tensors->set("empty", tensor(torch::zeros({0, 3})));
  d->set("tensors", tensors);
  return d;
}

TrainingCheckpoint training_checkpoint() {
  using namespace pk;
  TrainingCheckpoint ck;
  ck.epoch = 12;
  ck.best_metric_value = 0.9375;
  torch::manual_seed(3);
  ck.state_dict = {{"seg_head.0.weight", torch::randn({2, 16})},
                   {"seg_head.0.bias", torch::randn({2})},
                   {"bn.num_batches_tracked", torch::tensor(int64_t(77))}};
  auto state = dict();
  for (int64_t p = 0; p < 2; ++p) {
    auto s = dict();
    const auto& t = ck.state_dict[size_t(p)].second;
    s->set("step", tensor(torch::tensor(1234.0f)))
        .set("exp_avg", tensor(torch::randn_like(t)))
        .set("exp_avg_sq", tensor(torch::rand_like(t)));
    state->set(integer(p), s);
  }
  auto group = dict();
  group->set("lr", real(2e-4))
      .set("betas", tuple({real(0.9), real(0.999)}))
      .set("eps", real(1e-8))
      .set("weight_decay", real(0.05))
      .set("amsgrad", boolean(false))
      .set("foreach", none())
      .set("maximize", boolean(false))
      .set("capturable", boolean(false))
      .set("initial_lr", real(8e-5))
      .set("max_lr", real(2e-3))
      .set("min_lr", real(8e-9))
      .set("base_momentum", real(0.85))
      .set("max_momentum", real(0.95))
      .set("params", list({integer(0), integer(1)}));
  auto opt = dict();
  opt->set("state", state).set("param_groups", list({group}));
  ck.optimizer = opt;
  auto phase = [](double end) {
    auto p = dict();
    p->set("end_step", real(end))
        .set("start_lr", str("initial_lr"))
        .set("end_lr", str("max_lr"))
        .set("start_momentum", str("max_momentum"))
        .set("end_momentum", str("base_momentum"));
    return p;
  };
  auto sched = dict();
  sched->set("total_steps", integer(4500))
      .set("_schedule_phases", list({phase(224), phase(4499)}))
      .set("cycle_momentum", boolean(true))
      .set("use_beta1", boolean(true))
      .set("base_lrs", list({real(8e-5)}))
      .set("last_epoch", integer(1234))
      .set("_step_count", integer(1235))
      .set("verbose", boolean(false))
      .set("_get_lr_called_within_step", boolean(false))
      .set("_last_lr", list({real(2e-4)}));
  ck.scheduler = sched;
  auto extra = dict();
  extra->set("rng", str("mt19937_64 5489 1 2 3")).set("global_step", integer(1234));
  ck.extra = extra;
  return ck;
}

// Every member of a written archive: stored, data at a multiple of 64.
void expect_aligned(const std::string& path) {
  auto src = open_file_source(path);
  const auto bytes = file_bytes(path);
  for (const auto& e : io::zip_list(*src)) {
    EXPECT_EQ(e.method, 0) << e.name;
    const uint8_t* h = bytes.data() + e.local_header_offset;
    const uint64_t data = e.local_header_offset + 30 + (h[26] | h[27] << 8) + (h[28] | h[29] << 8);
    EXPECT_EQ(data % 64, 0u) << e.name;
  }
}

}  // namespace

TEST(CheckpointWriter, ValueTreeOfEveryKindRoundTrips) {
  TempDir dir;
  const auto tree = every_kind();
  save_pickle(dir.file("tree.pth"), *tree);
  const auto back = load_pickle(dir.file("tree.pth"));
  // Views come back as equal contiguous tensors.
  EXPECT_TRUE(same(*tree, *back, "root"));
  expect_aligned(dir.file("tree.pth"));
  auto src = open_file_source(dir.file("tree.pth"));
  const auto entries = io::zip_list(*src);
  ASSERT_GE(entries.size(), 3u);
  EXPECT_EQ(entries.front().name, "archive/data.pkl");
  EXPECT_EQ(entries.back().name, "archive/version");
  const auto v = io::zip_read(*src, entries.back());
  EXPECT_EQ(std::string(v.begin(), v.end()), "3\n");
  EXPECT_EQ(pk::as_tensor(*back->at("tensors")->at("bool")).scalar_type(), torch::kBool);
  EXPECT_EQ(back->at("by_int")->get(int64_t(1199))->as_float(), 599.5);
  EXPECT_TRUE(back->at("ordered")->ordered);
  EXPECT_FALSE(back->ordered);
}

TEST(CheckpointWriter, TrainingCheckpointRoundTrips) {
  TempDir dir;
  const TrainingCheckpoint ck = training_checkpoint();
  const std::string path = dir.file("model_last.pth");
  save_checkpoint(path, ck);
  const TrainingCheckpoint back = load_training_checkpoint(path);
  EXPECT_EQ(back.epoch, 12);
  EXPECT_EQ(back.best_metric_value, 0.9375);
  ASSERT_EQ(back.state_dict.size(), ck.state_dict.size());
  for (size_t k = 0; k < ck.state_dict.size(); ++k) {
    EXPECT_EQ(back.state_dict[k].first, ck.state_dict[k].first);
    EXPECT_TRUE(back.state_dict[k].second.equal(ck.state_dict[k].second)) << k;
  }
  EXPECT_TRUE(same(*ck.optimizer, *back.optimizer, "optimizer"));
  EXPECT_TRUE(same(*ck.scheduler, *back.scheduler, "scheduler"));
  EXPECT_TRUE(same(*ck.extra, *back.extra, "extra"));
  EXPECT_EQ(back.optimizer->at("state")->get(int64_t(1))->at("step")->as_float(), 1234.0);
  EXPECT_EQ(back.extra->at("rng")->as_str(), "mt19937_64 5489 1 2 3");
  // The raw tree keeps the official keys and the DDP prefix.
  const auto sd = back.root->at("state_dict");
  EXPECT_TRUE(sd->ordered);
  EXPECT_EQ(sd->items[0]->s, "module.seg_head.0.weight");
  EXPECT_EQ(back.root->at("scaler")->kind, K::None);
  // torch names the archive after the file stem.
  auto src = open_file_source(path);
  EXPECT_EQ(io::zip_list(*src).front().name, "model_last/data.pkl");
  expect_aligned(path);
  // The reader for inference takes it too.
  const Checkpoint plain = load_checkpoint(path);
  EXPECT_EQ(plain.epoch, 12);
  EXPECT_NE(plain.find("seg_head.0.bias"), nullptr);
  // Overwriting leaves no temporary files behind.
  save_checkpoint(path, ck);
  const auto files = std::distance(std::filesystem::directory_iterator(dir.path()), {});
  EXPECT_EQ(files, 1);
}

TEST(CheckpointWriter, OfficialWeightsRoundTripIntoPreMamba) {
  TempDir dir;
  const Checkpoint& official = synthetic_checkpoint();
  PreMamba model;
  load_into(*model, official);
  TrainingCheckpoint ck;
  ck.epoch = official.epoch;
  ck.state_dict = state_dict_of(*model);
  save_checkpoint(dir.file("ours.pth"), ck);
  const Checkpoint back = load_checkpoint(dir.file("ours.pth"));
  EXPECT_EQ(back.epoch, 44);
  ASSERT_EQ(back.state_dict.size(), official.state_dict.size());
  EXPECT_EQ(back.parameter_count(), official.parameter_count());
  for (const auto& [k, t] : official.state_dict) {
    const torch::Tensor* got = back.find(k);
    ASSERT_NE(got, nullptr) << k;
    EXPECT_EQ(got->scalar_type(), t.scalar_type()) << k;
    EXPECT_TRUE(got->equal(t)) << k;
  }
  PreMamba again;
  load_into(*again, back);  // strict: every key fits
  const auto a = state_dict_of(*model), b = state_dict_of(*again);
  ASSERT_EQ(a.size(), b.size());
  for (size_t k = 0; k < a.size(); ++k) EXPECT_TRUE(a[k].second.equal(b[k].second)) << a[k].first;
}

TEST(CheckpointWriter, PythonPickleAcceptsTheOfficialFileAndOurs) {
  if (!have_python()) GTEST_SKIP() << "python3 not found";
  std::string out;
  // The checker accepts what real torch.save wrote...
  EXPECT_EQ(python_check(shared_dir() + "/weights/premamba_synthetic_official.pth",
                         "--expect-keys=epoch,state_dict,optimizer,scheduler", &out),
            0)
      << out;
  EXPECT_NE(out.find("289 state_dict tensors"), std::string::npos) << out;
  // ...and ours, with only the globals torch.load resolves without extra modules.
  TempDir dir;
  save_checkpoint(dir.file("train.pth"), training_checkpoint());
  EXPECT_EQ(python_check(dir.file("train.pth"),
                         "--strict --expect-keys=epoch,state_dict,optimizer,scheduler,"
                         "best_metric_value,premamba",
                         &out),
            0)
      << out;
  PreMamba model;
  load_into(*model, synthetic_checkpoint());
  TrainingCheckpoint ck;
  ck.state_dict = state_dict_of(*model);
  save_checkpoint(dir.file("model.pth"), ck);
  EXPECT_EQ(python_check(dir.file("model.pth"), "--strict", &out), 0) << out;
  EXPECT_NE(out.find("289 state_dict tensors"), std::string::npos) << out;
  save_pickle(dir.file("tree.pth"), *every_kind());
  // every_kind has an opaque object (not strict) and no state_dict at the top: only the zip and
  // storages are checked, so its failure must be about the state_dict.
  python_check(dir.file("tree.pth"), "", &out);
  EXPECT_NE(out.find("state_dict is a"), std::string::npos) << out;
  // And it rejects a storage of the wrong size.
  const auto pkl = pk::dump(*pk::tensor(torch::zeros({4})));
  io::ZipBuilder z;
  z.add("archive/data.pkl", pkl.program, false, 64);
  z.add("archive/data/0", std::vector<uint8_t>(12), false, 64);
  z.add("archive/version", {'3', '\n'}, false, 64);
  put_bytes(dir.file("short.pth"), z.finish());
  EXPECT_EQ(python_check(dir.file("short.pth"), "", &out), 1) << out;
  EXPECT_NE(out.find("12 bytes, expected 4 x 4"), std::string::npos) << out;
}

TEST(CheckpointWriter, BadValuesAndPathsGiveClearErrors) {
  TempDir dir;
  auto error_of = [&](const pk::ValuePtr& extra, const std::string& path) -> std::string {
    TrainingCheckpoint ck = training_checkpoint();
    ck.extra = extra;
    try {
      save_checkpoint(path, ck);
    } catch (const std::exception& e) {
      return e.what();
    }
    return "";
  };
  const std::string p = dir.file("bad.pth");
  auto e = pk::dict();
  e->set("rng", pk::str("\xFF\xFE binary"));
  std::string err = error_of(e, p);
  EXPECT_NE(err.find(p), std::string::npos) << err;
  EXPECT_NE(err.find("root['premamba']['rng']"), std::string::npos) << err;
  EXPECT_NE(err.find("UTF-8"), std::string::npos) << err;
  e = pk::dict();
  e->set(pk::list(), pk::integer(1));
  err = error_of(e, p);
  EXPECT_NE(err.find("cannot be a dict key"), std::string::npos) << err;
  auto cyc = pk::list();
  cyc->push_back(cyc);
  err = error_of(cyc, p);
  EXPECT_NE(err.find("deeper than"), std::string::npos) << err;
  cyc->items.clear();  // break the cycle (shared_ptr)
  e = pk::dict();
  e->set("z", pk::tensor(torch::zeros({2}, torch::kComplexFloat)));
  err = error_of(e, p);
  EXPECT_NE(err.find("root['premamba']['z']"), std::string::npos) << err;
  EXPECT_FALSE(std::filesystem::exists(p));
  err = error_of(nullptr, dir.file("no/such/dir/x.pth"));
  EXPECT_NE(err.find("no/such/dir/x.pth"), std::string::npos) << err;
  const auto files = std::distance(std::filesystem::directory_iterator(dir.path()), {});
  EXPECT_EQ(files, 0);  // nothing half-written left behind
  EXPECT_THROW(pk::str("x")->at("k"), std::out_of_range);
  EXPECT_THROW(pk::str("x")->as_int(), std::invalid_argument);
}

// `premamba calibrate` stores the chosen threshold in a copy of the checkpoint: the model and
// our data are kept (the optimizer is not: the copy is for inference), a bare state dict is
// wrapped, an official file (whose scheduler refers to itself) works, bad values are refused.
TEST(CheckpointWriter, ACalibratedThresholdIsStoredWithTheModel) {
  TempDir dir;
  const std::string in = dir.file("trained.pth"), out = dir.file("calibrated.pth");
  TrainingCheckpoint ck = training_checkpoint();
  ck.extra = pk::dict();
  ck.extra->set("rng", pk::str("kept"));
  save_checkpoint(in, ck);
  EXPECT_FALSE(load_checkpoint(in).threshold);
  auto record = pk::dict();
  record->set("min_sr", pk::real(0.95));
  write_calibrated_checkpoint(in, out, 0.35, record);
  const Checkpoint cal = load_checkpoint(out);
  ASSERT_TRUE(cal.threshold);
  EXPECT_DOUBLE_EQ(*cal.threshold, 0.35);
  const TrainingCheckpoint back = load_training_checkpoint(out);
  ASSERT_EQ(back.state_dict.size(), ck.state_dict.size());
  for (size_t k = 0; k < ck.state_dict.size(); ++k)
    EXPECT_TRUE(back.state_dict[k].second.equal(ck.state_dict[k].second)) << ck.state_dict[k].first;
  EXPECT_EQ(back.epoch, ck.epoch);
  EXPECT_FALSE(back.optimizer);
  EXPECT_FALSE(back.scheduler);
  EXPECT_EQ(back.extra->at("rng")->as_str(), "kept");
  EXPECT_DOUBLE_EQ(back.extra->at("calibration")->at("min_sr")->as_float(), 0.95);
  // Calibrating again replaces the threshold.
  write_calibrated_checkpoint(out, out, 0.6, nullptr);
  EXPECT_DOUBLE_EQ(*load_checkpoint(out).threshold, 0.6);
  // A bare state dict (torch.save(model.state_dict())) becomes {"state_dict", "premamba"}.
  auto sd = pk::ordered_dict();
  for (const auto& [k, t] : ck.state_dict) {
    sd->items.push_back(pk::str(k));
    sd->items.push_back(pk::tensor(t));
  }
  save_pickle(dir.file("bare.pth"), *sd, "bare");
  write_calibrated_checkpoint(dir.file("bare.pth"), dir.file("bare_cal.pth"), 0.25, nullptr);
  const Checkpoint bare = load_checkpoint(dir.file("bare_cal.pth"));
  EXPECT_DOUBLE_EQ(*bare.threshold, 0.25);
  EXPECT_EQ(bare.state_dict.size(), ck.state_dict.size());
  const std::string official = shared_dir() + "/weights/premamba_synthetic_official.pth";
  write_calibrated_checkpoint(official, dir.file("official_cal.pth"), 0.4, nullptr);
  const Checkpoint off = load_checkpoint(dir.file("official_cal.pth"));
  EXPECT_EQ(off.epoch, 44);
  EXPECT_EQ(off.parameter_count(), synthetic_checkpoint().parameter_count());
  EXPECT_DOUBLE_EQ(*off.threshold, 0.4);
  if (have_python()) {  // what Python's pickle (torch.load's) reads
    std::string out;
    EXPECT_EQ(python_check(dir.file("official_cal.pth"),
                           "--strict --expect-keys=epoch,state_dict,premamba", &out),
              0)
        << out;
  }
  // Out of range: refused when writing, and named when a file holds one.
  EXPECT_THROW(write_calibrated_checkpoint(in, dir.file("x.pth"), 1.0, nullptr),
               std::invalid_argument);
  EXPECT_THROW(write_calibrated_checkpoint(in, dir.file("x.pth"), std::nan(""), nullptr),
               std::invalid_argument);
  EXPECT_FALSE(std::filesystem::exists(dir.file("x.pth")));
  ck.extra->set("threshold", pk::real(1.5));
  save_checkpoint(dir.file("bad.pth"), ck);
  try {
    load_checkpoint(dir.file("bad.pth"));
    FAIL() << "a threshold of 1.5 was accepted";
  } catch (const FormatError& e) {
    EXPECT_NE(std::string(e.what()).find("premamba.threshold"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("1.5"), std::string::npos) << e.what();
  }
  ck.extra->set("threshold", pk::str("high"));
  save_checkpoint(dir.file("bad.pth"), ck);
  EXPECT_THROW(load_checkpoint(dir.file("bad.pth")), FormatError);
  // The rule travels with the threshold (fixed when a file has none); a bad one is named.
  EXPECT_EQ(load_checkpoint(out).threshold_rule, ThresholdRule::Fixed);
  write_calibrated_checkpoint(out, out, 0.3, nullptr, ThresholdRule::Adaptive);
  EXPECT_EQ(load_checkpoint(out).threshold_rule, ThresholdRule::Adaptive);
  EXPECT_DOUBLE_EQ(*load_checkpoint(out).threshold, 0.3);
  write_calibrated_checkpoint(out, out, 0.3, nullptr);
  EXPECT_EQ(load_checkpoint(out).threshold_rule, ThresholdRule::Fixed);
  ck.extra->set("threshold", pk::real(0.3));
  ck.extra->set("threshold_rule", pk::str("sometimes"));
  save_checkpoint(dir.file("bad.pth"), ck);
  try {
    load_checkpoint(dir.file("bad.pth"));
    FAIL() << "a rule 'sometimes' was accepted";
  } catch (const FormatError& e) {
    EXPECT_NE(std::string(e.what()).find("premamba.threshold_rule"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("'sometimes'"), std::string::npos) << e.what();
  }
}

// A model soup: the weighted mean of checkpoints of one model, floating tensors averaged,
// integer ones from the first file; files of another model are refused, naming file and key.
TEST(CheckpointWriter, AveragingCheckpointsOfOneModel) {
  TempDir dir;
  TrainingCheckpoint a = training_checkpoint(), b = training_checkpoint();
  for (auto& [k, t] : b.state_dict)
    t = t.is_floating_point() ? torch::randn_like(t) : torch::tensor(int64_t(5));
  b.epoch = 20;
  save_checkpoint(dir.file("a.pth"), a);
  save_checkpoint(dir.file("b.pth"), b);
  const std::vector<std::string> ab = {dir.file("a.pth"), dir.file("b.pth")};
  const TrainingCheckpoint mean = average_checkpoints(ab);
  ASSERT_EQ(mean.state_dict.size(), a.state_dict.size());
  EXPECT_EQ(mean.epoch, 20);
  EXPECT_FALSE(mean.optimizer);
  for (size_t k = 0; k < a.state_dict.size(); ++k) {
    const auto& [key, t] = mean.state_dict[k];
    EXPECT_EQ(key, a.state_dict[k].first);
    EXPECT_EQ(t.scalar_type(), a.state_dict[k].second.scalar_type()) << key;
    const torch::Tensor want = a.state_dict[k].second.is_floating_point()
                                   ? (a.state_dict[k].second + b.state_dict[k].second) / 2
                                   : a.state_dict[k].second;
    EXPECT_TRUE(torch::allclose(t, want, 1e-6, 1e-6)) << key;
  }
  // Weights 3:1 are normalised; the record names the inputs.
  const TrainingCheckpoint w = average_checkpoints(ab, {3, 1});
  EXPECT_TRUE(torch::allclose(w.state_dict[0].second,
                              0.75 * a.state_dict[0].second + 0.25 * b.state_dict[0].second, 1e-6,
                              1e-6));
  EXPECT_EQ(w.extra->at("averaged_from")->items.size(), 2u);
  EXPECT_DOUBLE_EQ(w.extra->at("average_weights")->items[0]->as_float(), 0.75);
  // A checkpoint averaged with itself is itself; the result loads as a model file.
  save_checkpoint(dir.file("aa.pth"), average_checkpoints({ab[0], ab[0], ab[0]}));
  const Checkpoint aa = load_checkpoint(dir.file("aa.pth"));
  EXPECT_FALSE(aa.threshold);
  for (size_t k = 0; k < a.state_dict.size(); ++k)
    EXPECT_TRUE(torch::allclose(aa.state_dict[k].second, a.state_dict[k].second, 1e-7, 0))
        << a.state_dict[k].first;
  // Bad requests.
  auto message = [&](const std::vector<std::string>& paths, const std::vector<double>& ws) {
    try {
      average_checkpoints(paths, ws);
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  EXPECT_NE(message({ab[0]}, {}).find("at least two"), std::string::npos);
  EXPECT_NE(message(ab, {1}).find("1 weights for 2"), std::string::npos);
  EXPECT_NE(message(ab, {1, -1}).find("weight 2 is -1"), std::string::npos);
  EXPECT_NE(message(ab, {0, 0}).find("all 0"), std::string::npos);
  TrainingCheckpoint other = training_checkpoint();
  other.state_dict[0].second = torch::zeros({3, 16});
  save_checkpoint(dir.file("shape.pth"), other);
  const std::string shape = message({ab[0], dir.file("shape.pth")}, {});
  EXPECT_NE(shape.find("shape.pth"), std::string::npos) << shape;
  EXPECT_NE(shape.find("seg_head.0.weight"), std::string::npos) << shape;
  EXPECT_NE(shape.find("[3, 16]"), std::string::npos) << shape;
  other = training_checkpoint();
  other.state_dict.pop_back();
  save_checkpoint(dir.file("fewer.pth"), other);
  const std::string fewer = message({ab[0], dir.file("fewer.pth")}, {});
  EXPECT_NE(fewer.find("'bn.num_batches_tracked'"), std::string::npos) << fewer;
  EXPECT_NE(fewer.find("missing"), std::string::npos) << fewer;
  const std::string more = message({dir.file("fewer.pth"), ab[0]}, {});
  EXPECT_NE(more.find("is not in"), std::string::npos) << more;
  // The official weights averaged with themselves still load into the model, unchanged.
  const std::string official = shared_dir() + "/weights/premamba_synthetic_official.pth";
  const TrainingCheckpoint soup = average_checkpoints({official, official});
  const Checkpoint off = load_checkpoint(official);
  ASSERT_EQ(soup.state_dict.size(), off.state_dict.size());
  for (size_t k = 0; k < off.state_dict.size(); ++k)
    EXPECT_TRUE(torch::allclose(soup.state_dict[k].second, off.state_dict[k].second, 1e-7, 0))
        << off.state_dict[k].first;
}
