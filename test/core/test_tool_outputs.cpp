// The tools' outputs by value (issue 20): rcvc_eval's metrics (table, --json, --per-frame)
// against the metrics recomputed here from the model's own DepthModel::infer with a plain
// loop written from Monodepth2's compute_errors (not core/metrics); rcvc_infer's depth files
// (.npy, 16-bit PNG, PLY) against DepthModel::infer on the same image; rcvc_adapt's counts,
// steps and files against what was asked; and the trainer's cross-view warm-up switch and
// learning-rate schedule on Trainer::step's outputs and the optimiser's rate.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <regex>
#include <sstream>
#include <string>
#include <vector>

#include "rcvc_depth/core/adapt/adaptation.h"
#include "rcvc_depth/core/switches.h"
#include "rcvc_depth/core/nets/checkpoint.h"
#include "rcvc_depth/core/train/dataset.h"
#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/synth/drive_writer.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "rcvc_depth/core/infer/tensor_image.h"
#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/core/train/trainer.h"
#include "support/test_support.h"

using namespace rcvc_depth::core;
namespace fs = std::filesystem;

namespace {

constexpr int kW = 96, kH = 64, kFrames = 7;  // 64 x 32 is too small for the decoder (padding)

std::string q(const fs::path& p) { return "'" + p.string() + "'"; }

// numpy's median (mean of the two middle values for an even count).
double np_median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

// Monodepth2's evaluate_depth + compute_errors for one image at the ground truth's size:
// gt in (1e-3, 80), optional median scaling, prediction clipped to [1e-3, 80].
struct Metrics {
  double v[7] = {0, 0, 0, 0, 0, 0, 0};  // abs_rel sq_rel rmse rmse_log a1 a2 a3
  double ratio = 1;
};
Metrics reference_metrics(const cv::Mat& gt, const cv::Mat& pred, bool median_scaling) {
  std::vector<double> g, p;
  for (int r = 0; r < gt.rows; ++r)
    for (int c = 0; c < gt.cols; ++c) {
      const double d = gt.at<float>(r, c);
      if (d > 1e-3 && d < 80) {
        g.push_back(d);
        p.push_back(pred.at<float>(r, c));
      }
    }
  Metrics m;
  if (median_scaling) m.ratio = np_median(g) / np_median(p);
  double se = 0, sle = 0;
  for (size_t i = 0; i < g.size(); ++i) {
    const double pi = std::min(80.0, std::max(1e-3, p[i] * m.ratio));
    const double t = std::max(g[i] / pi, pi / g[i]);
    m.v[0] += std::fabs(g[i] - pi) / g[i];
    m.v[1] += (g[i] - pi) * (g[i] - pi) / g[i];
    se += (g[i] - pi) * (g[i] - pi);
    sle += std::pow(std::log(g[i]) - std::log(pi), 2);
    m.v[4] += t < 1.25;
    m.v[5] += t < 1.5625;
    m.v[6] += t < 1.953125;
  }
  const double n = double(g.size());
  for (int k : {0, 1, 4, 5, 6}) m.v[k] /= n;
  m.v[2] = std::sqrt(se / n);
  m.v[3] = std::sqrt(sle / n);
  return m;
}

const char* kNames[7] = {"abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"};

// `"<subset>": {"frames": N, "abs_rel": x, ...}` of rcvc_eval's JSON.
std::map<std::string, double> json_subset(const std::string& json, const std::string& subset) {
  std::map<std::string, double> out;
  const size_t at = json.find("\"" + subset + "\": {");
  if (at == std::string::npos) return out;
  const std::string obj = json.substr(at, json.find('}', at) - at);
  const std::regex kv("\"([a-z_0-9]+)\": ([-+0-9.eE]+)");
  for (std::sregex_iterator it(obj.begin(), obj.end(), kv), end; it != end; ++it)
    out[(*it)[1]] = std::stod((*it)[2]);
  return out;
}

// The Markdown row "| <subset> | frames | abs_rel | ... | a3 |" of rcvc_eval's table.
std::vector<double> table_row(const std::string& text, const std::string& subset) {
  std::vector<double> v;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("| " + subset + " |", 0) != 0) continue;
    std::istringstream cells(line.substr(subset.size() + 4));
    std::string cell;
    while (std::getline(cells, cell, '|')) {
      if (cell.find_first_not_of(' ') != std::string::npos) v.push_back(std::stod(cell));
    }
  }
  return v;
}

