// Monodepth2's preprocessing (issue 18): core/infer/pil_resize.h gives the same bytes as Pillow's
// Image.resize(size, LANCZOS) (test/python/pil_resize_reference.py: Pillow's own outputs on
// synthetic images and on the real KITTI frames, colour and grey, down, up, odd sizes, one
// axis only), and DepthModel with Resize::kMonodepth2 gives the depth of Monodepth2's
// test_simple steps in Python (the same script, --test-simple, with a random-weight
// Monodepth2 model of test/python/monodepth2_reference.py imported by
// scripts/import_monodepth2.py) within 1e-4 relative, where the default preprocessing is
// measurably further off; rcvc_infer / rcvc_eval take --preprocess.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "rcvc_depth/core/nets/checkpoint.h"
#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/infer/pil_resize.h"
#include "rcvc_depth/core/threads.h"
#include "support/test_support.h"

using namespace rcvc_depth::core;
namespace fs = std::filesystem;

using rcvc_test::fresh_dir;
using rcvc_test::read_bytes;
using rcvc_test::run;

namespace {

const std::string kReal = std::string(RCVC_SOURCE_DIR) + "/../shared/data/real";
const std::string kParityImage = kReal + "/kitti_object/image_2/000001.png";  // 1242 x 375

std::string q(const fs::path& p) { return "'" + p.string() + "'"; }

std::string python(const std::string& script) {
  return std::string(RCVC_PYTHON) + " " + RCVC_SOURCE_DIR + "/" + script;
}

struct ResizeCase {
  std::string name, input, mode, set;
  int width = 0, height = 0;
};

// ---------------------------------------------------------------------------
// Byte equality with Pillow

class PilResize : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = fresh_dir("pil_resize");
    const std::string data = fs::exists(kReal) ? " --data " + q(kReal) : "";
    rc_ = run(python("test/python/pil_resize_reference.py") + " --out " + q(dir_) + data,
              dir_ / "reference.log");
  }
  static void TearDownTestSuite() { fs::remove_all(dir_); }
  void SetUp() override { ASSERT_EQ(rc_, 0) << read_bytes(dir_ / "reference.log"); }

  static std::vector<ResizeCase> cases(const std::string& set) {
    std::vector<ResizeCase> v;
    std::ifstream in(dir_ / "cases.txt");
    std::string line;
    while (std::getline(in, line)) {
      std::istringstream is(line);
      ResizeCase c;
      is >> c.name >> c.input >> c.width >> c.height >> c.mode >> c.set;
      if (c.set == set) v.push_back(c);
    }
    return v;
  }

  // Every case of `set` resized here and by Pillow: the bytes are equal. Returns the cases.
  static int expect_all_equal(const std::string& set) {
    int n = 0;
    long total_bytes = 0;
    for (const ResizeCase& c : cases(set)) {
      const cv::Mat in = cv::imread((dir_ / (c.input + ".in.png")).string(), cv::IMREAD_UNCHANGED);
      const cv::Mat want =
          cv::imread((dir_ / (c.name + ".out.png")).string(), cv::IMREAD_UNCHANGED);
      EXPECT_FALSE(in.empty() || want.empty()) << c.name;
      if (in.empty() || want.empty()) continue;
      EXPECT_EQ(in.channels(), c.mode == "L" ? 1 : 3) << c.name;
      const cv::Mat got = pil_resize_lanczos(in, cv::Size(c.width, c.height));
      EXPECT_EQ(got.type(), want.type()) << c.name;
      EXPECT_EQ(got.size(), want.size()) << c.name;
      if (got.type() != want.type() || got.size() != want.size()) continue;
      cv::Mat diff;
      cv::absdiff(got.reshape(1), want.reshape(1), diff);
      double max_diff = 0;
      cv::minMaxLoc(diff, nullptr, &max_diff);
      const int differing = cv::countNonZero(diff);
      std::printf("%-24s %4dx%-4d %s -> %4dx%-4d: max |diff| %g, %d of %zu bytes differ\n",
                  c.name.c_str(), in.cols, in.rows, c.mode.c_str(), c.width, c.height, max_diff,
                  differing, diff.total());
      EXPECT_EQ(max_diff, 0.0) << c.name << ": " << differing << " bytes differ from Pillow's";
      total_bytes += long(diff.total());
      ++n;
    }
    std::printf("%s: %d cases, %ld bytes, all compared with Pillow's\n", set.c_str(), n,
                total_bytes);
    return n;
  }

  static fs::path dir_;
  static int rc_;
};
fs::path PilResize::dir_;
int PilResize::rc_ = -1;

}  // namespace

