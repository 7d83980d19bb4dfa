// The shipped models do what the README and docs/training.md say of them: their cards,
// metric depth from models/default_metric.rcvc on a town no run trained on, and on the real
// KITTI frames in ../shared (Velodyne ground truth) no pixel of the metric model pinned at
// the depth floor or ceiling (the previous default pinned 16-55 %) and its abs_rel, frame
// by frame, beside a constant depth's.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cstdio>
#include <fstream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "rcvc_depth/core/eval/depth_evaluation.h"
#include "rcvc_depth/core/geometry/camera_height_scale.h"
#include "rcvc_depth/core/kitti/lidar.h"
#include "rcvc_depth/core/geometry/depth_image.h"
#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/infer/depth_pipeline.h"
#include "rcvc_depth/core/eval/metrics.h"
#include "rcvc_depth/core/nets/pose_net.h"
#include "rcvc_depth/core/geometry/pose.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "rcvc_depth/core/threads.h"

#include "support/test_support.h"

using namespace rcvc_depth::core;

namespace {

const std::string kModels = std::string(RCVC_SOURCE_DIR) + "/models/";
const std::string kObject = std::string(RCVC_SOURCE_DIR) + "/../shared/data/real/kitti_object/";

cv::Mat predict(DepthModel& m, const cv::Mat& bgr) {
  const DepthOutput out = m.infer(bgr, ColorOrder::kBGR);
  const torch::Tensor d = out.depth[0][0].contiguous().cpu();
  return cv::Mat(int(d.size(0)), int(d.size(1)), CV_32FC1, d.data_ptr<float>()).clone();
}

double saturated_share(const cv::Mat& depth, const ModelCard& c) {
  return double(cv::countNonZero(depth < float(c.min_depth * 1.01)) +
                cv::countNonZero(depth > float(c.max_depth * 0.99))) /
         double(depth.total());
}

}  // namespace

TEST(ShippedModels, CardsSayWhatTheyAre) {
  for (const char* name : {"default_metric.rcvc", "default.rcvc"}) {
    const Checkpoint c = Checkpoint::load(kModels + name);
    EXPECT_EQ(c.card.width, 320) << name;
    EXPECT_EQ(c.card.height, 96) << name;
    EXPECT_EQ(c.card.metric, std::string(name) == "default_metric.rcvc") << name;
    EXPECT_DOUBLE_EQ(c.card.depth_scale, 1.0) << name;
    // The metric model learnt depth for fx / width 0.58 and scales it by each camera's.
    EXPECT_DOUBLE_EQ(c.card.focal_reference,
                     std::string(name) == "default_metric.rcvc" ? 0.58 : 0.0)
        << name;
    // Online adaptation needs PoseNet and OffsetNet beside DepthNet.
    for (const char* part : {"encoder", "depth", "pose_encoder", "pose", "offset"})
      EXPECT_TRUE(c.has_component(part)) << name << " lacks " << part;
  }
}

namespace {

struct TownScore {
  DepthMetrics metrics;
  size_t frames = 0;
  double saturated = 0;  // worst frame's share of pixels at the floor or ceiling
};

// The first 40 frames of the unseen town (rcvc_synth --seed 11, drive 1).
synth::Sequence unseen_town() {
  synth::SequenceConfig cfg;
  cfg.seed = 11 * 1000 + 1;
  cfg.frames = 40;
  return synth::Sequence(cfg);
}

// Frames 0, 5, .. 35 of the unseen town.
TownScore score_on_unseen_town(const std::string& name, bool median_scaling) {
  DepthModel model = DepthModel::load(kModels + name);
  const synth::Sequence seq = unseen_town();
  synth::Renderer r(seq.camera());
  synth::RenderedFrame f;
  EvalOptions o;
  o.median_scaling = median_scaling;
  std::vector<ImageEval> evals;
  TownScore t;
  for (int i = 0; i < seq.size(); i += 5) {
    seq.render(i, &r, &f);
    cv::Mat bgr;
    cv::cvtColor(f.rgb, bgr, cv::COLOR_RGB2BGR);
    const cv::Mat pred = predict(model, bgr);
    evals.push_back(evaluate_image(f.depth, pred, o));
    t.saturated = std::max(t.saturated, saturated_share(pred, model.card()));
  }
  t.metrics = mean_metrics(evals);
  t.frames = evals.size();
  std::printf(
      "%s, unseen town, %zu frames, median scaling %s: abs_rel %.4f, a1 %.3f, worst "
      "saturated share %.4f\n",
      name.c_str(), t.frames, median_scaling ? "on" : "off", t.metrics.abs_rel, t.metrics.a1,
      t.saturated);
  return t;
}

}  // namespace

