// rostest: the depth nodelet's scale_mode camera_height end to end. depth_node with the
// shipped relative model (models/default.rcvc) is fed a synthetic town it never trained on
// (rcvc_synth's seed 11, drive 1: the unseen town of test_core_shipped_models), frame by
// frame, with the camera 1.65 m above the road, after three uniform grey frames (no ground). Checked against the renderer's ground truth
// and against what was sent: nothing on depth/image before the first valid ground fit and
// then every frame; the published depth in metres (median ratio to the truth, abs_rel); the
// diagnostics' fit counts add up to the frames sent, and its frames-without-scale count
// equals the frames that got no depth/image.
#include <diagnostic_msgs/DiagnosticArray.h>
#include <dynamic_reconfigure/Reconfigure.h>
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <sensor_msgs/image_encodings.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <map>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "rcvc_depth/core/synth/renderer.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "support/node_test_support.h"
#include "support/test_support.h"

namespace synth = rcvc_depth::core::synth;
namespace enc = sensor_msgs::image_encodings;

namespace {

const std::string kFrame = "cam_optical";

sensor_msgs::ImagePtr to_image(const cv::Mat& rgb, const ros::Time& stamp) {
  auto m = boost::make_shared<sensor_msgs::Image>();
  m->header.stamp = stamp;
  m->header.frame_id = kFrame;
  m->encoding = enc::RGB8;
  m->width = static_cast<uint32_t>(rgb.cols);
  m->height = static_cast<uint32_t>(rgb.rows);
  m->step = m->width * 3;
  m->data.resize(size_t(m->step) * m->height);
  for (int v = 0; v < rgb.rows; ++v) std::memcpy(&m->data[size_t(v) * m->step], rgb.ptr(v), m->step);
  return m;
}

sensor_msgs::CameraInfoPtr to_info(const rcvc_depth::core::PinholeIntrinsics& k,
                                   const ros::Time& stamp) {
  auto c = boost::make_shared<sensor_msgs::CameraInfo>();
  c->header.stamp = stamp;
  c->header.frame_id = kFrame;
  c->width = static_cast<uint32_t>(k.width);
  c->height = static_cast<uint32_t>(k.height);
  c->distortion_model = "plumb_bob";
  c->D.assign(5, 0.0);
  c->K = {k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1};
  c->R = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  c->P = {k.fx, 0, k.cx, 0, 0, k.fy, k.cy, 0, 0, 0, 1, 0};
  return c;
}

struct FrameScore {
  double median_ratio = 0;  // median of published / true depth
  double abs_rel = 0;       // mean |published - true| / true
  int pixels = 0;
};

// Pixels with a true depth in (0, 80] m (0 is sky) and a finite published depth.
FrameScore score(const sensor_msgs::Image& depth, const cv::Mat& truth) {
  FrameScore s;
  std::vector<double> ratios;
  double rel = 0;
  for (int v = 0; v < truth.rows; ++v) {
    const float* pub = reinterpret_cast<const float*>(&depth.data[size_t(v) * depth.step]);
    for (int u = 0; u < truth.cols; ++u) {
      const double t = truth.at<float>(v, u), p = pub[u];
      if (!(t > 0.0 && t <= 80.0) || !std::isfinite(p) || p <= 0.0) continue;
      ratios.push_back(p / t);
      rel += std::abs(p - t) / t;
    }
  }
  s.pixels = static_cast<int>(ratios.size());
  if (ratios.empty()) return s;
  std::nth_element(ratios.begin(), ratios.begin() + ratios.size() / 2, ratios.end());
  s.median_ratio = ratios[ratios.size() / 2];
  s.abs_rel = rel / ratios.size();
  return s;
}

}  // namespace

