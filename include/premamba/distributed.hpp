// Data-parallel training over c10d Gloo (CPU tensors): one process per rank, rendezvous through a
// TCP store that rank 0 hosts at `master` ("host:port"). world_size 1 needs no process group and
// every call is a no-op (or the identity), so single-process training uses the same code path.
#pragma once

#include <torch/torch.h>

#include <chrono>
#include <memory>
#include <string>
#include <vector>

namespace premamba {

class DataParallel {
 public:
  /// Joins the group (blocks until all `world_size` ranks have, or `timeout`). Throws
  /// std::invalid_argument for a bad rank / world size / master string (naming it) and
  /// std::runtime_error naming the master when the rendezvous fails.
  DataParallel(int world_size, int rank, const std::string& master,
               std::chrono::milliseconds timeout = std::chrono::seconds(60));
  ~DataParallel();
  DataParallel(const DataParallel&) = delete;
  DataParallel& operator=(const DataParallel&) = delete;

  int rank() const { return rank_; }
  int world_size() const { return world_size_; }

  /// Replaces each tensor by the mean over ranks, in place. The tensors travel as one flat
  /// buffer per dtype (one collective instead of one per parameter). Undefined tensors (no grad)
  /// are skipped: every rank must pass the same shapes in the same order.
  void all_reduce_mean(std::vector<torch::Tensor>& tensors);
  /// Copies rank `root`'s tensors into every rank's tensors (e.g. the initial parameters).
  void broadcast(std::vector<torch::Tensor>& tensors, int root = 0);
  /// Sum of `value` over ranks (losses, counts for metrics).
  double all_reduce_sum(double value);
  void barrier();

 private:
  struct Impl;
  int world_size_, rank_;
  std::unique_ptr<Impl> impl_;
};

/// Splits "host:port" (host may be a name, IPv4 or [IPv6]); throws std::invalid_argument naming
/// the string when the port is missing or not in 1..65535.
std::pair<std::string, uint16_t> parse_host_port(const std::string& s);

}  // namespace premamba