TEST_F(PilResize, SyntheticImagesEqualPillowByteForByte) {
  // Noise, 0/255 edges (overshoot clipped at both ends), 1x1 and 3x2 inputs, up and down,
  // an unchanged size (a copy).
  EXPECT_GE(expect_all_equal("synthetic"), 15);
}

TEST_F(PilResize, RealFramesEqualPillowByteForByte) {
  RCVC_REQUIRE_DATA(kReal);
  // KITTI colour (1224x370, 1242x375) and grey (1241x376) to 640x192, 320x96, 333x101,
  // one axis only, the Monodepth2 sample (638x235) up and down, crops scaled up.
  EXPECT_GE(expect_all_equal("real"), 17);
  // The sample is a JPEG: OpenCV decodes it to the bytes Pillow decodes (libjpeg-turbo
  // both), so rcvc_infer on it sees what test_simple sees.
  const cv::Mat cv_decoded =
      cv::imread(kReal + "/monodepth2_sample/test_image.jpg", cv::IMREAD_COLOR);
  const cv::Mat pil_decoded = cv::imread((dir_ / "sample_rgb.in.png").string(), cv::IMREAD_COLOR);
  ASSERT_EQ(cv_decoded.size(), pil_decoded.size());
  cv::Mat diff;
  cv::absdiff(cv_decoded.reshape(1), pil_decoded.reshape(1), diff);
  std::printf("test_image.jpg: OpenCV's and Pillow's decodings differ in %d of %zu bytes\n",
              cv::countNonZero(diff), diff.total());
}

TEST(PilResizeApi, RoiGrayAndErrors) {
  cv::Mat big(60, 90, CV_8UC3);
  cv::randu(big, 0, 256);
  const cv::Mat roi = big(cv::Rect(7, 5, 61, 37));  // not continuous
  ASSERT_FALSE(roi.isContinuous());
  const cv::Mat a = pil_resize_lanczos(roi, cv::Size(20, 50));
  const cv::Mat b = pil_resize_lanczos(roi.clone(), cv::Size(20, 50));
  EXPECT_EQ(cv::norm(a, b, cv::NORM_INF), 0.0);
  // The channels are independent: a grey image resizes as each channel of a colour one.
  cv::Mat ch[3];
  cv::split(roi.clone(), ch);
  const cv::Mat g = pil_resize_lanczos(ch[1], cv::Size(20, 50));
  cv::Mat a_ch[3];
  cv::split(a, a_ch);
  EXPECT_EQ(cv::norm(g, a_ch[1], cv::NORM_INF), 0.0);
  EXPECT_EQ(cv::norm(pil_resize_lanczos(roi, roi.size()), roi, cv::NORM_INF), 0.0);
  EXPECT_THROW(pil_resize_lanczos(cv::Mat(), cv::Size(4, 4)), std::invalid_argument);
  EXPECT_THROW(pil_resize_lanczos(cv::Mat(4, 4, CV_32FC3), cv::Size(2, 2)), std::invalid_argument);
  EXPECT_THROW(pil_resize_lanczos(cv::Mat(4, 4, CV_8UC4), cv::Size(2, 2)), std::invalid_argument);
  EXPECT_THROW(pil_resize_lanczos(cv::Mat(4, 4, CV_8UC1), cv::Size(0, 2)), std::invalid_argument);
}

// ---------------------------------------------------------------------------
// DepthModel with Resize::kMonodepth2 against Monodepth2's test_simple

namespace {

// max over pixels of |a - b| / b, and its mean.
std::pair<double, double> rel_diff(const torch::Tensor& a, const torch::Tensor& b) {
  const torch::Tensor r = (a - b).abs() / b;
  return {r.max().item<double>(), r.mean().item<double>()};
}

class Monodepth2Preprocessing : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    configure_threads(0);
    dir_ = fresh_dir("m2_preprocess");
    ref_rc_ = run(python("test/python/monodepth2_reference.py") + " --out " + q(dir_) +
                      " --num-layers 18 --height 192 --width 640 --seed 0",
                  dir_ / "reference.log");
    if (ref_rc_ == 0) {
      import_rc_ = run(python("scripts/import_monodepth2.py") + " " + q(dir_ / "model") + " -o " +
                           q(dir_ / "model.rcvc") + " --trained-on 'random test'",
                       dir_ / "import.log");
    }
    if (ref_rc_ == 0 && fs::exists(kParityImage)) {
      simple_rc_ = run(python("test/python/pil_resize_reference.py") + " --test-simple " +
                           q(dir_ / "model") + " --image " + q(kParityImage) + " --out " +
                           q(dir_ / "test_simple.rcvc"),
                       dir_ / "test_simple.log");
    }
  }
  static void TearDownTestSuite() { fs::remove_all(dir_); }
  void SetUp() override {
    ASSERT_EQ(ref_rc_, 0) << read_bytes(dir_ / "reference.log");
    ASSERT_EQ(import_rc_, 0) << read_bytes(dir_ / "import.log");
  }
  static fs::path dir_;
  static int ref_rc_, import_rc_, simple_rc_;
};
fs::path Monodepth2Preprocessing::dir_;
int Monodepth2Preprocessing::ref_rc_ = -1;
int Monodepth2Preprocessing::import_rc_ = -1;
int Monodepth2Preprocessing::simple_rc_ = -1;

}  // namespace