TEST(CameraHeightNodelet, ShippedRelativeModelPublishesMetresOnAnUnseenTown) {
  ros::NodeHandle nh;
  const std::string dir = rcvc_test::fresh_dir("rcvc_camera_height_nodelet").string();
  const std::string log = dir + "/node.log";
  const std::string model = std::string(RCVC_SOURCE_DIR) + "/models/default.rcvc";
  const pid_t pid = rcvc_test::spawn_node(
      RCVC_DEPTH_NODE_BIN,
      {"__name:=rcvc_depth", "__ns:=/h", "image:=cam/image_raw", "_model:=" + model,
       "_scale_mode:=camera_height", "_camera_height:=1.65", "_output_size:=input",
       "_num_threads:=2"},
      log);

  synth::SequenceConfig cfg;
  cfg.seed = 11 * 1000 + 1;  // rcvc_synth --seed 11, drive 1
  cfg.frames = 30;
  const synth::Sequence seq(cfg);
  synth::Renderer renderer(seq.camera());
  synth::RenderedFrame frame;

  std::map<std::string, std::string> diag;
  ros::Subscriber ds = nh.subscribe<diagnostic_msgs::DiagnosticArray>(
      "/diagnostics", 10, [&](const diagnostic_msgs::DiagnosticArrayConstPtr& m) {
        for (const auto& st : m->status)
          if (st.name.rfind("h/rcvc_depth: ", 0) == 0) {
            diag.clear();
            for (const auto& kv : st.values) diag[kv.key] = kv.value;
          }
      });
  rcvc_test::Latest<sensor_msgs::Image> depth, color;
  depth.listen(nh, "/h/depth/image");
  color.listen(nh, "/h/depth/image_color");
  ros::Publisher image = nh.advertise<sensor_msgs::Image>("/h/cam/image_raw", 2);
  ros::Publisher info = nh.advertise<sensor_msgs::CameraInfo>("/h/cam/camera_info", 2);
  ASSERT_TRUE(rcvc_test::spin_until(
      [&] { return image.getNumSubscribers() > 0 && info.getNumSubscribers() > 0; }, 90.0))
      << "the node never subscribed to the camera:\n"
      << rcvc_test::read_bytes(log);

  // First kBlank frames of a uniform grey (no ground to fit), then the town.
  const int kBlank = 3;
  std::vector<ros::Time> stamps;
  std::vector<cv::Mat> truth;
  for (int i = 0; i < kBlank + seq.size(); ++i) {
    const ros::Time t(1700000000.0 + 0.1 * i);
    if (i < kBlank) {
      frame.rgb = cv::Mat(seq.camera().height, seq.camera().width, CV_8UC3, cv::Scalar::all(128));
      frame.depth = cv::Mat();
    } else {
      seq.render(i - kBlank, &renderer, &frame);
    }
    stamps.push_back(t);
    truth.push_back(frame.depth.clone());
    info.publish(to_info(seq.camera(), t));
    image.publish(to_image(frame.rgb, t));
    // The colour view is published for every frame, metric or not: the frame was served.
    ASSERT_TRUE(rcvc_test::spin_until([&] { return color.at(t) != nullptr; }, 60.0))
        << "frame " << i << " not served:\n"
        << rcvc_test::read_bytes(log);
  }
  const int n = kBlank + seq.size();
  ASSERT_TRUE(rcvc_test::spin_until(
      [&] { return diag.count("frames in") && std::stoi(diag["frames in"]) == n; }, 10.0))
      << "diagnostics never counted " << n << " frames";
  ros::WallDuration(0.3).sleep();
  ros::spinOnce();

  // depth/image: none before the first valid fit, then every frame (a rejected fit keeps
  // the smoothed scale).
  int first = -1, published = 0;
  std::vector<double> ratios;
  double abs_rel = 0;
  for (int i = 0; i < n; ++i) {
    const auto d = depth.at(stamps[size_t(i)]);
    if (first < 0 && d) first = i;
    if (first >= 0) {
      EXPECT_NE(d, nullptr) << "frame " << i << " after the first metric frame " << first;
    }
    if (!d) continue;
    ++published;
    if (truth[size_t(i)].empty()) continue;  // a grey frame (first >= kBlank fails below)
    ASSERT_EQ(d->encoding, enc::TYPE_32FC1);
    ASSERT_EQ(int(d->width), truth[size_t(i)].cols);
    const FrameScore s = score(*d, truth[size_t(i)]);
    ASSERT_GT(s.pixels, 10000) << "frame " << i;
    ratios.push_back(s.median_ratio);
    abs_rel += s.abs_rel;
  }
  ASSERT_GE(first, 0) << "no metric depth at all:\n" << rcvc_test::read_bytes(log);
  abs_rel /= published;
  std::vector<double> sorted = ratios;
  std::sort(sorted.begin(), sorted.end());
  const double median_ratio = sorted[sorted.size() / 2];
  const int valid = std::stoi(diag["ground fits valid"]);
  const int rejected = std::stoi(diag["ground fits rejected"]);
  const int withheld =
      std::stoi(diag["frames without metric scale (not on depth/image, depth/points)"]);
  std::printf(
      "camera_height nodelet, %d grey frames + the unseen town's first 30 (%d): first metric frame %d, %d published, "
      "ground fits %d valid / %d rejected, frames without scale %d; published / true depth: "
      "median %.4f (frames %.4f..%.4f), abs_rel %.4f; scale %s\n",
      kBlank, n, first, published, valid, rejected, withheld, median_ratio, sorted.front(),
      sorted.back(), abs_rel, diag["scale"].c_str());

  EXPECT_EQ(valid + rejected, n);  // one fit per frame
  EXPECT_GE(first, kBlank);        // no metric depth from a frame without ground
  EXPECT_EQ(withheld, first);      // exactly the frames before the first valid fit
  EXPECT_EQ(published, n - first);
  EXPECT_GE(valid, 0.65 * seq.size());  // test_core_shipped_models: 28 of 40 on this town
  EXPECT_LT(std::abs(median_ratio - 1.0), 0.10);  // metres within 10 %
  EXPECT_LT(abs_rel, 0.25);
  EXPECT_EQ(diag["scale mode"], "camera_height");

  // camera_height at run time (dynamic_reconfigure): 1.65 -> 3.3 m doubles the metres of
  // the next frame at once (the smoothing window keeps fitted heights, not scales): the last
  // town frame sent again under a new stamp comes out 2x its first publication.
  dynamic_reconfigure::Reconfigure srv;
  dynamic_reconfigure::DoubleParameter p;
  p.name = "camera_height";
  p.value = 3.3;
  srv.request.config.doubles.push_back(p);
  ASSERT_TRUE(ros::service::call("/h/rcvc_depth/set_parameters", srv));
  const ros::Time again(1700000000.0 + 0.1 * n);
  info.publish(to_info(seq.camera(), again));
  image.publish(to_image(frame.rgb, again));
  ASSERT_TRUE(rcvc_test::spin_until([&] { return depth.at(again) != nullptr; }, 60.0))
      << rcvc_test::read_bytes(log);
  const auto before = depth.at(stamps.back()), after = depth.at(again);
  ASSERT_NE(before, nullptr);
  ASSERT_EQ(after->data.size(), before->data.size());
  const float* a = reinterpret_cast<const float*>(after->data.data());
  const float* b = reinterpret_cast<const float*>(before->data.data());
  std::vector<double> r;
  for (size_t k = 0; k < size_t(after->width) * after->height; ++k)
    if (std::isfinite(a[k]) && std::isfinite(b[k]) && b[k] > 0) r.push_back(a[k] / b[k]);
  ASSERT_FALSE(r.empty());
  std::sort(r.begin(), r.end());
  std::printf("camera_height 1.65 -> 3.3 m at run time: the same frame's depth x %.5f (pixels "
              "%.5f..%.5f)\n", r[r.size() / 2], r.front(), r.back());
  EXPECT_NEAR(r[r.size() / 2], 2.0, 2e-3);
  EXPECT_NEAR(r.front(), 2.0, 1e-2);
  EXPECT_NEAR(r.back(), 2.0, 1e-2);
  rcvc_test::stop_node(pid);
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "test_camera_height_nodelet");
  ros::start();
  return RUN_ALL_TESTS();
}