// Metres without any scaling, on frames of the unseen town.
TEST(ShippedModels, MetricModelGivesMetresOnAnUnseenTown) {
  configure_threads(0);
  const TownScore t = score_on_unseen_town("default_metric.rcvc", false);
  EXPECT_LT(t.metrics.abs_rel, 0.16);  // measured 0.1146
  EXPECT_GT(t.metrics.a1, 0.78);       // measured 0.848
  EXPECT_LT(t.saturated, 0.02);
}

// The metric model's card has a focal reference (fx / width 0.58): through DepthPipeline (the
// nodelet's code) a camera of another focal length gets metres too. The unseen town seen by
// cameras of fx / width 0.45, 0.8 and 1.2, without any scaling; the network's depth
// unscaled (what a model without the reference gives) is far off at 0.8 and 1.2.
TEST(ShippedModels, MetricModelGivesMetresOnCamerasOfOtherFocalLengths) {
  configure_threads(0);
  auto model = std::make_shared<DepthModel>(DepthModel::load(kModels + "default_metric.rcvc"));
  EXPECT_DOUBLE_EQ(model->card().focal_reference, 0.58);
  DepthPipeline pipeline(model, ScaleMode::kNone);
  EvalOptions o;
  o.median_scaling = false;
  for (const double fx_ratio : {0.45, 0.8, 1.2}) {
    synth::SequenceConfig cfg;
    cfg.seed = 11 * 1000 + 1;
    cfg.frames = 40;
    cfg.fx_ratio = fx_ratio;
    const synth::Sequence seq(cfg);
    synth::Renderer r(seq.camera());
    synth::RenderedFrame f;
    std::vector<ImageEval> scaled, unscaled;
    for (int i = 0; i < seq.size(); i += 5) {
      seq.render(i, &r, &f);
      cv::Mat bgr;
      cv::cvtColor(f.rgb, bgr, cv::COLOR_RGB2BGR);
      const DepthFrame d = pipeline.run(bgr, ColorOrder::kBGR, seq.camera(), DepthSettings());
      scaled.push_back(evaluate_image(f.depth, d.depth, o));
      unscaled.push_back(evaluate_image(f.depth, predict(*model, bgr), o));
    }
    const double ours = mean_metrics(scaled).abs_rel, plain = mean_metrics(unscaled).abs_rel;
    std::printf("fx / width %.2f: abs_rel in metres %.4f (the network's depth unscaled %.4f)\n",
                fx_ratio, ours, plain);
    EXPECT_LT(ours, 0.16) << fx_ratio;
    if (fx_ratio > 0.6) EXPECT_GT(plain, 0.25) << fx_ratio;
  }
}

// The relative model (PoseNet's poses, the paper's setting), median-scaled as any relative
// model is scored: issue 14's targets (abs_rel <= 0.20, delta < 1.25 >= 0.70, < 2 % saturated).
TEST(ShippedModels, RelativeModelOnAnUnseenTown) {
  configure_threads(0);
  const TownScore t = score_on_unseen_town("default.rcvc", true);
  EXPECT_LT(t.metrics.abs_rel, 0.20);  // issue 14 target; measured 0.1896
  EXPECT_GT(t.metrics.a1, 0.70);       // measured 0.751
  EXPECT_LT(t.saturated, 0.02);
}

namespace {

struct GroundScore {
  long valid = 0, rejected = 0;
  double scale = 0, truth = 0;  // camera_height's (window median) and the depth's true one
};

// scale_mode camera_height as the nodelet runs it (default GroundPlaneConfig, camera 1.65 m
// above the road as rcvc_synth renders it) on the first 40 frames of the unseen town,
// against the true scale: the median over frames of median(ground truth / prediction).
GroundScore camera_height_on_unseen_town(const std::string& name) {
  DepthModel model = DepthModel::load(kModels + name);
  const synth::Sequence seq = unseen_town();
  synth::Renderer r(seq.camera());
  synth::RenderedFrame f;
  const PinholeIntrinsics& cam = seq.camera();
  const PinholeIntrinsics K = crop_and_resize(cam, cv::Rect(), model.card().width, model.card().height);
  CameraHeightScale height;
  std::vector<double> truth;
  for (int i = 0; i < seq.size(); ++i) {
    seq.render(i, &r, &f);
    cv::Mat bgr, gt;
    cv::cvtColor(f.rgb, bgr, cv::COLOR_RGB2BGR);
    const cv::Mat pred = predict(model, bgr);
    height.update(pred, K);
    cv::resize(f.depth, gt, pred.size(), 0, 0, cv::INTER_NEAREST);
    std::vector<double> ratios;
    for (int v = 0; v < gt.rows; ++v)
      for (int u = 0; u < gt.cols; ++u)
        if (gt.at<float>(v, u) > 0) ratios.push_back(gt.at<float>(v, u) / pred.at<float>(v, u));
    std::nth_element(ratios.begin(), ratios.begin() + ratios.size() / 2, ratios.end());
    truth.push_back(ratios[ratios.size() / 2]);
  }
  std::nth_element(truth.begin(), truth.begin() + truth.size() / 2, truth.end());
  GroundScore g;
  g.valid = height.valid_fits();
  g.rejected = height.rejected_fits();
  g.scale = height.scale();
  g.truth = truth[truth.size() / 2];
  std::printf("%s, unseen town, camera_height: %ld fits accepted, %ld rejected, scale %.4f, "
              "true scale %.4f (%+.1f %%)\n",
              name.c_str(), g.valid, g.rejected, g.scale, g.truth, 100 * (g.scale / g.truth - 1));
  return g;
}

}  // namespace

