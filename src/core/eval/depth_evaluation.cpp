#include "rcvc_depth/core/eval/depth_evaluation.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <memory>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <vector>

#include "rcvc_depth/core/eval/metrics.h"
#include "rcvc_depth/core/geometry/camera.h"
#include "rcvc_depth/core/geometry/camera_height_scale.h"
#include "rcvc_depth/core/geometry/depth_image.h"
#include "rcvc_depth/core/geometry/pose.h"
#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/infer/tensor_image.h"
#include "rcvc_depth/core/kitti/files.h"
#include "rcvc_depth/core/kitti/lidar.h"
#include "rcvc_depth/core/losses/photometric.h"
#include "rcvc_depth/core/nets/pose_net.h"
#include "rcvc_depth/core/train/dataset.h"

namespace rcvc_depth {
namespace core {
namespace {

namespace fs = std::filesystem;

std::string frame_file(int frame, const char* ext) {
  char name[32];
  std::snprintf(name, sizeof(name), "%010d.%s", frame, ext);
  return name;
}

// What the frames add up to.
struct Totals {
  std::map<std::string, std::vector<ImageEval>> groups;
  std::string frame_lines;
  bool any_garg = false;
  std::vector<double> ratios;
  // Saturation of the sigmoid: predicted pixels within 1 % of the depth floor/ceiling,
  // and the 95th / 5th percentile ratio of predicted and of true depth (per frame).
  double floor_px = 0, ceiling_px = 0, all_px = 0, spread_pred = 0, spread_gt = 0;
  int spread_n = 0;
};

// The table on stdout and the JSON file.
void report(const DepthEvalConfig& c, const std::string& split_file, size_t frames,
            const EvalOptions& opt, const DepthModel* model, const CameraHeightScale* height,
            Totals& t) {
  const std::string what = c.constant ? std::string("constant depth") : c.model_path;
  const char* crop_note = c.protocol == "eigen" || c.crop == "garg"
                              ? "garg"
                              : (t.any_garg ? "garg (KITTI-size frames)" : "none");
  const char* mask_note = c.protocol == "kitti-depth" ? "gt > 0" : "gt in (1e-3, 80) m";
  // Monodepth2's preprocessing is named; the default's line is as it always was.
  const std::string pre_note =
      !c.constant && c.preprocess != "default" ? ", preprocess " + c.preprocess : "";
  std::printf(
      "rcvc_eval: %s on %s (%zu frames), median scaling %s, protocol %s (%s, crop %s)%s\n\n",
      what.c_str(), split_file.c_str(), frames, opt.median_scaling ? "on" : "off",
      c.protocol.c_str(), mask_note, crop_note, pre_note.c_str());
  std::printf("| subset | frames | abs_rel | sq_rel | rmse | rmse_log | a1 | a2 | a3 |\n");
  std::printf("|---|---|---|---|---|---|---|---|---|\n");
  std::ostringstream json;
  json << "{\n  \"model\": \"" << what << "\",\n  \"split\": \"" << split_file << "\",\n"
       << "  \"protocol\": \"" << c.protocol << "\",\n"
       << (pre_note.empty() ? "" : "  \"preprocess\": \"" + c.preprocess + "\",\n")
       << "  \"median_scaling\": " << (opt.median_scaling ? "true" : "false")
       << ",\n  \"subsets\": {";
  bool first = true;
  for (const char* name : {"all", "motion", "static"}) {
    if (!t.groups.count(name)) continue;
    const DepthMetrics m = mean_metrics(t.groups[name]);
    std::printf("| %s | %zu | %.4f | %.4f | %.3f | %.4f | %.3f | %.3f | %.3f |\n", name,
                t.groups[name].size(), m.abs_rel, m.sq_rel, m.rmse, m.rmse_log, m.a1, m.a2, m.a3);
    json << (first ? "" : ",") << "\n    \"" << name
         << "\": {\"frames\": " << t.groups[name].size();
    const auto v = m.values();
    for (size_t i = 0; i < v.size(); ++i)
      json << ", \"" << DepthMetrics::names()[i] << "\": " << v[i];
    json << "}";
    first = false;
  }
  json << "\n  }";
  if (t.all_px > 0) {
    std::printf(
        "\ndepth floor / ceiling (within 1 %% of %g / %g): %.2f %% / %.2f %% of the pixels\n",
        model->card().min_depth, model->card().max_depth, 100 * t.floor_px / t.all_px,
        100 * t.ceiling_px / t.all_px);
    json << ",\n  \"floor_share\": " << t.floor_px / t.all_px
         << ",\n  \"ceiling_share\": " << t.ceiling_px / t.all_px;
  }
  if (t.spread_n > 0) {
    std::printf("depth p95/p5 (mean over frames): predicted %.2f, ground truth %.2f\n",
                t.spread_pred / t.spread_n, t.spread_gt / t.spread_n);
    json << ",\n  \"p95_p5_pred\": " << t.spread_pred / t.spread_n
         << ",\n  \"p95_p5_gt\": " << t.spread_gt / t.spread_n;
  }
  const RatioSummary rs = summarize_ratios(t.ratios);  // as Monodepth2 prints them
  if (opt.median_scaling && !t.ratios.empty())
    json << ",\n  \"median_ratio\": " << rs.median << ",\n  \"ratio_spread\": " << rs.spread;
  if (height)
    json << ",\n  \"ground_fits_accepted\": " << height->valid_fits()
         << ",\n  \"ground_fits\": " << height->valid_fits() + height->rejected_fits()
         << ",\n  \"camera_height_scale\": " << height->scale();
  json << "\n}\n";
  if (opt.median_scaling && !t.ratios.empty()) {
    std::printf("\nmedian scaling ratio: median %.3f, std(ratios / median) %.3f\n", rs.median,
                rs.spread);
  }
  if (height) {
    const long n = height->valid_fits() + height->rejected_fits();
    const double truth = rs.median;  // median scaling's ratio
    std::printf(
        "\ncamera_height %.2f m: ground fits accepted %ld of %ld (%.1f %%), scale %.4f (median "
        "of the last %d valid fits) against the true %.4f (%+.1f %%)\n",
        c.camera_height, height->valid_fits(), n, n > 0 ? 100.0 * height->valid_fits() / n : 0.0,
        height->scale(), height->config().window, truth, 100.0 * (height->scale() / truth - 1));
  }
  if (c.per_frame) {
    std::printf("\n| frame | abs_rel | a1 | median-scaling ratio |\n|---|---|---|---|\n%s",
                t.frame_lines.c_str());
  }
  if (!c.json_path.empty()) kitti::write_text_atomic(c.json_path, json.str());
}

}  // namespace

// --poses: PoseNet (of a checkpoint written with --export-all) on the pair (frame, frame + 1)
// of every split entry, against the relative pose of the drive's poses.txt. Beside it the
// errors of a guess that knows no image: no rotation, and the split's mean translation.
void evaluate_poses(const std::string& model_path, const std::string& root,
                    const std::string& split_file, const std::string& json_path) {
  const Checkpoint ckpt = Checkpoint::load(model_path);
  if (!ckpt.has_component("pose_encoder") || !ckpt.has_component("pose"))
    throw std::runtime_error(model_path +
                             ": no PoseNet in this checkpoint (export with --export-all)");
  PoseNet pose(ckpt.card.num_layers);
  load_module_state(*pose->encoder, ckpt, "pose_encoder");
  load_module_state(*pose->decoder, ckpt, "pose");
  pose->eval();
  DatasetConfig dc;
  dc.root = root;
  dc.split_file = split_file;
  dc.width = ckpt.card.width;
  dc.height = ckpt.card.height;
  dc.frame_ids = {0, 1};
  dc.augment = false;
  dc.load_poses = true;
  const KittiDataset ds(dc);
  DepthModel depth = DepthModel::load(model_path);
  torch::NoGradGuard no_grad;
  std::vector<torch::Tensor> est, truth;
  std::vector<Sample> samples;
  std::vector<torch::Tensor> depths;
  for (size_t i = 0; i < ds.size(); ++i) {
    Sample s = ds.get(i);
    const torch::Tensor target = s.images.at(0).unsqueeze(0), source = s.images.at(1).unsqueeze(0);
    est.push_back(pose->transform(target, source, 1)[0]);
    truth.push_back(s.poses.at(1));
    torch::Tensor d = disp_to_depth(depth.forward(target).disp.at(0), depth.card().min_depth,
                                    depth.card().max_depth)
                          .second;
    const torch::Tensor focal =
        focal_depth_factor(s.K.unsqueeze(0), target.size(3), depth.card().focal_reference);
    depths.push_back(focal.defined() ? d * focal : d);
    samples.push_back(std::move(s));
    std::fprintf(stderr, "\r%zu/%zu", i + 1, ds.size());
  }
  std::fprintf(stderr, "\n");
  if (est.empty()) throw std::runtime_error(split_file + ": no frames");
  const PoseErrors e = pose_errors(torch::stack(est), torch::stack(truth));
  // The photometric loss (SSIM + L1, auto-masked, as training) of frame + 1 warped onto the
  // frame with the model's own depth and PoseNet's pose, the true pose (its translation in
  // the depth's units: times |t| ratio for a relative model) and no motion: how far
  // PoseNet's poses are from what training with them needs.
  double ph_posenet = 0, ph_true = 0, ph_still = 0;
  const double gauge = depth.card().metric ? 1.0 : e.t_ratio;
  for (size_t i = 0; i < samples.size(); ++i) {
    const torch::Tensor target = samples[i].images.at(0).unsqueeze(0);
    const torch::Tensor source = samples[i].images.at(1).unsqueeze(0);
    const torch::Tensor K = samples[i].K.unsqueeze(0);
    auto ph = [&](const torch::Tensor& T) {
      const torch::Tensor w = warp_to_target(source, depths[i], K, T.unsqueeze(0));
      return photometric_loss(target, {w}, {source}).loss.item<double>();
    };
    torch::Tensor G = truth[i].clone();
    G.slice(0, 0, 3).select(1, 3).mul_(gauge);
    ph_posenet += ph(est[i]) / double(samples.size());
    ph_true += ph(G) / double(samples.size());
    ph_still += ph(torch::eye(4)) / double(samples.size());
  }
  std::printf("rcvc_eval: PoseNet of %s on %s (%zu frame pairs, frame -> frame + 1)\n\n",
              model_path.c_str(), split_file.c_str(), e.pairs);
  std::printf(
      "| | rotation error (deg) | translation error (m) | translation error, |t| rescaled "
      "(m) |\n|---|---|---|---|\n");
  std::printf("| PoseNet | %.4f | %.4f | %.4f |\n", e.rotation_deg, e.translation_m,
              e.translation_scaled_m);
  std::printf("| no rotation, mean translation | %.4f | %.4f | %.4f |\n\n", e.constant_rotation_deg,
              e.constant_translation_m, e.constant_translation_m);
  std::printf("|t_PoseNet| / |t_true|: median %.3f; true motion per frame: %.3f m, %.3f deg\n",
              e.t_ratio, e.true_translation_m, e.constant_rotation_deg);
  std::printf(
      "photometric loss of the pair with the model's depth: PoseNet's pose %.4f, the true pose "
      "%.4f, no motion %.4f\n",
      ph_posenet, ph_true, ph_still);
  if (!json_path.empty()) {
    std::ostringstream json;
    json << "{\n  \"model\": \"" << model_path << "\",\n  \"split\": \"" << split_file
         << "\",\n  \"pairs\": " << e.pairs << ",\n  \"rotation_error_deg\": " << e.rotation_deg
         << ",\n  \"translation_error_m\": " << e.translation_m
         << ",\n  \"translation_error_scaled_m\": " << e.translation_scaled_m
         << ",\n  \"t_ratio\": " << e.t_ratio
         << ",\n  \"constant_rotation_error_deg\": " << e.constant_rotation_deg
         << ",\n  \"constant_translation_error_m\": " << e.constant_translation_m
         << ",\n  \"photometric_posenet\": " << ph_posenet
         << ",\n  \"photometric_true_pose\": " << ph_true
         << ",\n  \"photometric_no_motion\": " << ph_still << "\n}\n";
    kitti::write_text_atomic(json_path, json.str());
  }
}

void run_depth_evaluation(const DepthEvalConfig& c) {
  const bool object = c.gt_kind == "kitti-object";
  std::string split_file = fs::path(c.split).is_absolute() ? c.split : c.root + "/" + c.split;
  std::vector<kitti::SplitEntry> entries;
  if (object) {  // every image of image_2/, named by its id
    split_file = c.root + "/image_2";
    std::vector<std::string> ids;
    for (const auto& f : fs::directory_iterator(split_file)) {
      if (f.path().extension() == ".png") ids.push_back(f.path().stem().string());
    }
    std::sort(ids.begin(), ids.end());
    for (const auto& id : ids) {
      kitti::SplitEntry e;
      e.folder = id;
      entries.push_back(e);
    }
    if (entries.empty()) throw std::runtime_error(split_file + ": no PNG images");
  } else {
    entries = kitti::read_split(split_file);
  }
  std::unique_ptr<DepthModel> model;
  EvalOptions opt;
  opt.scale = c.scale;
  opt.median_scaling = true;
  if (!c.constant) {
    model = std::make_unique<DepthModel>(DepthModel::load(c.model_path));
    model->set_resize_mode(parse_resize(c.preprocess));
    if (c.median == "auto") opt.median_scaling = !model->card().metric;
  }
  if (c.median == "on") opt.median_scaling = true;
  if (c.median == "off") opt.median_scaling = false;
  if (!c.save_dir.empty()) fs::create_directories(c.save_dir);

  std::unique_ptr<CameraHeightScale> height;
  PinholeIntrinsics height_K;
  if (c.camera_height > 0) {
    if (object) throw std::invalid_argument("--camera-height needs a KITTI raw layout (--data)");
    GroundPlaneConfig g;
    g.camera_height = c.camera_height;
    height = std::make_unique<CameraHeightScale>(g);
  }
  Totals t;
  // A raw drive's normalised intrinsics (its date folder's calib_cam_to_cam.txt), read once
  // per date and camera.
  std::map<std::string, torch::Tensor> intrinsics;
  auto normalised_K = [&](const std::string& date, char side) {
    torch::Tensor& K = intrinsics[date + side];
    if (!K.defined())
      K = kitti::read_normalised_intrinsics(c.root + "/" + date + "/calib_cam_to_cam.txt", side);
    return K;
  };
  for (size_t k = 0; k < entries.size(); ++k) {
    const kitti::SplitEntry& e = entries[k];
    const std::string drive = c.root + "/" + e.folder;
    const std::string date = e.folder.substr(0, e.folder.find('/'));
    const char side = e.side == 'r' ? 'r' : 'l';
    const std::string cam = e.side == 'r' ? "image_03" : "image_02";
    cv::Mat gt;
    if (c.gt_kind == "png") {
      const std::string p =
          drive + "/proj_depth/groundtruth/" + cam + "/" + frame_file(e.frame, "png");
      const cv::Mat png = cv::imread(p, cv::IMREAD_UNCHANGED);
      if (png.empty() || png.type() != CV_16UC1)
        throw std::runtime_error(p + ": missing or not a 16-bit depth PNG");
      gt = kitti::kitti_png_to_depth(png);
    }
    const std::string img_path = object ? c.root + "/image_2/" + e.folder + ".png"
                                        : drive + "/" + cam + "/data/" + frame_file(e.frame, "png");
    const cv::Mat image = cv::imread(img_path, cv::IMREAD_COLOR);
    if (image.empty()) throw std::runtime_error(img_path + ": cannot read image");
    double fx_ratio = 0;  // fx / width of the camera (a card with focal_reference scales by it)
    if (object) {
      const kitti::VelodyneCalib calib =
          kitti::read_kitti_object_calib(c.root + "/calib/" + e.folder + ".txt");
      gt = kitti::velodyne_depth(kitti::read_velodyne(c.root + "/velodyne/" + e.folder + ".bin"),
                                 calib, image.cols, image.rows);
      fx_ratio = calib.P2(0, 0) / double(image.cols);
    } else if (c.gt_kind == "velodyne") {
      gt = kitti::velodyne_depth(
          kitti::read_velodyne(drive + "/velodyne_points/data/" + frame_file(e.frame, "bin")),
          kitti::read_raw_velodyne_calib(c.root + "/" + date), image.cols, image.rows);
    }
    // Per image: a KITTI-size frame does not turn the c.crop on for the frames after it.
    if (c.protocol == "eigen") {  // Monodepth2's eigen c.split: 1e-3..80 m and the Garg c.crop
      opt.garg_crop = true;
    } else if (c.protocol == "kitti-depth") {  // its other splits: gt > 0, no c.crop
      opt.garg_crop = false;
      opt.range_mask = false;
    } else {
      opt.garg_crop = c.crop == "garg" || (c.crop == "auto" && gt.cols >= 1000);
    }
    t.any_garg = t.any_garg || opt.garg_crop;
    cv::Mat pred;
    if (c.constant) {
      pred = cv::Mat(gt.size(), CV_32FC1, cv::Scalar(1.0f));
    } else {
      const DepthOutput out = model->infer(image, ColorOrder::kBGR);
      pred = tensor_to_mat(out.depth[0][0]);
      const ModelCard& card = model->card();
      if (card.focal_reference > 0) {
        if (!object) fx_ratio = normalised_K(date, side)[0][0].item<double>();
        pred *= focal_depth_factor(fx_ratio, 1.0, card.focal_reference);
      }
      t.floor_px += cv::countNonZero(pred < float(card.min_depth * 1.01));
      t.ceiling_px += cv::countNonZero(pred > float(card.max_depth * 0.99));
      t.all_px += double(pred.total());
      const double sp = depth_spread(pred), sg = depth_spread(gt);
      if (sp > 0 && sg > 0) {
        t.spread_pred += sp;
        t.spread_gt += sg;
        ++t.spread_n;
      }
    }
    if (height && !c.constant) {  // the model's own depth, at its size, as the nodelet fits it
      if (!height_K.valid()) {
        const torch::Tensor Kn = normalised_K(date, side);
        height_K.width = pred.cols;
        height_K.height = pred.rows;
        height_K.fx = Kn[0][0].item<double>() * pred.cols;
        height_K.cx = Kn[0][2].item<double>() * pred.cols;
        height_K.fy = Kn[1][1].item<double>() * pred.rows;
        height_K.cy = Kn[1][2].item<double>() * pred.rows;
      }
      height->update(pred, height_K, image);
    }
    const ImageEval r = evaluate_image(gt, pred, opt);
    t.groups["all"].push_back(r);
    if (!e.tag.empty()) t.groups[e.tag].push_back(r);
    t.ratios.push_back(r.ratio);
    if (c.per_frame) {
      t.frame_lines += "| " + (object ? e.folder : e.folder + " " + std::to_string(e.frame)) +
                       " | " + std::to_string(r.metrics.abs_rel) + " | " +
                       std::to_string(r.metrics.a1) + " | " + std::to_string(r.ratio) + " |\n";
    }
    if (!c.save_dir.empty() && !c.constant) {
      cv::Mat big;
      cv::resize(pred, big, image.size(), 0, 0, cv::INTER_LINEAR);
      const cv::Mat colour = colorize_inverse_depth(big, 0, 0, true);  // the nodelet's view
      cv::Mat both;
      cv::vconcat(image, colour, both);
      kitti::write_png_atomic(c.save_dir + "/" + std::to_string(k) + ".png", both);
    }
    std::fprintf(stderr, "\r%zu/%zu", k + 1, entries.size());
  }
  std::fprintf(stderr, "\n");
  report(c, split_file, entries.size(), opt, model.get(), height.get(), t);
}

}  // namespace core
}  // namespace rcvc_depth