TEST_F(Monodepth2Preprocessing, DepthMatchesTestSimpleWithin1e4) {
  RCVC_REQUIRE_DATA(kParityImage);
  ASSERT_EQ(simple_rc_, 0) << read_bytes(dir_ / "test_simple.log");
  const Checkpoint ref = Checkpoint::load_tensors((dir_ / "test_simple.rcvc").string());
  const cv::Mat image = cv::imread(kParityImage, cv::IMREAD_COLOR);
  ASSERT_EQ(image.size(), cv::Size(1242, 375));
  DepthModel model = DepthModel::load((dir_ / "model.rcvc").string());
  EXPECT_EQ(model.resize_mode(), Resize::kDefault);
  const torch::Tensor want = *ref.find("depth");  // [1,1,375,1242]

  // The default path: OpenCV's INTER_AREA on float.
  const DepthOutput d_default = model.infer(image, ColorOrder::kBGR, true);
  const auto [def_max, def_mean] = rel_diff(d_default.depth, want);
  const double def_input =
      (model.preprocess(image, ColorOrder::kBGR) - *ref.find("input")).abs().max().item<double>();

  model.set_resize_mode(Resize::kMonodepth2);
  // The network input is test_simple's to the bit: Pillow's bytes / 255.
  const torch::Tensor input = model.preprocess(image, ColorOrder::kBGR);
  EXPECT_EQ((input - *ref.find("input")).abs().max().item<double>(), 0.0);
  const DepthOutput d_m2 = model.infer(image, ColorOrder::kBGR, true);
  ASSERT_EQ(d_m2.depth.sizes(), want.sizes());
  const auto [m2_max, m2_mean] = rel_diff(d_m2.depth, want);
  // At the model's size too (what test_simple saves as .npy).
  const DepthOutput small = model.infer(image, ColorOrder::kBGR, false);
  const double m2_small = rel_diff(small.depth, *ref.find("depth_model_size")).first;

  std::printf(
      "depth vs Monodepth2 test_simple (random-weight R18 640x192, %s):\n"
      "  --preprocess monodepth2: max rel diff %.3g (mean %.3g), at the model size %.3g; input "
      "max |diff| 0\n"
      "  --preprocess default:    max rel diff %.3g (mean %.3g); input max |diff| %.3g\n",
      fs::path(kParityImage).filename().c_str(), m2_max, m2_mean, m2_small, def_max, def_mean,
      def_input);
  EXPECT_LE(m2_max, 1e-4);
  EXPECT_LE(m2_small, 1e-4);
  // The option matters: the default preprocessing is measurably further from test_simple.
  EXPECT_GT(def_max, 10 * m2_max);
  EXPECT_GT(def_input, 1e-3);
}