class ToolOutputs : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    configure_threads(0);
    // The tools' outputs are compared with this process's to their printed digits: every
    // convolution on one kernel in both (each process would otherwise time its own choice,
    // and a Winograd convolution in one of them moves the depth by ~1e-6 of its value).
    setenv("RCVC_CONV_KERNEL", "prepacked", 1);
    switches().forced_conv_kernel = static_cast<int>(ConvKernel::kPrepacked);
    root_ = rcvc_test::fresh_dir("tool_outputs");
    synth::SequenceConfig cfg;
    cfg.width = kW;
    cfg.height = kH;
    cfg.frames = kFrames;
    const synth::Sequence seq(cfg);
    synth::Renderer r(seq.camera());
    synth::KittiDriveWriter w(root_.string(), "2026_01_01", 1, seq.camera());
    synth::RenderedFrame f;
    for (int i = 0; i < seq.size(); ++i) {
      seq.render(i, &r, &f);
      w.add(i, seq.time(i), seq.camera_pose(i), f);
    }
    const kitti::DriveRecord rec = w.finish();
    folder_ = rec.folder;
    fx_ratio_ = seq.camera().fx / double(kW);
    kitti::write_splits(root_.string(), "tiny", {rec}, {});
    // A test split of our own with both tags (which tag a frame has is the renderer's
    // business, tested in test_synth): frames 1..5, motion on the odd ones.
    std::string split;
    for (int i = 1; i <= 5; ++i)
      split += folder_ + " " + std::to_string(i) + " l " + (i % 2 ? "motion" : "static") + "\n";
    split_ = root_ / "eval_split.txt";
    rcvc_test::write_bytes(split_, split);
    // A metric model whose depth is near 10 m (depth_scale 50 on the untrained ~0.2), with
    // its weights shaken so that the depth varies over the image.
    ModelCard card;
    card.width = kW;
    card.height = kH;
    card.metric = true;
    card.depth_scale = 50;
    card.trained_on = "test_tool_outputs";
    torch::manual_seed(3);  // the same model on every run
    DepthModel m(card);
    {
      torch::NoGradGuard ng;
      for (auto& p : m.decoder()->parameters()) p.add_(0.05 * torch::randn_like(p));
    }
    model_ = root_ / "metric.rcvc";
    m.save(model_.string());
  }
  static void TearDownTestSuite() { fs::remove_all(root_); }

  static fs::path frame_path(const char* sub, int i) {
    return root_ / folder_ / sub / kitti::kitti_frame_name(i);
  }

  static fs::path root_, split_, model_;
  static std::string folder_;
  static double fx_ratio_;  // the drive camera's fx / width
};
fs::path ToolOutputs::root_, ToolOutputs::split_, ToolOutputs::model_;
std::string ToolOutputs::folder_;
double ToolOutputs::fx_ratio_ = 0;

}  // namespace

