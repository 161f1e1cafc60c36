// Official checkpoints (../shared/weights) read without Python, checked tensor by tensor against
// the golden state-dict dump (../shared/golden/premamba_synthetic_state_dict.npz).
#include <filesystem>

#include "golden_support.hpp"
#include "io/io_internal.hpp"
#include "io/npy.hpp"
#include "io/zip.hpp"
#include "premamba/checkpoint.hpp"
#include "premamba/error.hpp"

using namespace premamba;
using namespace premamba::testing;

namespace {
std::string weights(const std::string& name) {
  return shared_dir() + "/weights/" + name;
}
std::string load_error(const std::string& path) {
  try {
    load_checkpoint(path);
  } catch (const FormatError& e) {
    return e.what();
  }
  return "";
}
}  // namespace

TEST(Checkpoint, SyntheticMatchesTheGoldenStateDictExactly) {
  const Checkpoint ck = load_checkpoint(weights("premamba_synthetic_official.pth"));
  EXPECT_EQ(ck.epoch, 44);
  EXPECT_EQ(ck.state_dict.size(), 289u);
  EXPECT_EQ(ck.parameter_count(), 264632);  // the paper's 264.63 K
  const std::string dump = golden_dir() + "/premamba_synthetic_state_dict.npz";
  auto src = open_file_source(dump);
  const auto entries = io::zip_list(*src);
  ASSERT_EQ(entries.size(), ck.state_dict.size());
  for (const auto& e : entries) {
    const std::string key = e.name.substr(0, e.name.size() - 4);  // strip ".npy"
    const torch::Tensor* t = ck.find(key);
    ASSERT_NE(t, nullptr) << key;
    const auto bytes = io::zip_read(*src, e);
    const io::NpyArray a = io::parse_npy(bytes.data(), bytes.size(), e.name);
    ASSERT_EQ(std::vector<int64_t>(a.shape.begin(), a.shape.end()), t->sizes().vec()) << key;
    const auto want = a.column<double>("", e.name, key);
    const torch::Tensor got = t->to(torch::kFloat64).contiguous();
    ASSERT_EQ(int64_t(want.size()), got.numel());
    const double* g = got.data_ptr<double>();
    for (size_t i = 0; i < want.size(); ++i) ASSERT_EQ(g[i], want[i]) << key << "[" << i << "]";
  }
}

TEST(Checkpoint, Evk4LoadsWithItsOwnKeySet) {
  const Checkpoint ck = load_checkpoint(weights("premamba_evk4_official.pth"));
  EXPECT_EQ(ck.epoch, 20);
  EXPECT_EQ(ck.state_dict.size(), 247u);
  EXPECT_EQ(ck.find("embedding.tn_stem1.0.weight"), nullptr);  // the older architecture
  EXPECT_NE(ck.find("seg_head.0.weight"), nullptr);
}

TEST(Checkpoint, BadFilesGiveClearErrors) {
  TempDir dir;
  put_text(dir.file("text.pth"), "definitely not a zip archive, just some text");
  EXPECT_NE(load_error(dir.file("text.pth")).find("not a zip archive"), std::string::npos);
  io::ZipBuilder z;
  z.add("archive/version", {'3', '\n'}, false);
  put_bytes(dir.file("nopkl.pth"), z.finish());
  EXPECT_NE(load_error(dir.file("nopkl.pth")).find("without data.pkl"), std::string::npos);
  io::ZipBuilder z2;
  z2.add("archive/data.pkl", {0x80, 0x02, 0xFE, 0x2E}, false);  // PROTO 2, opcode 0xFE, STOP
  put_bytes(dir.file("op.pth"), z2.finish());
  const std::string err = load_error(dir.file("op.pth"));
  EXPECT_NE(err.find("byte 2: unknown pickle opcode 0xFE"), std::string::npos) << err;
  // A truncated real checkpoint: the zip directory is gone.
  auto b = file_bytes(weights("premamba_synthetic_official.pth"));
  b.resize(b.size() / 2);
  put_bytes(dir.file("cut.pth"), b);
  EXPECT_NE(load_error(dir.file("cut.pth")), "");
}
