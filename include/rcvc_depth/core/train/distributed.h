// Data-parallel training on LibTorch's c10d: a TCPStore rendezvous (rank 0 serves it) and
// a process group (Gloo on CPU; NCCL when the build has it and the device is CUDA).
// Ranks start from rank 0's weights (broadcast), and after every backward average their
// gradients with all-reduces over flat buckets of several tensors each, so every rank
// applies the same update. A rank that dies makes the others' next collective fail
// (Gloo's connection closes, or the timeout passes) with DistributedError.
// No c10d type leaks out of this header: it is included by rcvc_train only.
#pragma once

#include <torch/torch.h>

#include <chrono>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace rcvc_depth {
namespace core {

struct DistributedConfig {
  int world_size = 1;
  int rank = 0;
  std::string master_addr = "127.0.0.1";
  int master_port = 29500;
  std::chrono::milliseconds timeout{60000};  // rendezvous and every collective
  int64_t bucket_bytes = 25 << 20;           // gradient bucket size (DDP's default, 25 MiB)
};

// The standard variables WORLD_SIZE, RANK, MASTER_ADDR, MASTER_PORT over `base`.
DistributedConfig distributed_from_env(DistributedConfig base);
// "HOST:PORT" into the config; throws std::invalid_argument when malformed.
void parse_master(const std::string& host_port, DistributedConfig* cfg);

class DistributedError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

class Distributed {
 public:
  // Joins the group (blocks until every rank has joined or the timeout passes).
  explicit Distributed(const DistributedConfig& cfg, torch::Device device = torch::kCPU);
  ~Distributed();
  Distributed(const Distributed&) = delete;
  Distributed& operator=(const Distributed&) = delete;

  int rank() const { return cfg_.rank; }
  int world_size() const { return cfg_.world_size; }
  const std::string& backend() const { return backend_; }

  // Copies rank `root`'s tensors into everyone's (in place), bucketed.
  void broadcast(const std::vector<torch::Tensor>& tensors, int root = 0);
  // Averages the gradients of `params` over the ranks, in place; parameters without a
  // gradient count as zero on that rank (so every rank takes part in every bucket).
  void average_gradients(const std::vector<torch::Tensor>& params);
  // Averages values (e.g. loss terms) over the ranks.
  std::vector<double> average(const std::vector<double>& values);

  // Number of all-reduce calls of the last average_gradients (one per bucket).
  int last_bucket_count() const { return last_buckets_; }

 private:
  struct Impl;
  DistributedConfig cfg_;
  std::string backend_;
  std::unique_ptr<Impl> impl_;
  int last_buckets_ = 0;
};

// Bytes of a tensor list as one 64-bit FNV-1a hash (weights identical across ranks).
uint64_t tensors_hash(const std::vector<torch::Tensor>& tensors);

}  // namespace core
}  // namespace rcvc_depth
