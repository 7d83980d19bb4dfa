// The process-wide hand-off of depth weights between nodelets of one manager: the
// adaptation nodelet publishes a finished, read-only DepthModel under a key; the depth
// nodelet picks up the newest one between two frames. A publish is a shared_ptr swap
// under a mutex: inference never waits for training and never sees half-written weights
// (a published model is never modified again; the old one lives until its last user
// drops it). No LibTorch in this header.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <string>

namespace rcvc_depth {
namespace core {

class DepthModel;

struct PublishedModel {
  std::shared_ptr<DepthModel> model;  // null when nothing was published under the key
  uint64_t version = 0;               // 1, 2, ... per key; 0: nothing yet
  std::string note;                   // who published it and why (diagnostics)
};

class ModelRegistry {
 public:
  static ModelRegistry& instance();

  // `model` must be ready for inference (eval mode, batch norm folded) and must not be
  // changed afterwards. Returns the version it got.
  uint64_t publish(const std::string& key, std::shared_ptr<DepthModel> model,
                   const std::string& note);
  PublishedModel get(const std::string& key) const;
  uint64_t version(const std::string& key) const;

 private:
  mutable std::mutex mutex_;
  std::map<std::string, PublishedModel> models_;
};

}  // namespace core
}  // namespace rcvc_depth
