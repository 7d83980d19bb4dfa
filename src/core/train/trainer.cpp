#include "rcvc_depth/core/train/trainer.h"

#include <ATen/record_function.h>
#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <sstream>
#include <stdexcept>

namespace rcvc_depth {
namespace core {

namespace fs = std::filesystem;

namespace {

const char* const kParts[] = {"encoder", "decoder", "pose", "offset"};  // modules()'s order

bool part_trained(const std::vector<std::string>& parts, size_t i) {
  return parts.empty() || std::find(parts.begin(), parts.end(), kParts[i]) != parts.end();
}

}  // namespace

std::vector<std::string> parse_train_parts(const std::string& list) {
  std::vector<std::string> out;
  std::istringstream in(list);
  std::string item;
  while (std::getline(in, item, ',')) {
    item.erase(0, item.find_first_not_of(" \t"));
    item.erase(item.find_last_not_of(" \t") + 1);
    if (item.empty()) continue;
    if (std::find(std::begin(kParts), std::end(kParts), item) == std::end(kParts)) {
      throw std::invalid_argument("unknown train part '" + item + "' (encoder, decoder, pose, offset)");
    }
    out.push_back(item);
  }
  return out;
}

Trainer::Trainer(const TrainerConfig& config) : config_(config) {
  torch::manual_seed(config.seed);
  depth_ = std::make_unique<DepthModel>(config.card, config.device);
  pose_ = PoseNet(config.card.num_layers);
  offset_ = OffsetNet();
  if (config.init_depth > 0) {
    const double disp = 1.0 / config.init_depth, lo = 1.0 / config.card.max_depth,
                 hi = 1.0 / config.card.min_depth;
    if (!(disp > lo && disp < hi))
      throw std::invalid_argument("Trainer: init_depth must lie inside the depth range");
    depth_->decoder()->init_disparity_bias((disp - lo) / (hi - lo));
  }
  pose_->to(config.device);
  offset_->to(config.device);
  for (const std::string& part : config.train_parts) {
    if (std::find(std::begin(kParts), std::end(kParts), part) == std::end(kParts))
      throw std::invalid_argument("Trainer: unknown train part '" + part +
                                  "' (encoder, decoder, pose, offset)");
  }
  std::vector<torch::Tensor> params;
  const std::vector<torch::nn::Module*> mods = modules();
  for (size_t i = 0; i < mods.size(); ++i) {
    const bool trained = part_trained(config.train_parts, i);
    for (auto& p : mods[i]->parameters()) {
      p.set_requires_grad(trained);
      if (trained) params.push_back(p);
    }
  }
  if (params.empty()) throw std::invalid_argument("Trainer: nothing to train");
  optimizer_ =
      std::make_unique<torch::optim::Adam>(params, torch::optim::AdamOptions(config.learning_rate));
}

double Trainer::learning_rate(int epoch) const {
  return config_.learning_rate * std::pow(config_.lr_decay, config_.lr_step_epochs > 0
                                                                ? epoch / config_.lr_step_epochs
                                                                : 0);
}

std::vector<torch::Tensor> Trainer::parameters() const {
  return optimizer_->param_groups().front().params();
}

std::vector<torch::nn::Module*> Trainer::modules() const {
  auto* self = const_cast<Trainer*>(this);  // the modules' handles are not const-correct
  return {self->depth_->encoder().get(), self->depth_->decoder().get(), self->pose_.get(),
          self->offset_.get()};
}

std::vector<torch::Tensor> Trainer::buffers() {
  std::vector<torch::Tensor> out;
  for (auto* m : modules()) {
    for (auto& b : m->buffers()) out.push_back(b);
  }
  return out;
}

void Trainer::set_mode(bool training) {
  const bool bn_train = training && !config_.freeze_batch_norm;
  depth_->train(bn_train);  // (training drops the folded inference copy)
  // A network left out of train_parts is frozen whole: its batch-norm statistics too (in
  // train mode they would follow the data while its weights stay).
  const std::vector<torch::nn::Module*> mods = modules();
  for (size_t i = 0; i < mods.size(); ++i)
    mods[i]->train(bn_train && part_trained(config_.train_parts, i));
}

TrainerState Trainer::state() const {
  torch::NoGradGuard no_grad;
  TrainerState s;
  s.step = step_;
  for (auto* m : modules()) {
    for (const auto& p : m->parameters()) s.tensors.push_back(p.detach().clone());
    for (const auto& b : m->buffers()) s.tensors.push_back(b.detach().clone());
  }
  return s;
}

void Trainer::state_into(TrainerState* s) const {
  torch::NoGradGuard no_grad;
  size_t n = 0;
  for (auto* m : modules()) n += m->parameters().size() + m->buffers().size();
  if (s->tensors.size() != n) {
    *s = state();
    return;
  }
  size_t i = 0;
  for (auto* m : modules()) {
    for (const auto& p : m->parameters()) s->tensors[i++].copy_(p.detach());
    for (const auto& b : m->buffers()) s->tensors[i++].copy_(b.detach());
  }
  s->step = step_;
}

void Trainer::restore(const TrainerState& s) {
  torch::NoGradGuard no_grad;
  size_t i = 0;
  for (auto* m : modules()) {
    for (auto& p : m->parameters()) p.copy_(s.tensors.at(i++));
    for (auto& b : m->buffers()) b.copy_(s.tensors.at(i++));
  }
  if (i != s.tensors.size())
    throw std::invalid_argument("Trainer::restore: state of another model");
  optimizer_->state().clear();
  step_ = s.step;
}

std::vector<std::string> Trainer::load_weights(const Checkpoint& ckpt) {
  std::vector<std::string> loaded{"encoder", "depth"};
  load_module_state(*depth_->encoder(), ckpt, "encoder");
  load_module_state(*depth_->decoder(), ckpt, "depth");
  if (ckpt.has_component("pose_encoder") && ckpt.has_component("pose")) {
    load_module_state(*pose_->encoder, ckpt, "pose_encoder");
    load_module_state(*pose_->decoder, ckpt, "pose");
    loaded.push_back("pose");
  }
  if (ckpt.has_component("offset")) {
    load_module_state(*offset_, ckpt, "offset");
    loaded.push_back("offset");
  }
  auto it = ckpt.card.extra.find("step");
  if (it != ckpt.card.extra.end()) step_ = std::stoll(it->second);
  return loaded;
}

Checkpoint Trainer::checkpoint(bool copy) const {
  Checkpoint ckpt;
  ckpt.card = depth_->card();
  ckpt.card.extra["step"] = std::to_string(step_);
  ckpt.card.extra["epoch"] = std::to_string(epoch_);
  ckpt.card.extra["seed"] = std::to_string(config_.seed);
  add_module_state(ckpt, *depth_->encoder(), "encoder", copy);
  add_module_state(ckpt, *depth_->decoder(), "depth", copy);
  add_module_state(ckpt, *pose_->encoder, "pose_encoder", copy);
  add_module_state(ckpt, *pose_->decoder, "pose", copy);
  add_module_state(ckpt, *offset_, "offset", copy);
  return ckpt;
}

namespace {

Batch to_device(const TrainBatch& batch, torch::Device device) {
  Batch b;
  for (const auto& kv : batch.images) b.images[kv.first] = kv.second.to(device);
  for (const auto& kv : batch.inputs) b.inputs[kv.first] = kv.second.to(device);
  b.K = batch.K.to(device);
  return b;
}

}  // namespace

LossTerms Trainer::evaluate(const TrainBatch& batch, const std::map<int, torch::Tensor>* poses,
                            ForwardMemo* memo) {
  torch::NoGradGuard no_grad;
  depth_->eval();
  pose_->eval();
  offset_->eval();
  const Batch b = to_device(batch, config_.device);
  ObjectiveConfig objective = config_.objective;
  if (!objective.use_dfa) objective.use_df = false;
  return compute_objective(*depth_, pose_, objective.use_dfa ? &offset_ : nullptr, b, objective,
                           poses, memo);
}

LossTerms Trainer::step(const TrainBatch& batch, int epoch,
                        const std::function<void()>& after_backward,
                        const std::map<int, torch::Tensor>* poses) {
  epoch_ = epoch;
  const double lr = learning_rate(epoch);
  for (auto& group : optimizer_->param_groups()) {
    static_cast<torch::optim::AdamOptions&>(group.options()).lr(lr);
  }
  set_mode(true);
  const Batch b = to_device(batch, config_.device);
  optimizer_->zero_grad();
  ObjectiveConfig objective = config_.objective;
  if (step_ < config_.cross_view_warmup) {
    // OffsetNet still learns L_RE (it does not touch DepthNet), so its offsets are
    // trained by the time L_DF uses them.
    objective.use_df = false;
    objective.use_vda = objective.use_pc = false;
  }
  std::map<int, torch::Tensor> poses_on_device;
  if (poses) {
    for (const auto& kv : *poses) poses_on_device[kv.first] = kv.second.to(config_.device);
  }
  LossTerms L = compute_objective(*depth_, pose_, objective.use_dfa ? &offset_ : nullptr, b,
                                  objective, poses ? &poses_on_device : nullptr);
  {
    RECORD_USER_SCOPE("rcvc::backward");
    L.total.backward();
  }
  if (after_backward) after_backward();
  {
    RECORD_USER_SCOPE("rcvc::adam");
    optimizer_->step();
  }
  ++step_;
  for (auto* t :
       {&L.total, &L.photometric, &L.smoothness, &L.re, &L.df, &L.dfa, &L.vda, &L.pc, &L.pose}) {
    *t = t->detach();
  }
  L.disp = L.disp.detach();
  return L;
}

namespace {

// Flushes a folder to the disk (a rename in it is durable once it is); best effort.
void sync_path(const std::string& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY);
  if (fd >= 0) {
    ::fsync(fd);
    ::close(fd);
  }
}

bool is_optimizer_file(const std::string& name) {
  return name == "optimizer.pt" || name.rfind("optimizer_step", 0) == 0;
}

}  // namespace

// The pair is committed by one rename: the optimiser state goes to a file of its own
// (optimizer_step<step>_<pid>_<ns>_<n>.pt, fsynced), then checkpoint.rcvc, whose card names
// that file and its size, is renamed over the old one (Checkpoint::save: temporary file,
// fsync, rename). Until that rename the old checkpoint.rcvc and the optimiser file it
// names are untouched; the files no checkpoint names any more are removed afterwards.
void Trainer::save(const std::string& dir) const {
  fs::create_directories(dir);
  static std::atomic<uint64_t> counter{0};
  std::string name;
  do {  // a name no earlier save used (the one checkpoint.rcvc names stays untouched)
    const auto ns = std::chrono::duration_cast<std::chrono::nanoseconds>(
                        std::chrono::system_clock::now().time_since_epoch())
                        .count();
    name = "optimizer_step" + std::to_string(step_) + "_" + std::to_string(::getpid()) + "_" +
           std::to_string(ns) + "_" + std::to_string(counter++) + ".pt";
  } while (fs::exists(dir + "/" + name));
  const std::string opt = dir + "/" + name, tmp = opt + ".tmp";
  {
    torch::serialize::OutputArchive archive;
    optimizer_->save(archive);
    // Streamed through checked write()s (a full disk is an error, not a short file). After
    // an error the writer is told every byte went (a short count makes LibTorch's zip
    // writer abort in its destructor) and the error is raised once it returns.
    const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    if (fd < 0) throw CheckpointError(opt + ": cannot write: " + std::strerror(errno));
    int err = 0;
    try {
      archive.save_to([&](const void* data, size_t n) -> size_t {
        for (size_t off = 0; off < n && !err;) {
          const ssize_t w = ::write(fd, static_cast<const char*>(data) + off, n - off);
          if (w < 0 && errno != EINTR) err = errno;
          if (w > 0) off += size_t(w);
        }
        return n;
      });
    } catch (const std::exception&) {
      if (!err) err = EIO;
    }
    if (!err && ::fsync(fd) != 0) err = errno;
    if (::close(fd) != 0 && !err) err = errno;
    if (!err && ::rename(tmp.c_str(), opt.c_str()) != 0) err = errno;
    if (err) {
      ::unlink(tmp.c_str());
      throw CheckpointError(opt + ": cannot write the optimiser state: " + std::strerror(err));
    }
    sync_path(dir);  // the file is there before a checkpoint names it
  }
  Checkpoint ckpt = checkpoint();
  ckpt.card.extra["optimizer"] = name;
  ckpt.card.extra["optimizer_bytes"] = std::to_string(fs::file_size(opt));
  try {
    ckpt.save(dir + "/checkpoint.rcvc");  // the commit
  } catch (...) {
    std::error_code ec;
    fs::remove(opt, ec);
    throw;
  }
  sync_path(dir);
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    const std::string f = e.path().filename().string();
    if (is_optimizer_file(f) && f != name) fs::remove(e.path(), ec);
  }
}