// rcvc_eval: every metric of every subset (JSON: 6 significant digits; table: its printed
// decimals) and every frame's abs_rel / a1 / ratio (--per-frame, 6 decimals) equal the
// metrics recomputed here from DepthModel::infer on the same image, the ground truth PNG
// read here (metres x 256), with and without median scaling.
TEST_F(ToolOutputs, EvalMetricsEqualARecomputationFromTheModelsOwnDepth) {
  DepthModel model = DepthModel::load(model_.string());
  for (const bool median : {false, true}) {
    SCOPED_TRACE(median ? "median scaling on" : "median scaling off (metric card)");
    // The reference: per frame, then the mean over frames per subset.
    std::map<std::string, std::vector<Metrics>> groups;
    std::vector<Metrics> frames;
    for (int i = 1; i <= 5; ++i) {
      const cv::Mat png = cv::imread(frame_path("proj_depth/groundtruth/image_02", i).string(),
                                     cv::IMREAD_UNCHANGED);
      ASSERT_EQ(png.type(), CV_16UC1);
      cv::Mat gt;
      png.convertTo(gt, CV_32F, 1.0 / 256.0);
      const cv::Mat img = cv::imread(frame_path("image_02/data", i).string(), cv::IMREAD_COLOR);
      ASSERT_EQ(img.cols, kW);
      const cv::Mat pred = tensor_to_mat(model.infer(img, ColorOrder::kBGR).depth[0][0]).clone();
      ASSERT_EQ(pred.size(), gt.size());
      const Metrics m = reference_metrics(gt, pred, median);
      frames.push_back(m);
      groups["all"].push_back(m);
      groups[i % 2 ? "motion" : "static"].push_back(m);
    }
    const fs::path json = root_ / (median ? "eval_median.json" : "eval_metric.json");
    std::string out;
    const int rc = rcvc_test::run(std::string(RCVC_EVAL_BIN) + " --model " + q(model_) + " --data " +
                                      q(root_) + " --split " + q(split_) + " --per-frame --json " +
                                      q(json) + (median ? " --median-scaling on" : "") +
                                      " --threads 2",
                                  &out);
    ASSERT_EQ(rc, 0) << out;
    EXPECT_NE(out.find(median ? "median scaling on" : "median scaling off"), std::string::npos)
        << out;
    const std::string js = rcvc_test::read_bytes(json);
    double worst_json = 0;
    for (const auto& [name, ms] : groups) {
      SCOPED_TRACE(name);
      const auto j = json_subset(js, name);
      ASSERT_EQ(j.count("frames"), 1u) << js;
      EXPECT_EQ(j.at("frames"), double(ms.size()));
      const std::vector<double> row = table_row(out, name);
      ASSERT_EQ(row.size(), 8u) << out;
      EXPECT_EQ(row[0], double(ms.size()));
      for (int k = 0; k < 7; ++k) {
        double mean = 0;
        for (const Metrics& m : ms) mean += m.v[k] / ms.size();
        const double got = j.at(kNames[k]);
        worst_json = std::max(worst_json, std::fabs(got - mean) / std::max(std::fabs(mean), 1e-3));
        EXPECT_NEAR(got, mean, 1e-5 * std::max(std::fabs(mean), 1e-3)) << kNames[k];
        // The table: abs_rel, sq_rel, rmse_log to 4 decimals, rmse and a1..a3 to 3.
        const double half = (k == 0 || k == 1 || k == 3) ? 0.5e-4 : 0.5e-3;
        EXPECT_NEAR(row[1 + k], mean, half + 1e-9) << kNames[k] << " in the table";
      }
    }
    std::printf("rcvc_eval (%s): abs_rel %.5f a1 %.4f rmse %.4f over 5 frames; worst JSON "
                "relative difference %.2e\n",
                median ? "median" : "metric", js.empty() ? 0.0 : json_subset(js, "all")["abs_rel"],
                json_subset(js, "all")["a1"], json_subset(js, "all")["rmse"], worst_json);
    if (median) {  // Monodepth2's printed ratio summary: np.median, np.std(r / median)
      std::vector<double> r;
      for (const Metrics& m : frames) r.push_back(m.ratio);
      const double med = np_median(r);
      double mean = 0, var = 0;
      for (double x : r) mean += x / med / r.size();
      for (double x : r) var += (x / med - mean) * (x / med - mean) / r.size();
      std::smatch s;
      ASSERT_TRUE(std::regex_search(js, s, std::regex("\"median_ratio\": ([-+0-9.eE]+)"))) << js;
      EXPECT_NEAR(std::stod(s[1]), med, 1e-5 * med);
      ASSERT_TRUE(std::regex_search(js, s, std::regex("\"ratio_spread\": ([-+0-9.eE]+)"))) << js;
      EXPECT_NEAR(std::stod(s[1]), std::sqrt(var), 1e-5 * std::sqrt(var) + 1e-9);
    } else {
      EXPECT_EQ(js.find("median_ratio"), std::string::npos) << "no ratio without median scaling";
    }
    // --per-frame: "| <folder> <frame> | abs_rel | a1 | ratio |", std::to_string's 6 decimals.
    for (int i = 1; i <= 5; ++i) {
      const std::regex row("\\| " + std::regex_replace(folder_, std::regex("/"), "/") + " " +
                           std::to_string(i) + " \\| ([0-9.]+) \\| ([0-9.]+) \\| ([0-9.]+) \\|");
      std::smatch s;
      ASSERT_TRUE(std::regex_search(out, s, row)) << "frame " << i << "\n" << out;
      const Metrics& m = frames[i - 1];
      EXPECT_NEAR(std::stod(s[1]), m.v[0], 5e-7 + 1e-9) << "frame " << i << " abs_rel";
      EXPECT_NEAR(std::stod(s[2]), m.v[4], 5e-7 + 1e-9) << "frame " << i << " a1";
      EXPECT_NEAR(std::stod(s[3]), m.ratio, 5e-7 + 1e-9) << "frame " << i << " ratio";
    }
  }
}

// rcvc_eval with a card whose focal_reference is half the drive camera's fx / width (the
// renderer's camera): every depth doubles, so the median-scaling ratio (truth / prediction)
// halves and the median-scaled abs_rel stays.
TEST_F(ToolOutputs, EvalScalesTheDepthOfAFocalReferenceCardByTheCamerasFocalLength) {
  Checkpoint ck = Checkpoint::load(model_.string());
  ck.card.focal_reference = fx_ratio_ / 2;
  const fs::path focal = root_ / "focal.rcvc";
  ck.save(focal.string());
  auto eval = [&](const fs::path& model, const char* name) {
    const fs::path json = root_ / name;
    std::string out;
    const int rc = rcvc_test::run(std::string(RCVC_EVAL_BIN) + " --model " + q(model) +
                                      " --data " + q(root_) + " --split " + q(split_) +
                                      " --median-scaling on --json " + q(json) + " --threads 2",
                                  &out);
    EXPECT_EQ(rc, 0) << out;
    const std::string js = rcvc_test::read_bytes(json);
    std::smatch m;
    EXPECT_TRUE(std::regex_search(js, m, std::regex("\"median_ratio\": ([-+0-9.eE]+)"))) << js;
    return std::make_pair(m.size() > 1 ? std::stod(m[1]) : 0.0, json_subset(js, "all")["abs_rel"]);
  };
  const auto [ratio, abs_rel] = eval(model_, "eval_plain.json");
  const auto [focal_ratio, focal_abs_rel] = eval(focal, "eval_focal.json");
  std::printf("median ratio %.6f -> %.6f with focal_reference %.4f; abs_rel %.6f, %.6f\n", ratio,
              focal_ratio, fx_ratio_ / 2, abs_rel, focal_abs_rel);
  EXPECT_NEAR(focal_ratio, ratio / 2, 1e-4 * ratio);
  EXPECT_NEAR(focal_abs_rel, abs_rel, 1e-4 * abs_rel);
}

