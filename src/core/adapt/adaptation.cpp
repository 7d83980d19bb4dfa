#include "rcvc_depth/core/adapt/adaptation.h"

#include <algorithm>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <stdexcept>

#include "rcvc_depth/core/adapt/model_registry.h"

namespace rcvc_depth {
namespace core {

namespace fs = std::filesystem;

namespace {

constexpr char kPrefix[] = "adapt_step";

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

torch::Tensor to_tensor(const Eigen::Isometry3d& T) {
  torch::Tensor t = torch::empty({1, 4, 4}, torch::kFloat32);
  auto a = t.accessor<float, 3>();
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) a[0][i][j] = static_cast<float>(T.matrix()(i, j));
  return t;
}

bool finite(const torch::Tensor& x) { return std::isfinite(x.item<double>()); }

// The step number of "adapt_step<step>_<time>.rcvc", or -1.
long long step_of(const std::string& name) {
  if (name.rfind(kPrefix, 0) != 0 || fs::path(name).extension() != ".rcvc") return -1;
  try {
    return std::stoll(name.substr(std::strlen(kPrefix)));
  } catch (const std::exception&) {
    return -1;
  }
}

}  // namespace

OnlineAdapter::OnlineAdapter(const AdaptationConfig& config) : config_(config) {
  if (config_.steps_per_window < 1) throw std::invalid_argument("steps_per_window must be >= 1");
  if (config_.guard_threshold < 0) throw std::invalid_argument("guard_threshold must be >= 0");
  Checkpoint ckpt;
  if (config_.resume) {
    if (config_.checkpoint_dir.empty())
      throw std::invalid_argument("resume needs a checkpoint directory");
    resumed_from_ = latest_checkpoint(config_.checkpoint_dir, &resume_skipped_, &ckpt);
  }
  if (resumed_from_.empty()) ckpt = Checkpoint::load(config_.model_path);  // names the file
  TrainerConfig tc;
  tc.card = ckpt.card;
  tc.card.extra.clear();
  tc.learning_rate = config_.learning_rate;
  tc.lr_step_epochs = 0;
  tc.objective = config_.objective;
  tc.seed = config_.seed;
  tc.device = config_.device;
  tc.train_parts = config_.train_parts;
  tc.freeze_batch_norm = true;  // one window is no batch to take statistics from
  trainer_ = std::make_unique<Trainer>(tc);
  loaded_ = trainer_->load_weights(ckpt);
  last_good_ = trainer_->state();
  if (config_.drift_limit < 0) throw std::invalid_argument("drift_limit must be >= 0");
  // The depth guard's reference: the weights as loaded (a resumed run: its checkpoint's).
  if (config_.fine_tune && config_.anchor_frames > 0) offline_ = snapshot();
}

double OnlineAdapter::depth_drift(DepthModel& model) const {
  double worst = 0.0;
  for (size_t i = 0; i < anchors_.size(); ++i) {
    torch::Tensor r = torch::log(model.infer(anchors_[i]).depth.clamp_min(1e-6)) - anchor_log_depth_[i];
    if (!card().metric) r = r - r.flatten().median();  // relative depth: its scale is free
    worst = std::max(worst, r.abs().mean().item<double>());
  }
  return worst;
}

AdaptFrame OnlineAdapter::prepare(const cv::Mat& image, ColorOrder order, double fx, double fy,
                                  double cx, double cy, double stamp,
                                  std::optional<Eigen::Isometry3d> camera_pose) const {
  const ModelCard& c = card();
  AdaptFrame f;
  f.image = trainer_->depth().preprocess(image, order);
  const double sx = double(c.width) / image.cols, sy = double(c.height) / image.rows;
  // Scaled as the training data's intrinsics are (calibration / image size * model size).
  f.K = intrinsics_matrix(fx * sx, fy * sy, cx * sx, cy * sy, 1);
  f.camera_pose = camera_pose;
  f.stamp = stamp;
  return f;
}

OnlineAdapter::Window OnlineAdapter::make_window(const AdaptFrame& prev, const AdaptFrame& ref,
                                                 const AdaptFrame& next, bool use_poses) {
  Window w;
  w.batch.images[-1] = prev.image;
  w.batch.images[0] = ref.image;
  w.batch.images[1] = next.image;
  w.batch.K = ref.K;
  if (use_poses && prev.camera_pose && ref.camera_pose && next.camera_pose) {
    // T target -> source = (source in odom)^-1 (target in odom).
    Eigen::Isometry3d T_prev = prev.camera_pose->inverse() * *ref.camera_pose;
    Eigen::Isometry3d T_next = next.camera_pose->inverse() * *ref.camera_pose;
    const double s = update_pose_scale(prev, ref, next, T_prev, T_next);
    if (std::isfinite(s)) {
      T_prev.translation() *= s;
      T_next.translation() *= s;
      w.poses[-1] = to_tensor(T_prev).to(config_.device);
      w.poses[1] = to_tensor(T_next).to(config_.device);
    }
  }
  return w;
}

double OnlineAdapter::update_pose_scale(const AdaptFrame& prev, const AdaptFrame& ref,
                                        const AdaptFrame& next, const Eigen::Isometry3d& T_prev,
                                        const Eigen::Isometry3d& T_next) {
  if (config_.pose_scale > 0) return config_.pose_scale;
  if (card().metric) return 1.0 / card().depth_scale;
  const double given = 0.5 * (T_prev.translation().norm() + T_next.translation().norm());
  if (given > 1e-3) {  // standing still says nothing about the scale
    torch::NoGradGuard no_grad;
    PoseNet& pose = trainer_->pose();
    pose->eval();
    const torch::Tensor r = ref.image.to(config_.device);
    const double pn = 0.5 * (pose->transform(r, prev.image.to(config_.device), -1)
                                 .index({0, torch::indexing::Slice(0, 3), 3})
                                 .norm()
                                 .item<double>() +
                             pose->transform(r, next.image.to(config_.device), 1)
                                 .index({0, torch::indexing::Slice(0, 3), 3})
                                 .norm()
                                 .item<double>());
    scale_ratios_.push_back(pn / given);
    if (scale_ratios_.size() > 50) scale_ratios_.pop_front();
  }
  return pose_scale();
}

double OnlineAdapter::pose_scale() const {
  if (config_.pose_scale > 0) return config_.pose_scale;
  if (card().metric) return 1.0 / card().depth_scale;
  if (scale_ratios_.empty()) return std::nan("");
  std::vector<double> v(scale_ratios_.begin(), scale_ratios_.end());
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

LossTerms OnlineAdapter::evaluate(const AdaptFrame& prev, const AdaptFrame& ref,
                                  const AdaptFrame& next, bool use_poses) {
  const Window w = make_window(prev, ref, next, use_poses && config_.use_given_poses);
  return trainer_->evaluate(w.batch, w.poses.empty() ? nullptr : &w.poses, memo());
}

WindowResult OnlineAdapter::process(const AdaptFrame& prev, const AdaptFrame& ref,
                                    const AdaptFrame& next) {
  WindowResult r;
  const Window w = make_window(prev, ref, next, config_.use_given_poses);
  const auto* poses = w.poses.empty() ? nullptr : &w.poses;
  r.pose_source = poses ? "given" : "posenet";
  auto t0 = std::chrono::steady_clock::now();
  r.terms = trainer_->evaluate(w.batch, poses, memo());
  r.eval_ms = ms_since(t0);
  const long index = windows_++;
  auto finish = [&]() -> WindowResult& {
    r.step = trainer_->global_step();
    r.weights_version = weights_version_;
    return r;
  };
  if (!config_.fine_tune) return finish();

  if (config_.holdout_every > 0 && index % config_.holdout_every == 0) {
    // Held out: never trained on; its objective at the current (last good) weights is
    // what the next updates are judged against.
    r.held_out = true;
    holdout_ = w;
    holdout_value_ = r.terms.total.item<double>();
    r.note = "held out for the guard";
    if (offline_ && anchors_.size() < size_t(config_.anchor_frames)) {
      anchors_.push_back(ref.image.to(config_.device).clone());
      anchor_log_depth_.push_back(torch::log(offline_->infer(anchors_.back()).depth.clamp_min(1e-6)));
    }
    return finish();
  }
  if (!holdout_) {
    r.note = "no held-out window yet";
    return finish();
  }
  if (!finite(r.terms.total)) {
    r.note = "non-finite objective on this window: not trained on";
    return finish();
  }
  if (config_.max_update_rate > 0 && updated_once_ &&
      std::chrono::duration<double>(std::chrono::steady_clock::now() - last_update_).count() <
          1.0 / config_.max_update_rate) {
    r.note = "max_update_rate";
    return finish();
  }

  t0 = std::chrono::steady_clock::now();
  last_update_ = t0;
  updated_once_ = true;
  bool ok = true;
  for (int i = 0; i < config_.steps_per_window && ok; ++i) {
    const LossTerms L = trainer_->step(w.batch, 0, {}, poses);
    ok = finite(L.total);
  }
  memo_.clear();  // outputs of the weights before the step
  r.step_ms = ms_since(t0);
  const auto* hposes = holdout_->poses.empty() ? nullptr : &holdout_->poses;
  r.guard_before = holdout_value_;
  if (ok) r.guard_after = trainer_->evaluate(holdout_->batch, hposes, memo()).total.item<double>();
  const bool objective_ok = ok && std::isfinite(r.guard_after) &&
                            r.guard_after <= r.guard_before * (1.0 + config_.guard_threshold);
  std::shared_ptr<DepthModel> adapted;  // the depth guard's copy, handed off when kept
  if (objective_ok && !anchors_.empty()) {
    adapted = snapshot();
    r.drift = depth_drift(*adapted);
  }
  const bool drifted = config_.drift_limit > 0 && std::isfinite(r.drift) &&
                       r.drift > config_.drift_limit;
  if (!objective_ok || drifted) {
    trainer_->restore(last_good_);
    memo_.clear();  // outputs of the weights rolled back
    r.rolled_back = true;
    ++rollbacks_;
    char buf[160];
    std::snprintf(buf, sizeof(buf), "rolled back: held-out objective %.5g -> %.5g (limit +%.0f%%)",
                  r.guard_before, r.guard_after, 100.0 * config_.guard_threshold);
    r.note = ok ? buf : "rolled back: non-finite training loss";
    if (objective_ok) {
      std::snprintf(buf, sizeof(buf),
                    "rolled back: depth drifted %.4f from the offline model's (limit %.4f)",
                    r.drift, config_.drift_limit);
      r.note = buf;
    }
  } else {
    trainer_->state_into(&last_good_);
    holdout_value_ = r.guard_after;
    if (std::isfinite(r.drift)) drift_ = r.drift;
    r.updated = true;
    since_snapshot_ += config_.steps_per_window;
    since_checkpoint_ += config_.steps_per_window;
    if (config_.snapshot_every > 0 && since_snapshot_ >= config_.snapshot_every) {
      handoff(adapted);
      since_snapshot_ = 0;
      r.snapshot = true;
    }
    if (config_.checkpoint_every > 0 && since_checkpoint_ >= config_.checkpoint_every &&
        !config_.checkpoint_dir.empty()) {
      r.checkpoint = save_checkpoint();
      since_checkpoint_ = 0;
    }
  }
  r.update_ms = ms_since(t0);
  return finish();
}

std::shared_ptr<DepthModel> OnlineAdapter::snapshot() const {
  auto model = std::make_shared<DepthModel>(card(), config_.device);
  Checkpoint c;  // refers to the adapter's weights; load_module_state copies them
  add_module_state(c, *trainer_->depth().encoder(), "encoder", false);
  add_module_state(c, *trainer_->depth().decoder(), "depth", false);
  load_module_state(*model->encoder(), c, "encoder");
  load_module_state(*model->decoder(), c, "depth");
  model->eval();
  model->fold_batch_norm();
  return model;
}

void OnlineAdapter::handoff(std::shared_ptr<DepthModel> model) {
  if (!model) model = snapshot();
  // One forward at the card's size here, on the adaptation thread: the copy's convolutions
  // pack their weights (the kernel choices are the process's, PackedConv), so the reader's
  // first frame with it costs a forward, not a warm-up.
  model->infer(torch::zeros({1, 3, card().height, card().width}));
  weights_version_ = ModelRegistry::instance().publish(
      config_.registry_key, std::move(model),
      "online adaptation, step " + std::to_string(trainer_->global_step()));
}

std::string OnlineAdapter::save_checkpoint() {
  if (config_.checkpoint_dir.empty()) throw std::runtime_error("no checkpoint directory set");
  fs::create_directories(config_.checkpoint_dir);
  const std::time_t now = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&now, &tm);
  char name[96];
  std::snprintf(name, sizeof(name), "%s%08lld_%04d%02d%02dT%02d%02d%02dZ.rcvc", kPrefix,
                static_cast<long long>(trainer_->global_step()), tm.tm_year + 1900, tm.tm_mon + 1,
                tm.tm_mday, tm.tm_hour, tm.tm_min, tm.tm_sec);
  Checkpoint ckpt = trainer_->checkpoint(false);  // written right away: no copy
  ckpt.card.extra.erase("epoch");
  ckpt.card.trained_on += "; adapted online";
  const std::string path = (fs::path(config_.checkpoint_dir) / name).string();
  ckpt.save(path);  // temporary file + fsync + rename
  return path;
}

std::string OnlineAdapter::latest_checkpoint(const std::string& dir,
                                             std::vector<std::string>* skipped,
                                             Checkpoint* loaded) {
  std::vector<std::pair<long long, std::string>> found;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    const std::string name = e.path().filename().string();
    const long long s = step_of(name);
    if (s >= 0 && e.is_regular_file()) found.emplace_back(s, e.path().string());
  }
  std::sort(found.begin(), found.end(), std::greater<>());
  for (const auto& f : found) {
    try {
      Checkpoint c = Checkpoint::load(f.second);
      if (loaded) *loaded = std::move(c);
      return f.second;
    } catch (const std::exception& e) {
      if (skipped) skipped->push_back(f.second + ": " + e.what());
    }
  }
  return "";
}

}  // namespace core
}  // namespace rcvc_depth