// scale_mode camera_height makes metres of either model, on a town neither trained on:
// the scale within 10 % of the truth (issue 14's target), and the share of frames whose
// ground plane is accepted: metric model 40 of 40 measured; relative model 28 of 40
// (70 %; issue 14's 80 % is for make demo's drive, where it accepted 43 of 50; the previous
// relative default accepted 4 of 40 here, scale +12.8 %).
TEST(ShippedModels, CameraHeightScaleOnAnUnseenTown) {
  configure_threads(0);
  for (const auto& [name, accepted] :
       std::vector<std::pair<std::string, double>>{{"default.rcvc", 0.65},
                                                   {"default_metric.rcvc", 0.95}}) {
    const GroundScore g = camera_height_on_unseen_town(name);
    EXPECT_GE(g.valid, accepted * (g.valid + g.rejected)) << name;
    EXPECT_LT(std::abs(g.scale / g.truth - 1), 0.10) << name;
  }
}

// Both shipped PoseNets see the motion: on consecutive frames of the unseen town their
// rotation error is below that of assuming no rotation (the metric run's own PoseNet, with
// the rotation unweighted in its regression, was above it: docs/training.md).
TEST(ShippedModels, PoseNetsBeatAssumingNoRotation) {
  configure_threads(0);
  synth::SequenceConfig cfg;
  cfg.seed = 11 * 1000 + 1;
  cfg.frames = 40;
  const synth::Sequence seq(cfg);
  synth::Renderer r(seq.camera());
  std::vector<cv::Mat> frames;
  synth::RenderedFrame f;
  for (int i = 0; i < seq.size(); ++i) {
    seq.render(i, &r, &f);
    cv::Mat bgr;
    cv::cvtColor(f.rgb, bgr, cv::COLOR_RGB2BGR);
    frames.push_back(bgr);
  }
  for (const char* name : {"default_metric.rcvc", "default.rcvc"}) {
    const Checkpoint ckpt = Checkpoint::load(kModels + name);
    PoseNet pose(ckpt.card.num_layers);
    load_module_state(*pose->encoder, ckpt, "pose_encoder");
    load_module_state(*pose->decoder, ckpt, "pose");
    pose->eval();
    DepthModel model = DepthModel::load(kModels + name);  // its input preprocessing
    torch::NoGradGuard no_grad;
    std::vector<torch::Tensor> est, truth;
    for (int i = 0; i + 1 < seq.size(); ++i) {
      est.push_back(pose->transform(model.preprocess(frames[size_t(i)], ColorOrder::kBGR),
                                    model.preprocess(frames[size_t(i + 1)], ColorOrder::kBGR),
                                    1)[0]);
      // Target i -> source i + 1: inv(T_w_{i+1}) T_w_i.
      const Eigen::Matrix4d T = (seq.camera_pose(i + 1).inverse() * seq.camera_pose(i)).matrix();
      truth.push_back(
          torch::from_blob(const_cast<double*>(T.data()), {4, 4}, torch::kFloat64).t().clone());
    }
    const PoseErrors e = pose_errors(torch::stack(est), torch::stack(truth));
    std::printf(
        "%s PoseNet, unseen town, %zu pairs: rotation error %.4f deg (no rotation: %.4f), "
        "|t| ratio %.3f\n",
        name, e.pairs, e.rotation_deg, e.constant_rotation_deg, e.t_ratio);
    EXPECT_LT(e.rotation_deg, 0.8 * e.constant_rotation_deg) << name;
  }
}

