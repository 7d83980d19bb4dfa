#include "rcvc_depth/core/trainer.h"

#include <unistd.h>

#include <cmath>
#include <filesystem>

namespace rcvc_depth {
namespace core {

namespace fs = std::filesystem;

Trainer::Trainer(const TrainerConfig& config) : config_(config) {
  torch::manual_seed(config.seed);
  depth_ = std::make_unique<DepthModel>(config.card, config.device);
  pose_ = PoseNet(config.card.num_layers);
  offset_ = OffsetNet();
  pose_->to(config.device);
  offset_->to(config.device);
  std::vector<torch::Tensor> params;
  for (auto* m : std::vector<torch::nn::Module*>{depth_->encoder().get(), depth_->decoder().get(),
                                                 pose_.get(), offset_.get()}) {
    for (auto& p : m->parameters()) params.push_back(p);
  }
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

std::vector<torch::Tensor> Trainer::buffers() {
  std::vector<torch::Tensor> out;
  for (auto* m : std::vector<torch::nn::Module*>{depth_->encoder().get(), depth_->decoder().get(),
                                                 pose_.get(), offset_.get()}) {
    for (auto& b : m->buffers()) out.push_back(b);
  }
  return out;
}

LossTerms Trainer::step(const TrainBatch& batch, int epoch,
                        const std::function<void()>& after_backward) {
  epoch_ = epoch;
  const double lr = learning_rate(epoch);
  for (auto& group : optimizer_->param_groups()) {
    static_cast<torch::optim::AdamOptions&>(group.options()).lr(lr);
  }
  depth_->train(true);
  pose_->train(true);
  offset_->train(true);
  Batch b;
  for (const auto& kv : batch.images) b.images[kv.first] = kv.second.to(config_.device);
  for (const auto& kv : batch.inputs) b.inputs[kv.first] = kv.second.to(config_.device);
  b.K = batch.K.to(config_.device);
  optimizer_->zero_grad();
  ObjectiveConfig objective = config_.objective;
  if (step_ < config_.cross_view_warmup) {
    // OffsetNet still learns L_RE (it does not touch DepthNet), so its offsets are
    // trained by the time L_DF uses them.
    objective.use_df = false;
    objective.use_vda = objective.use_pc = false;
  }
  LossTerms L =
      compute_objective(*depth_, pose_, objective.use_dfa ? &offset_ : nullptr, b, objective);
  L.total.backward();
  if (after_backward) after_backward();
  optimizer_->step();
  ++step_;
  for (auto* t : {&L.total, &L.photometric, &L.smoothness, &L.re, &L.df, &L.dfa, &L.vda, &L.pc}) {
    *t = t->detach();
  }
  L.disp = L.disp.detach();
  return L;
}

void Trainer::save(const std::string& dir) const {
  fs::create_directories(dir);
  Checkpoint ckpt;
  ckpt.card = depth_->card();
  ckpt.card.extra["step"] = std::to_string(step_);
  ckpt.card.extra["epoch"] = std::to_string(epoch_);
  ckpt.card.extra["seed"] = std::to_string(config_.seed);
  add_module_state(ckpt, *depth_->encoder(), "encoder");
  add_module_state(ckpt, *depth_->decoder(), "depth");
  add_module_state(ckpt, *pose_->encoder, "pose_encoder");
  add_module_state(ckpt, *pose_->decoder, "pose");
  add_module_state(ckpt, *offset_, "offset");
  ckpt.save(dir + "/checkpoint.rcvc");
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
