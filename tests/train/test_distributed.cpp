// DataParallel over Gloo: two copies of this test binary (one per rank) on 127.0.0.1 reduce
// known tensors; the parent test starts them and checks both pass.
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cstdlib>

#include "premamba/distributed.hpp"
#include "test_support.hpp"

using namespace premamba;

namespace {

uint16_t free_port() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a);
  socklen_t n = sizeof a;
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &n);
  ::close(fd);
  return ntohs(a.sin_port);
}

std::string self_exe() {
  return std::filesystem::read_symlink("/proc/self/exe").string();
}

}  // namespace

// One rank, run only as a child of TwoRanksAverageOverLoopback (disabled in ordinary runs).
TEST(DistributedWorker, DISABLED_Rank) {
  const char* r = std::getenv("PREMAMBA_DP_RANK");
  if (!r) GTEST_SKIP() << "started by Distributed.TwoRanksAverageOverLoopback";
  const int rank = std::atoi(r);
  DataParallel dp(2, rank, std::getenv("PREMAMBA_DP_MASTER"), std::chrono::seconds(30));
  ASSERT_EQ(dp.rank(), rank);
  ASSERT_EQ(dp.world_size(), 2);
  const double k = rank + 1;  // rank 0 holds 1x, rank 1 2x: the mean is 1.5x
  std::vector<torch::Tensor> g{torch::full({3, 2}, k), torch::Tensor(),
                               torch::arange(5, torch::kFloat64) * k,
                               torch::arange(6, torch::kFloat32).view({2, 3}).t() * k,
                               torch::full({2}, int64_t(4 * (rank + 1)))};
  dp.all_reduce_mean(g);
  EXPECT_TRUE(g[0].equal(torch::full({3, 2}, 1.5)));
  EXPECT_FALSE(g[1].defined());
  EXPECT_TRUE(g[2].equal(torch::arange(5, torch::kFloat64) * 1.5));
  EXPECT_TRUE(g[3].equal(torch::arange(6, torch::kFloat32).view({2, 3}).t() * 1.5));
  EXPECT_TRUE(g[4].equal(torch::full({2}, int64_t(6))));
  EXPECT_EQ(dp.all_reduce_sum(k), 3.0);
  std::vector<torch::Tensor> p{torch::full({4}, float(rank)),
                               torch::full({2, 2}, double(rank)).t()};
  dp.broadcast(p, 1);
  EXPECT_TRUE(p[0].equal(torch::full({4}, 1.0f)));
  EXPECT_TRUE(p[1].equal(torch::full({2, 2}, 1.0, torch::kFloat64)));
  dp.barrier();
}

TEST(Distributed, TwoRanksAverageOverLoopback) {
  if (std::getenv("PREMAMBA_DP_RANK")) GTEST_SKIP();
  const std::string master = "127.0.0.1:" + std::to_string(free_port());
  std::vector<std::FILE*> kids;
  for (int r = 0; r < 2; ++r) {
    const std::string cmd =
        "PREMAMBA_DP_RANK=" + std::to_string(r) + " PREMAMBA_DP_MASTER=" + master +
        " OMP_NUM_THREADS=1 timeout 60 " + self_exe() +
        " --gtest_also_run_disabled_tests --gtest_filter=DistributedWorker.DISABLED_Rank 2>&1";
    kids.push_back(::popen(cmd.c_str(), "r"));
    ASSERT_NE(kids.back(), nullptr);
  }
  for (int r = 0; r < 2; ++r) {
    std::string out;
    std::array<char, 4096> buf;
    size_t n;
    while ((n = std::fread(buf.data(), 1, buf.size(), kids[r])) > 0) out.append(buf.data(), n);
    const int st = ::pclose(kids[r]);
    EXPECT_TRUE(WIFEXITED(st) && WEXITSTATUS(st) == 0) << "rank " << r << ":\n" << out;
    EXPECT_NE(out.find("[  PASSED  ] 1 test"), std::string::npos) << "rank " << r << ":\n" << out;
  }
}

TEST(Distributed, OneRankIsANoOp) {
  DataParallel dp(1, 0, "");
  std::vector<torch::Tensor> g{torch::full({2}, 3.0f)};
  dp.all_reduce_mean(g);
  dp.broadcast(g, 0);
  dp.barrier();
  EXPECT_TRUE(g[0].equal(torch::full({2}, 3.0f)));
  EXPECT_EQ(dp.all_reduce_sum(2.5), 2.5);
}

TEST(Distributed, BadArgumentsGiveClearErrors) {
  auto err = [](auto f) -> std::string {
    try {
      f();
    } catch (const std::exception& e) {
      return e.what();
    }
    return "";
  };
  EXPECT_NE(err([] { parse_host_port("localhost"); }).find("'localhost': no port"),
            std::string::npos);
  EXPECT_NE(err([] { parse_host_port("h:99999"); }).find("'h:99999'"), std::string::npos);
  EXPECT_NE(err([] { parse_host_port("h:12ab"); }).find("not a number"), std::string::npos);
  EXPECT_NE(err([] { parse_host_port(":80"); }).find("no host"), std::string::npos);
  EXPECT_EQ(parse_host_port("[::1]:29500"), std::make_pair(std::string("::1"), uint16_t(29500)));
  EXPECT_NE(err([] { DataParallel(2, 0, "nohostport"); }).find("'nohostport'"), std::string::npos);
  EXPECT_NE(err([] { DataParallel(2, 2, "127.0.0.1:1234"); }).find("rank 2"), std::string::npos);
  EXPECT_NE(err([] { DataParallel(0, 0, "127.0.0.1:1234"); }).find("world size 0"),
            std::string::npos);
  EXPECT_NE(err([] {
              std::vector<torch::Tensor> none;
              DataParallel(1, 0, "").broadcast(none, 3);
            }).find("root 3"),
            std::string::npos);
  // A rank that finds nobody at the master gives up after the timeout, naming the master.
  const std::string master = "127.0.0.1:" + std::to_string(free_port());
  const std::string e = err([&] { DataParallel(2, 1, master, std::chrono::milliseconds(1500)); });
  EXPECT_NE(e.find("rendezvous at " + master), std::string::npos) << e;
}