bool Trainer::resume(const std::string& dir) {
  const std::string path = dir + "/checkpoint.rcvc";
  if (!fs::exists(path)) return false;
  const Checkpoint ckpt = Checkpoint::load(path);
  // The optimiser state: the file checkpoint.rcvc names, or (layout of before) optimizer.pt.
  std::string opt = dir + "/optimizer.pt";
  const auto named = ckpt.card.extra.find("optimizer");
  if (named != ckpt.card.extra.end()) {
    opt = dir + "/" + named->second;
    const auto bytes = ckpt.card.extra.find("optimizer_bytes");
    std::error_code ec;
    const auto size = fs::file_size(opt, ec);
    if (ec) throw CheckpointError(opt + ": the optimiser state " + path + " names is missing");
    if (bytes != ckpt.card.extra.end() && std::to_string(size) != bytes->second) {
      throw CheckpointError(opt + ": the optimiser state has " + std::to_string(size) + " bytes, " +
                            path + " says " + bytes->second);
    }
  }
  load_module_state(*depth_->encoder(), ckpt, "encoder");
  load_module_state(*depth_->decoder(), ckpt, "depth");
  load_module_state(*pose_->encoder, ckpt, "pose_encoder");
  load_module_state(*pose_->decoder, ckpt, "pose");
  load_module_state(*offset_, ckpt, "offset");
  step_ = std::stoll(ckpt.card.extra.count("step") ? ckpt.card.extra.at("step") : "0");
  epoch_ = std::stoi(ckpt.card.extra.count("epoch") ? ckpt.card.extra.at("epoch") : "0");
  if (fs::exists(opt)) {
    torch::serialize::InputArchive archive;
    archive.load_from(opt);
    optimizer_->load(archive);
  }
  return true;
}

}  // namespace core
}  // namespace rcvc_depth