// docs/training.md's figures on the real frames (median-scaled, Garg crop), pinned: the
// model has seen two real drives (the KITTI odometry clips) beside a varied synthetic town
// and beats constant depth on every frame (the previous model on two of three, the
// synthetic-only model on one); no pixel sits at the floor or ceiling.
TEST(ShippedModels, MetricModelOnTheRealKittiFrames) {
  configure_threads(0);
  DepthModel model = DepthModel::load(kModels + "default_metric.rcvc");
  EvalOptions o;
  o.garg_crop = true;
  const std::map<std::string, double> documented = {
      {"000000", 0.2297}, {"000001", 0.2209}, {"000002", 0.2382}};
  for (const auto& [id, value] : documented) {
    const cv::Mat image = cv::imread(kObject + "image_2/" + id + ".png", cv::IMREAD_COLOR);
    ASSERT_FALSE(image.empty()) << id;
    const cv::Mat gt = kitti::velodyne_depth(kitti::read_velodyne(kObject + "velodyne/" + id + ".bin"),
                                      kitti::read_kitti_object_calib(kObject + "calib/" + id + ".txt"),
                                      image.cols, image.rows);
    const cv::Mat pred = predict(model, image);
    const ImageEval e = evaluate_image(gt, pred, o);
    const double ours = e.metrics.abs_rel;
    // The README's median-scaling ratios per frame, 1.00-1.27 (the network's depth; the
    // focal factor of these frames, 0.581 / 0.58, is 1.002).
    EXPECT_GT(e.ratio, 0.99) << id;
    EXPECT_LT(e.ratio, 1.28) << id;
    const double flat =
        evaluate_image(gt, cv::Mat(gt.size(), CV_32FC1, cv::Scalar(1.0f)), o).metrics.abs_rel;
    std::printf("KITTI object %s: abs_rel %.4f, constant depth %.4f, saturated %.4f\n", id.c_str(),
                ours, flat, saturated_share(pred, model.card()));
    EXPECT_NEAR(ours, value, 2e-3) << id;
    EXPECT_LT(ours, flat) << id;
    EXPECT_LT(saturated_share(pred, model.card()), 0.02) << id;
  }
}

namespace {

// The value in the README's "Accuracy on real frames" table of the row that starts with
// `row` (-1 when missing).
double readme_real_frame_figure(const std::string& row) {
  std::ifstream in(std::string(RCVC_SOURCE_DIR) + "/README.md");
  std::string line;
  bool section = false;
  while (std::getline(in, line)) {
    if (line.rfind("## ", 0) == 0) section = line == "## Accuracy on real frames";
    if (section && line.rfind("| " + row + " |", 0) == 0)
      return std::stod(line.substr(row.size() + 4));
  }
  return -1;
}

// rcvc_eval's abs_rel (all frames) of `model` (or a constant depth) on kitti_object,
// --crop none, as its JSON file gives it.
double eval_kitti_object(const std::string& model, bool median_scaling) {
  DepthEvalConfig c;
  c.model_path = model;
  c.constant = model.empty();
  c.root = kObject;
  c.gt_kind = "kitti-object";
  c.crop = "none";
  c.median = median_scaling ? "on" : "off";
  c.json_path = rcvc_test::temp_path("readme_eval").string() + ".json";
  run_depth_evaluation(c);
  const std::string json = rcvc_test::read_bytes(c.json_path);
  std::remove(c.json_path.c_str());
  return rcvc_test::json_all_abs_rel(json);
}

}  // namespace

// The README's real-frame figures are what rcvc_eval prints for the shipped metric model
// (--gt kitti-object --crop none, median-scaled and in metres) and for a constant depth.
TEST(ShippedModels, ReadmeRealFrameFiguresAreWhatRcvcEvalPrints) {
  RCVC_REQUIRE_DATA(kObject + "velodyne");
  configure_threads(0);
  const std::string model = kModels + "default_metric.rcvc";
  const double median = eval_kitti_object(model, true), metres = eval_kitti_object(model, false);
  const double constant = eval_kitti_object("", true);
  std::printf("kitti_object, --crop none: median-scaled %.4f, in metres %.4f, constant %.4f\n",
              median, metres, constant);
  EXPECT_NEAR(readme_real_frame_figure("median-scaled"), median, 2e-3);
  EXPECT_NEAR(readme_real_frame_figure("in metres (no scaling)"), metres, 2e-3);
  EXPECT_NEAR(readme_real_frame_figure("constant depth, median-scaled"), constant, 2e-3);
}
