#include "premamba/distributed.hpp"

#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include <map>
#include <stdexcept>

namespace premamba {

std::pair<std::string, uint16_t> parse_host_port(const std::string& s) {
  auto bad = [&](const std::string& why) {
    return std::invalid_argument("master address '" + s + "': " + why + " (expected host:port)");
  };
  const size_t colon = s.rfind(':');
  if (colon == std::string::npos || colon + 1 == s.size()) throw bad("no port");
  std::string host = s.substr(0, colon);
  if (host.size() >= 2 && host.front() == '[' && host.back() == ']')
    host = host.substr(1, host.size() - 2);
  if (host.empty()) throw bad("no host");
  const std::string port = s.substr(colon + 1);
  if (port.size() > 5 || port.find_first_not_of("0123456789") != std::string::npos)
    throw bad("port '" + port + "' is not a number");
  const long p = std::stol(port);
  if (p < 1 || p > 65535) throw bad("port " + port + " is outside 1..65535");
  return {host, uint16_t(p)};
}

struct DataParallel::Impl {
  c10::intrusive_ptr<c10d::Store> store;
  c10::intrusive_ptr<c10d::ProcessGroupGloo> pg;
};

DataParallel::DataParallel(int world_size, int rank, const std::string& master,
                           std::chrono::milliseconds timeout)
    : world_size_(world_size), rank_(rank) {
  if (world_size < 1)
    throw std::invalid_argument("world size " + std::to_string(world_size) + " is below 1");
  if (rank < 0 || rank >= world_size)
    throw std::invalid_argument("rank " + std::to_string(rank) + " is outside 0.." +
                                std::to_string(world_size - 1));
  if (world_size == 1) return;  // nothing to talk to
  const auto [host, port] = parse_host_port(master);
  impl_ = std::make_unique<Impl>();
  try {
    c10d::TCPStoreOptions so;
    so.port = port;
    so.isServer = rank == 0;
    so.numWorkers = size_t(world_size);
    so.waitWorkers = true;
    so.timeout = timeout;
    impl_->store = c10::make_intrusive<c10d::TCPStore>(host, so);
    auto opts = c10d::ProcessGroupGloo::Options::create(timeout);
    // Loopback stays on loopback; otherwise the interface that resolves to this host's name.
    opts->devices.push_back(host == "127.0.0.1" || host == "localhost"
                                ? c10d::ProcessGroupGloo::createDeviceForHostname(host)
                                : c10d::ProcessGroupGloo::createDefaultDevice());
    impl_->pg = c10::make_intrusive<c10d::ProcessGroupGloo>(impl_->store, rank, world_size, opts);
  } catch (const std::exception& e) {
    throw std::runtime_error("distributed rendezvous at " + master + " (rank " +
                             std::to_string(rank) + " of " + std::to_string(world_size) +
                             ") failed: " + e.what());
  }
}

DataParallel::~DataParallel() = default;

void DataParallel::all_reduce_mean(std::vector<torch::Tensor>& tensors) {
  if (!impl_) return;
  torch::NoGradGuard no_grad;
  // One flat buffer per dtype, in first-seen order (identical on every rank).
  std::vector<torch::ScalarType> order;
  std::map<torch::ScalarType, std::vector<torch::Tensor*>> groups;
  for (auto& t : tensors) {
    if (!t.defined()) continue;
    if (!groups.count(t.scalar_type())) order.push_back(t.scalar_type());
    groups[t.scalar_type()].push_back(&t);
  }
  for (const auto dt : order) {
    auto& g = groups[dt];
    std::vector<torch::Tensor> flat;
    for (auto* t : g) flat.push_back(t->detach().to(torch::kCPU).reshape({-1}));
    std::vector<torch::Tensor> buf{torch::cat(flat)};
    impl_->pg->allreduce(buf)->wait();
    torch::Tensor mean = buf[0];
    if (mean.is_floating_point())
      mean.div_(world_size_);
    else
      mean = mean.div(world_size_, "floor").to(dt);  // integer counters: floor of the mean
    int64_t at = 0;
    for (auto* t : g) {
      const int64_t n = t->numel();
      t->copy_(mean.slice(0, at, at + n).view(t->sizes()));
      at += n;
    }
  }
}

void DataParallel::broadcast(std::vector<torch::Tensor>& tensors, int root) {
  if (root < 0 || root >= world_size_)
    throw std::invalid_argument("broadcast root " + std::to_string(root) + " is outside 0.." +
                                std::to_string(world_size_ - 1));
  if (!impl_) return;
  torch::NoGradGuard no_grad;
  c10d::BroadcastOptions o;
  o.rootRank = root;
  for (auto& t : tensors) {
    if (!t.defined()) continue;
    // Gloo needs dense contiguous CPU tensors: go through a copy where the tensor is not one.
    const bool direct = t.is_contiguous() && t.device().is_cpu();
    std::vector<torch::Tensor> buf{direct ? t : t.detach().to(torch::kCPU).contiguous()};
    impl_->pg->broadcast(buf, o)->wait();
    if (!direct) t.copy_(buf[0]);
  }
}

double DataParallel::all_reduce_sum(double value) {
  if (!impl_) return value;
  std::vector<torch::Tensor> buf{torch::tensor({value}, torch::kFloat64)};
  impl_->pg->allreduce(buf)->wait();
  return buf[0].item<double>();
}

void DataParallel::barrier() {
  if (!impl_) return;
  impl_->pg->barrier()->wait();
}

}  // namespace premamba