// rcvc_infer: <name>_depth.npy is a numpy v1.0 '<f4' H x W array of the input's size
// holding DepthModel::infer(image, BGR, resize_to_input) (to 1e-6 relative);
// <name>_depth.png is uint16 round(depth x 256); <name>_disp.png an 8-bit colour image of
// the same size; <name>.ply a binary little-endian cloud with one vertex per pixel of depth
// in (0, --max-depth], at ((u - cx) / fx z, (v - cy) / fy z, z), with the pixel's colour.
TEST_F(ToolOutputs, InferWritesTheModelsDepthInEveryDocumentedFormat) {
  const fs::path dir = root_ / "infer_in", out_dir = root_ / "infer_out";
  fs::create_directories(dir);
  cv::Mat img = cv::imread(frame_path("image_02/data", 3).string(), cv::IMREAD_COLOR);
  cv::resize(img, img, cv::Size(90, 40), 0, 0, cv::INTER_LINEAR);  // not the model's size
  const fs::path in = dir / "pic.png";
  ASSERT_TRUE(cv::imwrite(in.string(), img));
  const double fx = 50, fy = 60, cx = 44, cy = 21;
  std::string out;
  const int rc = rcvc_test::run(std::string(RCVC_INFER_BIN) + " --model " + q(model_) +
                                    " --out " + q(out_dir) + " --npy --ply --fx 50 --fy 60 " +
                                    "--cx 44 --cy 21 --max-depth 10 --threads 2 " + q(in),
                                &out);
  ASSERT_EQ(rc, 0) << out;

  const cv::Mat bgr = cv::imread(in.string(), cv::IMREAD_COLOR);
  DepthModel model = DepthModel::load(model_.string());
  const cv::Mat want =
      tensor_to_mat(model.infer(bgr, ColorOrder::kBGR, true).depth[0][0]).clone();
  ASSERT_EQ(want.size(), cv::Size(90, 40));

  // .npy: magic, version 1.0, the header dict, 64-byte alignment, then H x W float32.
  const std::string npy = rcvc_test::read_bytes(out_dir / "pic_depth.npy");
  ASSERT_GT(npy.size(), 10u);
  EXPECT_EQ(npy.substr(0, 6), "\x93NUMPY");
  EXPECT_EQ(npy[6], '\x01');
  EXPECT_EQ(npy[7], '\x00');
  const size_t hlen = uint8_t(npy[8]) | (size_t(uint8_t(npy[9])) << 8);
  const std::string header = npy.substr(10, hlen);
  EXPECT_EQ((10 + hlen) % 64, 0u);
  EXPECT_NE(header.find("'descr': '<f4'"), std::string::npos) << header;
  EXPECT_NE(header.find("'fortran_order': False"), std::string::npos) << header;
  EXPECT_NE(header.find("'shape': (40, 90)"), std::string::npos) << header;
  ASSERT_EQ(npy.size(), 10 + hlen + 40 * 90 * sizeof(float));
  cv::Mat got(40, 90, CV_32F);
  std::memcpy(got.data, npy.data() + 10 + hlen, 40 * 90 * sizeof(float));
  double worst = 0, lo = 1e9, hi = 0;
  for (int v = 0; v < 40; ++v)
    for (int u = 0; u < 90; ++u) {
      const double a = got.at<float>(v, u), b = want.at<float>(v, u);
      worst = std::max(worst, std::fabs(a - b) / b);
      lo = std::min(lo, b);
      hi = std::max(hi, b);
    }
  EXPECT_LE(worst, 1e-6);
  EXPECT_GT(hi / lo, 1.05) << "the model's depth should vary over the image";

  // _depth.png: KITTI's uint16 metres x 256.
  const cv::Mat png = cv::imread((out_dir / "pic_depth.png").string(), cv::IMREAD_UNCHANGED);
  ASSERT_EQ(png.type(), CV_16UC1);
  ASSERT_EQ(png.size(), want.size());
  int png_off = 0;
  for (int v = 0; v < 40; ++v)
    for (int u = 0; u < 90; ++u)
      png_off += png.at<uint16_t>(v, u) != uint16_t(std::lround(want.at<float>(v, u) * 256.0));
  EXPECT_LE(png_off, 2) << "pixels whose PNG value is not round(depth x 256) (2 allowed for "
                           "rounding at a half)";
  const cv::Mat disp = cv::imread((out_dir / "pic_disp.png").string(), cv::IMREAD_UNCHANGED);
  EXPECT_EQ(disp.type(), CV_8UC3);
  EXPECT_EQ(disp.size(), want.size());

  // .ply
  const std::string ply = rcvc_test::read_bytes(out_dir / "pic.ply");
  const size_t end = ply.find("end_header\n");
  ASSERT_NE(end, std::string::npos);
  const std::string ph = ply.substr(0, end);
  EXPECT_EQ(ph.rfind("ply\nformat binary_little_endian 1.0\n", 0), 0u) << ph;
  std::smatch s;
  ASSERT_TRUE(std::regex_search(ph, s, std::regex("element vertex ([0-9]+)")));
  const size_t n = std::stoul(s[1]);
  size_t expect_n = 0;
  for (int v = 0; v < 40; ++v)
    for (int u = 0; u < 90; ++u) expect_n += want.at<float>(v, u) > 0 && want.at<float>(v, u) <= 10;
  EXPECT_EQ(n, expect_n);
  EXPECT_GT(expect_n, 0u);
  EXPECT_LT(expect_n, 3600u) << "--max-depth 10 should leave some pixels out (depth near 10 m)";
  ASSERT_EQ(ply.size(), end + 11 + n * 15);
  const char* p = ply.data() + end + 11;
  size_t i = 0;
  double worst_xyz = 0;
  int colour_off = 0;
  for (int v = 0; v < 40; ++v)
    for (int u = 0; u < 90; ++u) {
      const float z = want.at<float>(v, u);
      if (!(z > 0 && z <= 10) || i >= n) continue;
      float xyz[3];
      std::memcpy(xyz, p + 15 * i, 12);
      const uint8_t* rgb = reinterpret_cast<const uint8_t*>(p + 15 * i + 12);
      const double ex[3] = {(u - cx) / fx * z, (v - cy) / fy * z, z};
      for (int k = 0; k < 3; ++k) worst_xyz = std::max(worst_xyz, std::fabs(xyz[k] - ex[k]));
      const cv::Vec3b c = bgr.at<cv::Vec3b>(v, u);
      colour_off += rgb[0] != c[2] || rgb[1] != c[1] || rgb[2] != c[0];
      ++i;
    }
  EXPECT_LE(worst_xyz, 1e-5);
  EXPECT_EQ(colour_off, 0);
  std::printf("rcvc_infer: depth %.3f..%.3f m, npy worst relative difference %.2e, %d PNG values "
              "off round(d x 256), PLY %zu points, worst |xyz - expected| %.2e m\n",
              lo, hi, worst, png_off, n, worst_xyz);
}

