#include "rcvc_depth/core/adapt/model_registry.h"

#include <stdexcept>

namespace rcvc_depth {
namespace core {

ModelRegistry& ModelRegistry::instance() {
  static ModelRegistry registry;  // one per process: librcvc_depth_core is shared
  return registry;
}

uint64_t ModelRegistry::publish(const std::string& key, std::shared_ptr<DepthModel> model,
                                const std::string& note) {
  if (!model) throw std::invalid_argument("ModelRegistry::publish: null model for '" + key + "'");
  std::lock_guard<std::mutex> lock(mutex_);
  PublishedModel& slot = models_[key];
  slot.model = std::move(model);
  slot.note = note;
  return ++slot.version;
}

PublishedModel ModelRegistry::get(const std::string& key) const {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = models_.find(key);
  return it == models_.end() ? PublishedModel{} : it->second;
}

uint64_t ModelRegistry::version(const std::string& key) const {
  std::lock_guard<std::mutex> lock(mutex_);
  auto it = models_.find(key);
  return it == models_.end() ? 0 : it->second.version;
}

}  // namespace core
}  // namespace rcvc_depth