TEST_F(Monodepth2Preprocessing, ColourOrderGreyAndAlphaAndNon8BitInputs) {
  DepthModel model = DepthModel::load((dir_ / "model.rcvc").string());
  model.set_resize_mode(Resize::kMonodepth2);
  cv::Mat bgr(150, 400, CV_8UC3);
  cv::randu(bgr, 0, 256);
  cv::Mat rgb, gray, gray3, bgra;
  cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  cv::cvtColor(bgr, gray, cv::COLOR_BGR2GRAY);
  cv::cvtColor(gray, gray3, cv::COLOR_GRAY2BGR);  // PIL's convert("RGB") of "L"
  cv::cvtColor(bgr, bgra, cv::COLOR_BGR2BGRA);
  const torch::Tensor x = model.preprocess(bgr, ColorOrder::kBGR);
  EXPECT_EQ(x.sizes(), (std::vector<int64_t>{1, 3, 192, 640}));
  EXPECT_EQ((x - model.preprocess(rgb, ColorOrder::kRGB)).abs().max().item<double>(), 0.0);
  EXPECT_EQ((x - model.preprocess(bgra, ColorOrder::kBGR)).abs().max().item<double>(), 0.0);
  EXPECT_EQ((model.preprocess(gray, ColorOrder::kRGB) - model.preprocess(gray3, ColorOrder::kBGR))
                .abs()
                .max()
                .item<double>(),
            0.0);
  // Channel 0 is red: the BGR image's third channel resized.
  cv::Mat ch[3];
  cv::split(bgr, ch);
  const cv::Mat red = pil_resize_lanczos(ch[2], cv::Size(640, 192));
  EXPECT_NEAR(x[0][0][10][20].item<float>(), red.at<uint8_t>(10, 20) / 255.0f, 1e-7);
  // Float and 16-bit images: a named error (Monodepth2 resizes 8-bit images); the default
  // path takes them.
  for (const int type : {CV_32FC3, CV_16UC3, CV_32FC1}) {
    const cv::Mat f(40, 60, type, cv::Scalar::all(0.5));
    try {
      model.infer(f, ColorOrder::kBGR);
      ADD_FAILURE() << "no error for " << cv::typeToString(type);
    } catch (const std::invalid_argument& e) {
      const std::string what = e.what();
      EXPECT_NE(what.find("kMonodepth2"), std::string::npos) << what;
      EXPECT_NE(what.find("needs an 8-bit image, got " + cv::typeToString(type)), std::string::npos)
          << what;
    }
  }
  model.set_resize_mode(Resize::kDefault);
  EXPECT_NO_THROW(model.infer(cv::Mat(40, 60, CV_32FC3, cv::Scalar::all(0.5)), ColorOrder::kBGR));
  EXPECT_EQ(parse_resize("monodepth2"), Resize::kMonodepth2);
  EXPECT_EQ(parse_resize("default"), Resize::kDefault);
  EXPECT_STREQ(resize_name(Resize::kMonodepth2), "monodepth2");
  EXPECT_THROW(parse_resize("lanczos"), std::invalid_argument);
}

// The tools: rcvc_infer --preprocess monodepth2 writes test_simple's depth; a bad value is
// a usage error (exit 2) naming the option; rcvc_eval takes it and names it in its header.
TEST_F(Monodepth2Preprocessing, ToolsTakePreprocess) {
  std::string out;
  const std::string model = " --model " + q(dir_ / "model.rcvc");
  for (const std::string& cmd :
       {std::string(RCVC_INFER_BIN) + model + " --preprocess lanczos x.png",
        std::string(RCVC_EVAL_BIN) + model + " --data x --preprocess lanczos"}) {
    EXPECT_EQ(run(cmd, &out), 2) << cmd << ": " << out;
    EXPECT_NE(out.find("--preprocess"), std::string::npos) << out;
    EXPECT_NE(out.find("must be default|monodepth2, not 'lanczos'"), std::string::npos) << out;
  }
  EXPECT_EQ(
      run(std::string(RCVC_EVAL_BIN) + model + " --data x --poses --preprocess monodepth2", &out),
      2)
      << out;
  EXPECT_NE(out.find("--preprocess applies to the depth inference"), std::string::npos) << out;
  RCVC_REQUIRE_DATA(kParityImage);
  ASSERT_EQ(simple_rc_, 0) << read_bytes(dir_ / "test_simple.log");
  const fs::path img_dir = dir_ / "infer";
  ASSERT_EQ(run(std::string(RCVC_INFER_BIN) + model +
                    " --preprocess monodepth2 --npy --threads 0 --out " + q(img_dir) + " " +
                    q(kParityImage),
                &out),
            0)
      << out;
  const std::string npy = read_bytes(img_dir / "000001_depth.npy");
  ASSERT_GT(npy.size(), 10u);
  uint16_t header = 0;
  std::memcpy(&header, npy.data() + 8, 2);
  const size_t offset = 10 + header;
  ASSERT_EQ(npy.size(), offset + 375 * 1242 * sizeof(float));
  std::vector<float> values(375 * 1242);
  std::memcpy(values.data(), npy.data() + offset, values.size() * sizeof(float));
  const torch::Tensor depth = torch::from_blob(values.data(), {1, 1, 375, 1242}).clone();
  const Checkpoint ref = Checkpoint::load_tensors((dir_ / "test_simple.rcvc").string());
  const double rel = rel_diff(depth, *ref.find("depth")).first;
  std::printf("rcvc_infer --preprocess monodepth2: max rel diff to test_simple %.3g\n", rel);
  EXPECT_LE(rel, 1e-4);

  const std::string object = kReal + "/kitti_object";
  ASSERT_EQ(run(std::string(RCVC_EVAL_BIN) + model + " --data " + q(object) +
                    " --gt kitti-object --preprocess monodepth2 --json " + q(dir_ / "eval.json"),
                &out),
            0)
      << out;
  EXPECT_NE(out.find("protocol plain (gt in (1e-3, 80) m, crop garg (KITTI-size frames)), "
                     "preprocess monodepth2"),
            std::string::npos)
      << out;
  EXPECT_NE(read_bytes(dir_ / "eval.json").find("\"preprocess\": \"monodepth2\""),
            std::string::npos);
}