// rcvc_adapt over the 7-frame drive (stride 1: windows t = 1..5): without --fine-tune 5
// windows, none held out, step 0, its consistency summary equal to the mean of the first /
// last windows' totals computed here by the same OnlineAdapter fed frame by frame, and the
// export equal to the input model; with --fine-tune, holdout every 2 and a guard that
// never fires: windows 0, 2, 4 held out, 2 updates of 3 steps (step 6), the checkpoint
// named by and holding step 6, the export changed; with learning rate 1 and guard 0 (no
// worsening tolerated) both updates are rolled back and the step stays 0.
TEST_F(ToolOutputs, AdaptCountsStepsAndFilesAreWhatWasAsked) {
  const std::string base = std::string(RCVC_ADAPT_BIN) + " --model " + q(model_) + " --drive " +
                           q(root_ / folder_) + " --threads 2";
  auto summary = [](const std::string& out) {
    std::smatch s;
    const std::regex r(
        "rcvc_adapt: ([0-9]+) windows \\(([0-9]+) held out\\), ([0-9]+) updates kept, ([0-9]+) "
        "rolled back, step ([0-9]+); consistency first ([0-9]+) windows ([-0-9.e+]+), last "
        "([0-9]+) ([-0-9.e+]+)");
    std::vector<double> v;
    if (std::regex_search(out, s, r))
      for (size_t k = 1; k < s.size(); ++k) v.push_back(std::stod(s[k]));
    return v;
  };
  auto max_diff = [](const DepthModel& a, const DepthModel& b) {
    double d = 0;
    auto pa = const_cast<DepthModel&>(a).encoder()->parameters();
    auto pb = const_cast<DepthModel&>(b).encoder()->parameters();
    for (size_t i = 0; i < pa.size(); ++i)
      d = std::max(d, (pa[i] - pb[i]).abs().max().item<double>());
    return d;
  };
  const DepthModel original = DepthModel::load(model_.string());

  // Consistency only.
  const fs::path exp0 = root_ / "adapt_off.rcvc";
  std::string out;
  ASSERT_EQ(rcvc_test::run(base + " --export " + q(exp0), &out), 0) << out;
  std::vector<double> v = summary(out);
  ASSERT_EQ(v.size(), 9u) << out;
  EXPECT_EQ(v[0], kFrames - 2);  // windows
  EXPECT_EQ(v[1], 0);            // held out: only when fine-tuning
  EXPECT_EQ(v[2], 0);
  EXPECT_EQ(v[3], 0);
  EXPECT_EQ(v[4], 0);
  EXPECT_EQ(v[5], 1);  // n / 10, at least 1
  {
    AdaptationConfig ac;
    ac.model_path = model_.string();
    ac.use_given_poses = false;
    OnlineAdapter adapter(ac);
    const torch::Tensor Kn = kitti::read_normalised_intrinsics((root_ / "2026_01_01/calib_cam_to_cam.txt").string());
    auto load = [&](int i) {
      const cv::Mat img = cv::imread(frame_path("image_02/data", i).string(), cv::IMREAD_COLOR);
      return adapter.prepare(img, ColorOrder::kBGR, Kn[0][0].item<double>() * img.cols,
                             Kn[1][1].item<double>() * img.rows, Kn[0][2].item<double>() * img.cols,
                             Kn[1][2].item<double>() * img.rows, 0.1 * i, std::nullopt);
    };
    std::vector<double> totals;
    for (int t = 1; t + 1 < kFrames; ++t)
      totals.push_back(adapter.process(load(t - 1), load(t), load(t + 1)).terms.total.item<double>());
    EXPECT_NEAR(v[6], totals.front(), 5e-6 + 1e-5 * totals.front()) << "first window";
    EXPECT_NEAR(v[8], totals.back(), 5e-6 + 1e-5 * totals.back()) << "last window";
    std::printf("rcvc_adapt: consistency first %.5f last %.5f (here: %.6f, %.6f)\n", v[6], v[8],
                totals.front(), totals.back());
  }
  // The same frames as an odometry sequence (image_0/%06d.png, calib.txt's P0 in pixels,
  // poses.txt): rcvc_adapt reads it as it reads the raw layout (kitti::read_drive), so the
  // windows and their consistency are the same.
  {
    const fs::path odo = root_ / "odometry_sequence";
    fs::create_directories(odo / "image_0");
    const cv::Mat first = cv::imread(frame_path("image_02/data", 0).string(), cv::IMREAD_COLOR);
    const torch::Tensor Kn =
        kitti::read_normalised_intrinsics((root_ / "2026_01_01/calib_cam_to_cam.txt").string());
    char p0[256];
    std::snprintf(p0, sizeof(p0), "P0: %.12g 0 %.12g 0 0 %.12g %.12g 0 0 0 1 0\n",
                  Kn[0][0].item<double>() * first.cols, Kn[0][2].item<double>() * first.cols,
                  Kn[1][1].item<double>() * first.rows, Kn[1][2].item<double>() * first.rows);
    rcvc_test::write_bytes(odo / "calib.txt", p0);
    for (int i = 0; i < kFrames; ++i) {
      char name[32];
      std::snprintf(name, sizeof(name), "%06d.png", i);
      fs::copy_file(frame_path("image_02/data", i), odo / "image_0" / name);
    }
    fs::copy_file(root_ / folder_ / "poses.txt", odo / "poses.txt");
    std::string odo_out;
    ASSERT_EQ(rcvc_test::run(std::string(RCVC_ADAPT_BIN) + " --model " + q(model_) + " --drive " +
                                 q(odo) + " --threads 2",
                             &odo_out),
              0)
        << odo_out;
    const std::vector<double> w = summary(odo_out);
    ASSERT_EQ(w.size(), 9u) << odo_out;
    EXPECT_EQ(w[0], v[0]);  // windows
    EXPECT_NEAR(w[6], v[6], 1e-5 * v[6]) << "first window";
    EXPECT_NEAR(w[8], v[8], 1e-5 * v[8]) << "last window";
  }
  const DepthModel e0 = DepthModel::load(exp0.string());
  EXPECT_EQ(e0.card().width, kW);
  EXPECT_EQ(e0.card().height, kH);
  const double d0 = max_diff(original, e0);
  EXPECT_LE(d0, 1e-2) << "without fine-tuning the export is the input model (fp16)";

  // Fine-tuning, every update kept.
  const fs::path exp1 = root_ / "adapt_on.rcvc", ck = root_ / "adapt_ckpt";
  ASSERT_EQ(rcvc_test::run(base + " --fine-tune --lr 1e-3 --holdout-every 2 --steps-per-window 3 "
                               "--guard 1e9 --checkpoint-every 1 --checkpoint-dir " + q(ck) +
                               " --export " + q(exp1),
                           &out),
            0)
      << out;
  v = summary(out);
  ASSERT_EQ(v.size(), 9u) << out;
  EXPECT_EQ(v[0], 5);
  EXPECT_EQ(v[1], 3);  // windows 0, 2, 4
  EXPECT_EQ(v[2], 2);
  EXPECT_EQ(v[3], 0);
  EXPECT_EQ(v[4], 6);  // 2 updates x 3 steps
  // A line per checkpoint taken on the way (scripts/adaptation_curve.sh reads them): after
  // the two trained windows, 2 and 4 (middle frames 2 and 4), at steps 3 and 6.
  {
    const std::regex line("checkpoint (\\S+) after window ([0-9]+) \\(pass ([0-9]+), frame ([0-9]+)\\)");
    std::vector<std::smatch> m;
    for (auto it = std::sregex_iterator(out.begin(), out.end(), line); it != std::sregex_iterator(); ++it)
      m.push_back(*it);
    ASSERT_EQ(m.size(), 2u) << out;
    for (size_t k = 0; k < 2; ++k) {
      EXPECT_EQ(std::stoi(m[k][2]), int(2 + 2 * k));
      EXPECT_EQ(std::stoi(m[k][3]), 0);
      EXPECT_EQ(std::stoi(m[k][4]), int(2 + 2 * k));
      EXPECT_EQ(fs::path(m[k][1].str()).filename().string().rfind(k ? "adapt_step00000006_" : "adapt_step00000003_", 0), 0u) << m[k][1];
      EXPECT_TRUE(fs::exists(m[k][1].str()));
    }
  }
  std::smatch s;
  ASSERT_TRUE(std::regex_search(out, s, std::regex("rcvc_adapt: checkpoint (\\S+)"))) << out;
  const fs::path ckpt = s[1].str();
  EXPECT_TRUE(fs::exists(ckpt));
  EXPECT_EQ(ckpt.parent_path(), ck);
  EXPECT_EQ(ckpt.filename().string().rfind("adapt_step00000006_", 0), 0u) << ckpt;
  const DepthModel e1 = DepthModel::load(exp1.string());
  const double d1 = max_diff(original, e1);
  EXPECT_GT(d1, 10 * d0 + 1e-3) << "6 Adam steps at 1e-3 should move the weights";

  // Every update rolled back: a diverging rate and no worsening tolerated.
  ASSERT_EQ(rcvc_test::run(base + " --fine-tune --lr 1 --holdout-every 2 --guard 0", &out), 0)
      << out;
  v = summary(out);
  ASSERT_EQ(v.size(), 9u) << out;
  EXPECT_EQ(v[1], 3);
  EXPECT_EQ(v[2], 0);
  EXPECT_EQ(v[3], 2);
  EXPECT_EQ(v[4], 0);
  std::printf("rcvc_adapt: export moved %.2e (off) / %.2e (6 steps) from the input\n", d0, d1);
}

