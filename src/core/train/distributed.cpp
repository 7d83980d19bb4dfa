#include "rcvc_depth/core/train/distributed.h"

#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>
#ifdef RCVC_WITH_NCCL
#include <torch/csrc/distributed/c10d/ProcessGroupNCCL.hpp>
#endif

#include <cstdlib>

namespace rcvc_depth {
namespace core {

namespace {

int env_int(const char* name, int fallback) {
  const char* v = std::getenv(name);
  if (!v || !*v) return fallback;
  try {
    return std::stoi(v);
  } catch (const std::exception&) {
    throw std::invalid_argument(std::string(name) + " is not a number: '" + v + "'");
  }
}

// Consecutive tensors of one dtype, up to `bytes` each (a tensor larger than that is a
// bucket of its own).
std::vector<std::vector<torch::Tensor>> buckets(const std::vector<torch::Tensor>& ts,
                                                int64_t bytes) {
  std::vector<std::vector<torch::Tensor>> out;
  int64_t size = 0;
  for (const auto& t : ts) {
    const int64_t b = t.numel() * t.element_size();
    if (out.empty() || size + b > bytes || out.back().front().scalar_type() != t.scalar_type()) {
      out.emplace_back();
      size = 0;
    }
    out.back().push_back(t);
    size += b;
  }
  return out;
}

torch::Tensor flatten(const std::vector<torch::Tensor>& ts) {
  std::vector<torch::Tensor> flat;
  for (const auto& t : ts) flat.push_back(t.detach().reshape({-1}));
  return torch::cat(flat).contiguous();
}

void unflatten(const torch::Tensor& flat, const std::vector<torch::Tensor>& ts) {
  torch::NoGradGuard no_grad;
  int64_t at = 0;
  for (const auto& t : ts) {
    t.copy_(flat.slice(0, at, at + t.numel()).view(t.sizes()));
    at += t.numel();
  }
}

}  // namespace

DistributedConfig distributed_from_env(DistributedConfig c) {
  c.world_size = env_int("WORLD_SIZE", c.world_size);
  c.rank = env_int("RANK", c.rank);
  if (const char* a = std::getenv("MASTER_ADDR")) {
    if (*a) c.master_addr = a;
  }
  c.master_port = env_int("MASTER_PORT", c.master_port);
  return c;
}

void parse_master(const std::string& host_port, DistributedConfig* cfg) {
  const size_t colon = host_port.rfind(':');
  if (colon == std::string::npos || colon == 0 || colon + 1 == host_port.size()) {
    throw std::invalid_argument("--master must be HOST:PORT, got '" + host_port + "'");
  }
  cfg->master_addr = host_port.substr(0, colon);
  try {
    cfg->master_port = std::stoi(host_port.substr(colon + 1));
  } catch (const std::exception&) {
    throw std::invalid_argument("--master port is not a number: '" + host_port + "'");
  }
}

struct Distributed::Impl {
  c10::intrusive_ptr<c10d::Store> store;
  c10::intrusive_ptr<c10d::ProcessGroup> group;
  torch::Device device = torch::kCPU;

