#include "rcvc_depth/core/trainer.h"

#include <ATen/record_function.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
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

LossTerms Trainer::evaluate(const TrainBatch& batch, const std::map<int, torch::Tensor>* poses) {
  torch::NoGradGuard no_grad;
  depth_->eval();
  pose_->eval();
  offset_->eval();
  const Batch b = to_device(batch, config_.device);
  ObjectiveConfig objective = config_.objective;
  if (!objective.use_dfa) objective.use_df = false;
  return compute_objective(*depth_, pose_, objective.use_dfa ? &offset_ : nullptr, b, objective,
                           poses);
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

void Trainer::save(const std::string& dir) const {
  fs::create_directories(dir);
  checkpoint().save(dir + "/checkpoint.rcvc");
  torch::serialize::OutputArchive archive;
  optimizer_->save(archive);
  const std::string tmp = dir + "/optimizer.pt.tmp" + std::to_string(::getpid());
  archive.save_to(tmp);
  fs::rename(tmp, dir + "/optimizer.pt");
}

bool Trainer::resume(const std::string& dir) {
  const std::string path = dir + "/checkpoint.rcvc";
  if (!fs::exists(path)) return false;
  const Checkpoint ckpt = Checkpoint::load(path);
  load_module_state(*depth_->encoder(), ckpt, "encoder");
  load_module_state(*depth_->decoder(), ckpt, "depth");
  load_module_state(*pose_->encoder, ckpt, "pose_encoder");
  load_module_state(*pose_->decoder, ckpt, "pose");
  load_module_state(*offset_, ckpt, "offset");
  step_ = std::stoll(ckpt.card.extra.count("step") ? ckpt.card.extra.at("step") : "0");
  epoch_ = std::stoi(ckpt.card.extra.count("epoch") ? ckpt.card.extra.at("epoch") : "0");
  if (fs::exists(dir + "/optimizer.pt")) {
    torch::serialize::InputArchive archive;
    archive.load_from(dir + "/optimizer.pt");
    optimizer_->load(archive);
  }
  return true;
}

}  // namespace core
}  // namespace rcvc_depth