// The trainer's warm-up: with cross_view_warmup 2, steps 0 and 1 have L_DF = L_VDA = 0 and
// total = L_ph + 0.01 L_sm + 0.05 L_RE (OffsetNet still learns L_RE); from step 2 on L_DF
// and L_VDA are positive and total = ... + 0.005 L_DF + 0.005 L_VDA. The learning rate
// at epoch e is lr0 x decay^floor(e / lr_step_epochs), in the optimiser itself.
TEST_F(ToolOutputs, TrainerWarmupSwitchAndLearningRateSchedule) {
  DatasetConfig d;
  d.root = root_.string();
  d.split_file = (root_ / "splits/tiny/train_files.txt").string();
  d.width = kW;
  d.height = kH;
  d.augment = false;
  const KittiDataset ds(d);
  DataLoader loader(ds, 1, 1, 0, false);
  TrainerConfig t;
  t.card.width = kW;
  t.card.height = kH;
  t.learning_rate = 8e-5;
  t.lr_step_epochs = 2;
  t.lr_decay = 0.1;
  t.cross_view_warmup = 2;
  t.objective.voxel.nx = 8;
  t.objective.voxel.ny = 6;
  t.objective.voxel.nz = 8;
  Trainer trainer(t);
  const int epochs[5] = {0, 1, 2, 3, 4};
  for (int k = 0; k < 5; ++k) {
    SCOPED_TRACE("step " + std::to_string(k));
    const LossTerms L = trainer.step(loader.get(0, size_t(k % ds.size())), epochs[k]);
    const double ph = L.photometric.item<double>(), sm = L.smoothness.item<double>(),
                 re = L.re.item<double>(), df = L.df.item<double>(), vda = L.vda.item<double>();
    const double total = L.total.item<double>();
    EXPECT_GT(re, 0);
    if (k < 2) {
      EXPECT_EQ(df, 0.0);
      EXPECT_EQ(vda, 0.0);
    } else {
      EXPECT_GT(df, 0.0);
      EXPECT_GT(vda, 0.0);
    }
    const double want = ph + 0.01 * sm + 0.05 * re + 0.005 * df + 0.005 * vda;
    EXPECT_NEAR(total, want, 1e-6 * want);
    const double lr = static_cast<const torch::optim::AdamOptions&>(
                          trainer.optimizer().param_groups().front().options())
                          .lr();
    const double lr_want = 8e-5 * std::pow(0.1, epochs[k] / 2);
    EXPECT_NEAR(lr, lr_want, 1e-12 * lr_want + 1e-20);
    EXPECT_NEAR(trainer.learning_rate(epochs[k]), lr_want, 1e-12 * lr_want + 1e-20);
    std::printf("step %d epoch %d: lr %.3g, ph %.5f re %.5f df %.5f vda %.5f total %.6f\n", k,
                epochs[k], lr, ph, re, df, vda, total);
  }
  EXPECT_EQ(trainer.global_step(), 5);

  // The rate is the one the step applies: Adam's first step moves every weight whose
  // gradient is well above eps by lr (m / sqrt(v) = g / |g|), so a fresh trainer's first
  // step at epoch 2 moves them by 8e-6, not 8e-5.
  torch::manual_seed(0);
  Trainer fresh(t);
  std::vector<torch::Tensor> before;
  for (const auto& p : fresh.parameters()) before.push_back(p.detach().clone());
  fresh.step(loader.get(0, 0), 2);
  std::vector<torch::Tensor> moved;
  const auto after = fresh.parameters();
  for (size_t i = 0; i < after.size(); ++i) {
    const torch::Tensor d = (after[i].detach() - before[i]).abs().flatten();
    moved.push_back(d.masked_select(d > 0));
  }
  const double med = torch::cat(moved).median().item<double>();
  EXPECT_NEAR(med, 8e-6, 0.02 * 8e-6) << "median |change| of the weights in the first step";
  std::printf("first step at epoch 2: median |weight change| %.4g (lr 8e-6)\n", med);
}