  void wait(const c10::intrusive_ptr<c10d::Work>& work, const char* what, int rank) {
    try {
      work->wait();
    } catch (const std::exception& e) {
      throw DistributedError("rank " + std::to_string(rank) + ": " + what +
                             " failed (has another rank stopped?): " + e.what());
    }
  }
};

Distributed::Distributed(const DistributedConfig& cfg, torch::Device device)
    : cfg_(cfg), impl_(std::make_unique<Impl>()) {
  if (cfg.world_size < 1 || cfg.rank < 0 || cfg.rank >= cfg.world_size) {
    throw std::invalid_argument("distributed: need 0 <= rank < world size, got rank " +
                                std::to_string(cfg.rank) + " of " + std::to_string(cfg.world_size));
  }
  if (cfg.master_port <= 0 || cfg.master_port > 65535) {
    throw std::invalid_argument("distributed: bad master port " + std::to_string(cfg.master_port));
  }
  impl_->device = device;
  try {
    c10d::TCPStoreOptions so;
    so.port = static_cast<uint16_t>(cfg.master_port);
    so.isServer = cfg.rank == 0;
    so.numWorkers = static_cast<size_t>(cfg.world_size);
    so.waitWorkers = true;
    so.timeout = cfg.timeout;
    impl_->store = c10::make_intrusive<c10d::TCPStore>(cfg.master_addr, so);
#ifdef RCVC_WITH_NCCL
    if (device.is_cuda()) {
      auto o = c10d::ProcessGroupNCCL::Options::create();
      o->timeout = cfg.timeout;
      impl_->group =
          c10::make_intrusive<c10d::ProcessGroupNCCL>(impl_->store, cfg.rank, cfg.world_size, o);
      backend_ = "nccl";
    }
#endif
    if (!impl_->group) {
      auto o = c10d::ProcessGroupGloo::Options::create(cfg.timeout);
      const bool loopback = cfg.master_addr == "127.0.0.1" || cfg.master_addr == "localhost";
      o->devices.push_back(loopback ? c10d::ProcessGroupGloo::createDeviceForHostname("127.0.0.1")
                                    : c10d::ProcessGroupGloo::createDefaultDevice());
      impl_->group =
          c10::make_intrusive<c10d::ProcessGroupGloo>(impl_->store, cfg.rank, cfg.world_size, o);
      backend_ = "gloo";
    }
  } catch (const std::exception& e) {
    throw DistributedError("rank " + std::to_string(cfg.rank) + ": cannot join " + cfg.master_addr +
                           ":" + std::to_string(cfg.master_port) + " (world " +
                           std::to_string(cfg.world_size) + "): " + e.what());
  }
}

Distributed::~Distributed() = default;

void Distributed::broadcast(const std::vector<torch::Tensor>& tensors, int root) {
  for (const auto& bucket : buckets(tensors, cfg_.bucket_bytes)) {
    std::vector<torch::Tensor> flat{flatten(bucket)};
    c10d::BroadcastOptions o;
    o.rootRank = root;
    impl_->wait(impl_->group->broadcast(flat, o), "broadcast", cfg_.rank);
    unflatten(flat[0], bucket);
  }
}

void Distributed::average_gradients(const std::vector<torch::Tensor>& params) {
  std::vector<torch::Tensor> grads;
  for (const auto& p : params) {
    if (!p.grad().defined()) p.mutable_grad() = torch::zeros_like(p);
    grads.push_back(p.grad());
  }
  last_buckets_ = 0;
  for (const auto& bucket : buckets(grads, cfg_.bucket_bytes)) {
    std::vector<torch::Tensor> flat{flatten(bucket)};
    impl_->wait(impl_->group->allreduce(flat), "gradient all-reduce", cfg_.rank);
    flat[0].div_(double(cfg_.world_size));
    unflatten(flat[0], bucket);
    ++last_buckets_;
  }
}

std::vector<double> Distributed::average(const std::vector<double>& values) {
  std::vector<torch::Tensor> t{
      torch::tensor(values, torch::TensorOptions().dtype(torch::kFloat64)).to(impl_->device)};
  impl_->wait(impl_->group->allreduce(t), "all-reduce", cfg_.rank);
  const torch::Tensor r = (t[0] / double(cfg_.world_size)).cpu();
  return std::vector<double>(r.data_ptr<double>(), r.data_ptr<double>() + r.numel());
}

uint64_t tensors_hash(const std::vector<torch::Tensor>& tensors) {
  uint64_t h = 1469598103934665603ull;
  for (const auto& t : tensors) {
    const torch::Tensor c = t.detach().cpu().contiguous();
    const auto* p = static_cast<const unsigned char*>(c.data_ptr());
    const size_t n = size_t(c.numel()) * c.element_size();
    for (size_t i = 0; i < n; ++i) {
      h ^= p[i];
      h *= 1099511628211ull;
    }
  }
  return h;
}

}  // namespace core
}  // namespace rcvc_depth
