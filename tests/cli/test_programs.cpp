// The two programs of the command line (issue 34): `premamba` links no LibTorch and hands the
// model commands to `premamba-torch`, so that users see one program.
#include <cmath>
#include <filesystem>
#include <string>
#include <vector>

#include "cli/app.hpp"
#include "premamba/io.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::testing;
namespace fs = std::filesystem;

namespace {
std::string torch_cli() {
  return (fs::path(PREMAMBA_CLI).parent_path() / "premamba-torch").string();
}
std::optional<std::string> subcommand_of(std::vector<std::string> args) {
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  return cli::subcommand_in(int(args.size()), argv.data());
}
}  // namespace

TEST(Programs, TheRuntimeBinaryLinksNoLibTorch) {
  const CmdResult rt = run_command(std::string("ldd ") + PREMAMBA_CLI + " 2>&1");
  ASSERT_EQ(rt.code, 0) << rt.out;
  for (const char* lib : {"libtorch", "libc10"})
    EXPECT_EQ(rt.out.find(lib), std::string::npos) << lib << " in\n" << rt.out;
  // The same check on premamba-torch finds LibTorch: the test reads what ldd says.
  const CmdResult t = run_command("ldd " + torch_cli() + " 2>&1");
  ASSERT_EQ(t.code, 0) << t.out;
  EXPECT_NE(t.out.find("libtorch"), std::string::npos) << t.out;
}

TEST(Programs, TheSubcommandIsTheFirstWordAfterTheGlobalFlags) {
  EXPECT_EQ(subcommand_of({"premamba", "derain", "in.raw", "out.raw"}), "derain");
  EXPECT_EQ(subcommand_of({"premamba", "--threads", "2", "train", "-c", "x"}), "train");
  EXPECT_EQ(subcommand_of({"premamba", "--engine=reference", "--threads=1", "eval"}), "eval");
  EXPECT_EQ(subcommand_of({"premamba", "--engine", "fast", "info", "derain"}), "info");
  EXPECT_EQ(subcommand_of({"premamba", "--help", "derain"}), std::nullopt);
  EXPECT_EQ(subcommand_of({"premamba", "--version"}), std::nullopt);
  EXPECT_EQ(subcommand_of({"premamba"}), std::nullopt);
}

TEST(Programs, ModelCommandsRunInPremambaTorchWithTheSameArguments) {
  // Through premamba, global flags first: model-info's output comes from premamba-torch.
  const std::string model = source_dir() + "/models/premamba_sim.pth";
  const CmdResult r = run_cli("--threads 1 model-info " + model);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("parameters"), std::string::npos) << r.out;
  // Both programs list every command.
  for (const std::string& program : {std::string(PREMAMBA_CLI), torch_cli()}) {
    const CmdResult h = run_command(program + " --help 2>&1");
    ASSERT_EQ(h.code, 0) << h.out;
    for (const char* cmd : {"info", "convert", "derain", "train", "model-info"})
      EXPECT_NE(h.out.find(std::string("  ") + cmd + " "), std::string::npos)
          << cmd << " missing from " << program << " --help:\n"
          << h.out;
  }
}

TEST(Programs, AMissingPremambaTorchIsNamedWithThePlacesLookedAt) {
  TempDir dir;
  const std::string alone = dir.file("premamba");
  fs::copy_file(PREMAMBA_CLI, alone);
  fs::permissions(alone, fs::perms::owner_all);
  const std::string empty = dir.file("nothing");
  fs::create_directory(empty);
  const std::string model = source_dir() + "/models/premamba_sim.pth";
  const CmdResult r =
      run_command("PREMAMBA_EXEC_PATH=" + empty + " " + alone + " model-info " + model + " 2>&1");
  EXPECT_EQ(r.code, 1) << r.out;
  EXPECT_NE(r.out.find("'model-info' runs in premamba-torch"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find(empty + "/premamba-torch"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find(dir.path().string() + "/premamba-torch"), std::string::npos) << r.out;
  // The commands that need no LibTorch run from the lone binary, derain included.
  const std::string sample = source_dir() + "/samples/rainy_street.raw";
  const CmdResult info = run_command(alone + " info " + sample);
  EXPECT_EQ(info.code, 0) << info.out;
  const CmdResult derain =
      run_command(alone + " --threads 2 derain " + sample + " " + dir.file("out.raw") + " -q 2>&1");
  EXPECT_EQ(derain.code, 0) << derain.out;
  EXPECT_GT(read_events(dir.file("out.raw")).size(), 0u);
  // PREMAMBA_EXEC_PATH finds it elsewhere.
  const CmdResult found =
      run_command("PREMAMBA_EXEC_PATH=" + fs::path(PREMAMBA_CLI).parent_path().string() + " " +
                  alone + " model-info " + source_dir() + "/models/premamba_sim.pth 2>&1");
  EXPECT_EQ(found.code, 0) << found.out;
}

TEST(Programs, DerainWritesTheSameBytesFromBothPrograms) {
  // premamba runs derain on the runtime (no LibTorch); premamba-torch's derain builds the same
  // runtime Derainer: one seed and thread count, one output. --engine reference hands over to
  // premamba-torch's LibTorch modules, which agree on all but a few events.
  TempDir dir;
  const std::string in = source_dir() + "/samples/rainy_street.raw";
  const std::string a = dir.file("runtime.raw"), b = dir.file("torch.raw"),
                    c = dir.file("reference.raw");
  const CmdResult r1 = run_cli("--threads 2 derain " + in + " " + a + " --seed 3 -q");
  ASSERT_EQ(r1.code, 0) << r1.out;
  const CmdResult r2 =
      run_command(torch_cli() + " --threads 2 derain " + in + " " + b + " --seed 3 -q 2>&1");
  ASSERT_EQ(r2.code, 0) << r2.out;
  EXPECT_EQ(file_bytes(a), file_bytes(b));
  const CmdResult r3 =
      run_cli("--threads 2 --engine reference derain " + in + " " + c + " --seed 3 -q --profile");
  ASSERT_EQ(r3.code, 0) << r3.out;
  EXPECT_NE(r3.out.find("engine reference"), std::string::npos) << r3.out;
  const EventBuffer runtime_out = read_events(a), reference_out = read_events(c);
  const double n = double(read_events(in).size());
  EXPECT_LT(std::abs(double(runtime_out.size()) - double(reference_out.size())), 0.001 * n);
}