// A stereo-trained Monodepth2 model (encoder.pth use_stereo = True, made by
// test/python/monodepth2_reference.py --use-stereo) imports with a metric card and
// Monodepth2's scale 5.4: DepthModel's depth is 5.4 x the reference's disp_to_depth depth
// (within 1e-4 of its range). (Without the flag: relative, scale 1, Monodepth2Import.*.)
TEST(Monodepth2StereoImport, IsMetricWithScale5Point4) {
  configure_threads(0);
  const fs::path dir = rcvc_test::fresh_dir("m2stereo");
  const std::string py = RCVC_PYTHON, src = RCVC_SOURCE_DIR;
  for (const bool stereo : {true}) {
    const fs::path out = dir / (stereo ? "stereo" : "mono");
    ASSERT_EQ(rcvc_test::run(py + " " + src + "/test/python/monodepth2_reference.py --out " +
                                 q(out) + " --num-layers 18 --height 64 --width 96 --seed 1" +
                                 (stereo ? " --use-stereo" : ""),
                             out.string() + ".ref.log"),
              0)
        << rcvc_test::read_bytes(out.string() + ".ref.log");
    const fs::path model_file = out / "model.rcvc";
    ASSERT_EQ(rcvc_test::run(py + " " + src + "/scripts/import_monodepth2.py " + q(out / "model") +
                                 " -o " + q(model_file) + " --trained-on 'random test'",
                             out.string() + ".import.log"),
              0)
        << rcvc_test::read_bytes(out.string() + ".import.log");
    DepthModel model = DepthModel::load(model_file.string());
    EXPECT_EQ(model.card().metric, stereo);
    EXPECT_EQ(model.card().depth_scale, stereo ? 5.4 : 1.0);
    const Checkpoint ref = Checkpoint::load_tensors((out / "reference.rcvc").string());
    torch::NoGradGuard ng;
    const torch::Tensor input = *ref.find("input");
    const torch::Tensor depth = model.infer(input).depth;
    const torch::Tensor want = (stereo ? 5.4 : 1.0) * *ref.find("depth_0");
    const double range = (want.max() - want.min()).item<double>();
    const double diff = (depth - want).abs().max().item<double>() / range;
    EXPECT_LE(diff, 1e-4);
    std::printf("%s import: metric %d, depth_scale %g, depth vs %g x reference: %.2e of range\n",
                stereo ? "stereo" : "mono", int(model.card().metric), model.card().depth_scale,
                stereo ? 5.4 : 1.0, diff);
  }
  fs::remove_all(dir);
}
