// rostest (adaptation_features.test): the README's features of rcvc_depth/AdaptationNodelet,
// by value against what the test sent (issue 20). The nodelet runs in this process
// (nodelet::Loader), one instance per case under its own namespace and parameters, on a
// tiny copy of the shipped model (128x64) and 128x64 synthetic frames:
//  - stride_frames: which frames form windows (stamps), counts in diagnostics; error_image
//    (stamp, size, values); warn_threshold / warn_windows (OK, OK, WARN by window);
//  - stride_metres with TF, frames without TF (PoseNet fallback: message, diagnostics, log);
//  - a busy window replaced by a newer one, counted as skipped; save_on_shutdown false;
//  - max_update_rate, train_parts, save_on_shutdown, resume (step and weights);
//  - the guard at 0.05 rolling back a diverging step (counted, logged, step unchanged).
#include <diagnostic_msgs/DiagnosticArray.h>
#include <geometry_msgs/TransformStamped.h>
#include <gtest/gtest.h>
#include <nodelet/loader.h>
#include <ros/ros.h>
#include <rosgraph_msgs/Log.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <std_srvs/Trigger.h>
#include <tf2_msgs/TFMessage.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <map>

#include "rcvc_depth/Consistency.h"
#include "rcvc_depth/core/nets/checkpoint.h"
#include "rcvc_depth/core/synth/renderer.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "support/node_test_support.h"
#include "support/test_support.h"

namespace fs = std::filesystem;
namespace synth = rcvc_depth::core::synth;
using rcvc_depth::core::Checkpoint;

namespace {

constexpr int kW = 128, kH = 64;
fs::path g_dir;           // this process's temporary folder
std::string g_model;      // the tiny model
nodelet::Loader* g_loader = nullptr;

// Synthetic frames at 128x64 (the model's size).
struct Frames {
  std::vector<sensor_msgs::Image> images;
  sensor_msgs::CameraInfo info;
  explicit Frames(int n) {
    synth::SequenceConfig cfg;
    cfg.frames = n;
    cfg.width = kW;
    cfg.height = kH;
    cfg.seed = 7;
    const synth::Sequence seq(cfg);
    synth::Renderer r(seq.camera());
    synth::RenderedFrame f;
    for (int i = 0; i < n; ++i) {
      seq.render(i, &r, &f);
      sensor_msgs::Image im;
      im.header.frame_id = "cam";
      im.width = kW;
      im.height = kH;
      im.encoding = "rgb8";
      im.step = kW * 3;
      im.data.assign(f.rgb.data, f.rgb.data + f.rgb.total() * 3);
      images.push_back(im);
    }
    const auto& c = seq.camera();
    info.header.frame_id = "cam";
    info.width = kW;
    info.height = kH;
    info.K = {c.fx, 0, c.cx, 0, c.fy, c.cy, 0, 0, 1};
    info.P = {c.fx, 0, c.cx, 0, 0, c.fy, c.cy, 0, 0, 0, 1, 0};
  }
};

// One nodelet instance "/<ns>/adapt" and what the test hears from it.
struct Instance {
  std::string ns, name;
  ros::NodeHandle nh;
  ros::Publisher pub_image, pub_info;
  ros::Subscriber s_cons, s_err, s_diag, s_log;
  std::vector<rcvc_depth::ConsistencyConstPtr> cons;
  std::vector<double> cons_wall;  // wall time each message arrived
  std::vector<sensor_msgs::ImageConstPtr> errors;
  std::vector<diagnostic_msgs::DiagnosticStatus> diags;  // every status of this instance
  std::vector<rosgraph_msgs::Log> logs;

  Instance(const std::string& ns_, const std::map<std::string, XmlRpc::XmlRpcValue>& params)
      : ns(ns_), name("/" + ns_ + "/adapt") {
    ros::param::set(name + "/model", g_model);
    ros::param::set(name + "/num_threads", 1);
    for (const auto& kv : params) ros::param::set(name + "/" + kv.first, kv.second);
    pub_image = nh.advertise<sensor_msgs::Image>("/" + ns + "/image", 20);
    pub_info = nh.advertise<sensor_msgs::CameraInfo>("/" + ns + "/camera_info", 20);
    s_cons = nh.subscribe<rcvc_depth::Consistency>(
        "/" + ns + "/adaptation/consistency", 100, [this](const rcvc_depth::ConsistencyConstPtr& m) {
          cons.push_back(m);
          cons_wall.push_back(ros::WallTime::now().toSec());
        });
    s_err = nh.subscribe<sensor_msgs::Image>(
        "/" + ns + "/adaptation/error_image", 100,
        [this](const sensor_msgs::ImageConstPtr& m) { errors.push_back(m); });
    const std::string diag_name = name.substr(1) + ": adaptation";
    s_diag = nh.subscribe<diagnostic_msgs::DiagnosticArray>(
        "/diagnostics", 100, [this, diag_name](const diagnostic_msgs::DiagnosticArrayConstPtr& m) {
          for (const auto& st : m->status)
            if (st.name == diag_name) diags.push_back(st);
        });
    s_log = nh.subscribe<rosgraph_msgs::Log>(
        "/rosout", 1000, [this](const rosgraph_msgs::LogConstPtr& m) { logs.push_back(*m); });
  }
  bool load() {
    if (!g_loader->load(name, "rcvc_depth/AdaptationNodelet", {}, {})) return false;
    return rcvc_test::spin_until(
        [&] {
          return pub_image.getNumSubscribers() >= 1 && pub_info.getNumSubscribers() >= 1 &&
                 s_cons.getNumPublishers() >= 1 && s_diag.getNumPublishers() >= 1;
        },
        60.0);
  }
  void unload() { g_loader->unload(name); }
  void publish(const sensor_msgs::Image& im, const sensor_msgs::CameraInfo& ci, ros::Time stamp) {
    sensor_msgs::Image i = im;
    sensor_msgs::CameraInfo c = ci;
    i.header.stamp = c.header.stamp = stamp;
    pub_info.publish(c);
    pub_image.publish(i);
  }
  bool wait_windows(size_t n, double s = 60.0) {
    return rcvc_test::spin_until([&] { return cons.size() >= n; }, s);
  }
  static std::string value(const diagnostic_msgs::DiagnosticStatus& st, const std::string& key) {
    for (const auto& kv : st.values)
      if (kv.key == key) return kv.value;
    return "<missing " + key + ">";
  }
  // Waits for a status whose `key` reads `v`; returns it (name empty when none came).
  diagnostic_msgs::DiagnosticStatus wait_diag(const std::string& key, const std::string& v,
                                              double s = 15.0) {
    const size_t from = diags.size();
    diagnostic_msgs::DiagnosticStatus found;
    rcvc_test::spin_until(
        [&] {
          for (size_t i = from; i < diags.size(); ++i)
            if (value(diags[i], key) == v) {
              found = diags[i];
              return true;
            }
          return false;
        },
        s);
    return found;
  }
  bool logged(uint8_t level, const std::string& text) const {
    for (const auto& l : logs)
      if (l.level == level && l.msg.find(text) != std::string::npos) return true;
    return false;
  }
};

XmlRpc::XmlRpcValue V(bool b) { return XmlRpc::XmlRpcValue(b); }
XmlRpc::XmlRpcValue V(int i) { return XmlRpc::XmlRpcValue(i); }
XmlRpc::XmlRpcValue V(double d) { return XmlRpc::XmlRpcValue(d); }
XmlRpc::XmlRpcValue V(const std::string& s) { return XmlRpc::XmlRpcValue(s); }

std::map<std::string, torch::Tensor> tensors(const std::string& path) {
  std::map<std::string, torch::Tensor> m;
  for (auto& t : Checkpoint::load(path).tensors) m[t.first] = t.second;
  return m;
}

// Largest |a - b| over the tensors of one component ("encoder.", "depth.", "pose.", ...).
double component_diff(const std::map<std::string, torch::Tensor>& a,
                      const std::map<std::string, torch::Tensor>& b, const std::string& prefix,
                      int* count = nullptr) {
  double m = 0;
  int n = 0;
  for (const auto& kv : a) {
    if (kv.first.rfind(prefix, 0) != 0) continue;
    auto it = b.find(kv.first);
    if (it == b.end()) return INFINITY;
    if (!kv.second.is_floating_point()) continue;
    m = std::max(m, (kv.second.to(torch::kDouble) - it->second.to(torch::kDouble))
                        .abs()
                        .max()
                        .item<double>());
    ++n;
  }
  if (count) *count = n;
  return m;
}

// odom -> cam at `stamp`, `z` metres along the optical axis, then a pause so that the TF
// arrives before the image of the same stamp.
void publish_odom_z(ros::Publisher& pub, const ros::Time& stamp, double z) {
  geometry_msgs::TransformStamped T;
  T.header.stamp = stamp;
  T.header.frame_id = "odom";
  T.child_frame_id = "cam";
  T.transform.translation.z = z;
  T.transform.rotation.w = 1.0;
  tf2_msgs::TFMessage m;
  m.transforms.push_back(T);
  pub.publish(m);
  ros::WallDuration(0.05).sleep();
}

std::vector<fs::path> checkpoints_in(const fs::path& dir) {
  std::vector<fs::path> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec))
    if (e.path().extension() == ".rcvc" && e.path().filename().string().rfind("adapt_step", 0) == 0)
      out.push_back(e.path());
  return out;
}

}  // namespace

// stride_frames 2: of frames 0..8, 0, 2, 4, 6, 8 are accepted and windows (0,2,4), (2,4,6),
// (4,6,8) formed; an error image per window with its reference stamp; warn_threshold 0
// (every total above it) with warn_windows 3: OK after windows 1 and 2, WARN after 3.
TEST(AdaptationFeatures, StrideFramesErrorImageWarnThreshold) {
  const Frames F(9);
  Instance I("fa", {{"stride_frames", V(2)},
                    {"warn_threshold", V(0.0)},
                    {"warn_windows", V(3)},
                    {"publish_error_image", V(true)}});
  ASSERT_TRUE(I.load());
  ASSERT_TRUE(rcvc_test::spin_until([&] { return I.s_err.getNumPublishers() >= 1; }, 10.0));
  ros::WallDuration(0.5).sleep();
  const ros::Time t0 = ros::Time::now();
  std::vector<ros::Time> st;
  std::vector<uint8_t> level_after;
  for (int i = 0; i < 9; ++i) {
    st.push_back(t0 + ros::Duration(0.1 * i));
    I.publish(F.images[i], F.info, st.back());
    if (i >= 4 && i % 2 == 0) {
      const size_t w = (i - 2) / 2;
      ASSERT_TRUE(I.wait_windows(w)) << "window " << w;
      const auto d = I.wait_diag("windows", std::to_string(w));
      ASSERT_FALSE(d.name.empty()) << "no diagnostics after window " << w;
      level_after.push_back(d.level);
      if (w == 3)
        EXPECT_NE(d.message.find("consistency worse than"), std::string::npos) << d.message;
    } else {
      ros::WallDuration(0.3).sleep();  // a frame that forms no window
      ros::spinOnce();
    }
  }
  const auto d = I.wait_diag("frames in", "9");
  ASSERT_FALSE(d.name.empty());
  EXPECT_EQ(Instance::value(d, "frames accepted (stride)"), "5");
  EXPECT_EQ(Instance::value(d, "windows"), "3");
  EXPECT_EQ(Instance::value(d, "windows skipped (busy)"), "0");
  ASSERT_EQ(I.cons.size(), 3u);
  for (size_t j = 0; j < 3; ++j) {
    EXPECT_EQ(I.cons[j]->previous_stamp, st[2 * j]) << j;
    EXPECT_EQ(I.cons[j]->header.stamp, st[2 * j + 2]) << j;
    EXPECT_EQ(I.cons[j]->next_stamp, st[2 * j + 4]) << j;
    EXPECT_GT(I.cons[j]->total, 0.0f);
  }
  ASSERT_EQ(level_after.size(), 3u);
  EXPECT_EQ(level_after[0], diagnostic_msgs::DiagnosticStatus::OK);
  EXPECT_EQ(level_after[1], diagnostic_msgs::DiagnosticStatus::OK);
  EXPECT_EQ(level_after[2], diagnostic_msgs::DiagnosticStatus::WARN);

  // Error images: one per window, frame t's stamp, 32FC1 at the model's size, finite >= 0.
  ASSERT_TRUE(rcvc_test::spin_until([&] { return I.errors.size() >= 3; }, 5.0));
  ASSERT_EQ(I.errors.size(), 3u);
  for (size_t j = 0; j < 3; ++j) {
    const auto& e = *I.errors[j];
    EXPECT_EQ(e.header.stamp, st[2 * j + 2]) << j;
    EXPECT_EQ(e.encoding, "32FC1");
    ASSERT_EQ(e.width, unsigned(kW));
    ASSERT_EQ(e.height, unsigned(kH));
    ASSERT_EQ(e.data.size(), size_t(kW) * kH * 4);
    const float* p = reinterpret_cast<const float*>(e.data.data());
    double sum = 0;
    long bad = 0;
    for (int k = 0; k < kW * kH; ++k) {
      bad += !std::isfinite(p[k]) || p[k] < 0;
      sum += p[k];
    }
    EXPECT_EQ(bad, 0) << j;
    const double mean = sum / (kW * kH);
    EXPECT_GT(mean, 0.0) << j;
    std::printf("window %zu: total %.4f photometric %.4f, error image mean %.4f\n", j,
                I.cons[j]->total, I.cons[j]->photometric, mean);
  }
  I.unload();

  // The same frames with warn_threshold above any total and warn_windows 1: OK.
  Instance J("fb", {{"stride_frames", V(1)},
                    {"warn_threshold", V(1000.0)},
                    {"warn_windows", V(1)},
                    {"publish_error_image", V(false)}});
  ASSERT_TRUE(J.load());
  const ros::Time t1 = ros::Time::now();
  for (int i = 0; i < 3; ++i) J.publish(F.images[i], F.info, t1 + ros::Duration(0.1 * i));
  ASSERT_TRUE(J.wait_windows(1));
  const auto dj = J.wait_diag("windows", "1");
  ASSERT_FALSE(dj.name.empty());
  EXPECT_EQ(dj.level, diagnostic_msgs::DiagnosticStatus::OK) << dj.message;
  rcvc_test::spin_until([] { return false; }, 0.5);
  EXPECT_EQ(J.errors.size(), 0u);  // publish_error_image false
  J.unload();
}

// use_tf_poses with stride_metres 0.5: TF positions (metres along z) 0, 0.2, 0.6, 0.7, 1.2,
// 1.3, 1.8, none, 2.5, 3.1, 3.2, 3.8: frames 0, 2, 4, 6, 7 (no pose: accepted), 8, 9, 11
// accepted; windows (0,2,4) tf, (2,4,6) tf, (4,6,7), (6,7,8), (7,8,9) on PoseNet (frame 7
// has no TF), (8,9,11) tf. Diagnostics: 1 frame without TF, 3 windows on PoseNet, a WARN.
TEST(AdaptationFeatures, StrideMetresAndFramesWithoutTf) {
  const Frames F(12);
  Instance I("fc", {{"use_tf_poses", V(true)},
                    {"stride_metres", V(0.5)},
                    {"pose_scale", V(0.05)},
                    {"tf_timeout", V(0.3)},
                    {"odom_frame", V(std::string("odom"))}});
  ros::Publisher pub_tf = I.nh.advertise<tf2_msgs::TFMessage>("/tf", 100);
  ASSERT_TRUE(I.load());
  ASSERT_TRUE(rcvc_test::spin_until([&] { return pub_tf.getNumSubscribers() >= 1; }, 10.0));
  ros::WallDuration(0.5).sleep();
  const double z[12] = {0, 0.2, 0.6, 0.7, 1.2, 1.3, 1.8, NAN, 2.5, 3.1, 3.2, 3.8};
  // Window after frame i (0 = none), and whether on TF.
  const int windows_after[12] = {0, 0, 0, 0, 1, 1, 2, 3, 4, 5, 5, 6};
  const ros::Time t0 = ros::Time::now();
  std::vector<ros::Time> st;
  for (int i = 0; i < 12; ++i) {
    st.push_back(t0 + ros::Duration(0.1 * i));
    if (std::isfinite(z[i])) {
      publish_odom_z(pub_tf, st.back(), z[i]);  // TF before its image
    }
    I.publish(F.images[i], F.info, st.back());
    const size_t w = windows_after[i];
    if (w > 0 && (i == 0 || windows_after[i - 1] != int(w))) {
      ASSERT_TRUE(I.wait_windows(w)) << "window " << w << " after frame " << i;
    } else {
      rcvc_test::spin_until([] { return false; }, 0.6);  // longer than tf_timeout
    }
  }
  const auto d = I.wait_diag("frames in", "12");
  ASSERT_FALSE(d.name.empty());
  ASSERT_EQ(I.cons.size(), 6u);
  const int idx[6][3] = {{0, 2, 4}, {2, 4, 6}, {4, 6, 7}, {6, 7, 8}, {7, 8, 9}, {8, 9, 11}};
  const char* source[6] = {"tf", "tf", "posenet", "posenet", "posenet", "tf"};
  for (int j = 0; j < 6; ++j) {
    EXPECT_EQ(I.cons[j]->previous_stamp, st[idx[j][0]]) << j;
    EXPECT_EQ(I.cons[j]->header.stamp, st[idx[j][1]]) << j;
    EXPECT_EQ(I.cons[j]->next_stamp, st[idx[j][2]]) << j;
    EXPECT_EQ(I.cons[j]->pose_source, source[j]) << j;
  }
  EXPECT_EQ(Instance::value(d, "frames accepted (stride)"), "8");
  EXPECT_EQ(Instance::value(d, "windows"), "6");
  EXPECT_EQ(Instance::value(d, "frames without TF"), "1");
  EXPECT_EQ(Instance::value(d, "windows on PoseNet instead of TF"), "3");
  EXPECT_NE(Instance::value(d, "last PoseNet fallback").find("no TF odom -> camera"),
            std::string::npos);
  bool warned = false;
  for (const auto& s : I.diags)
    warned |= s.level == diagnostic_msgs::DiagnosticStatus::WARN &&
              s.message.find("no TF odom -> camera") != std::string::npos;
  EXPECT_TRUE(warned) << "no WARN status while windows fell back to PoseNet";
  EXPECT_TRUE(I.logged(rosgraph_msgs::Log::WARN, "no TF odom -> camera"))
      << "the fallback was not logged";
  I.unload();
}

// stride_metres without use_tf_poses: TF decides which frames are far enough apart, PoseNet
// still warps the windows. TF z 0, 0.2, 0.6, 0.7, 1.2, 1.3, 1.8: frames 0, 2, 4, 6 accepted,
// windows (0,2,4) and (2,4,6), both on PoseNet, and no fallback counted (none was asked).
TEST(AdaptationFeatures, StrideMetresWithoutTfPoses) {
  const Frames F(7);
  Instance I("fm", {{"use_tf_poses", V(false)},
                    {"stride_metres", V(0.5)},
                    {"tf_timeout", V(0.3)},
                    {"odom_frame", V(std::string("odom"))}});
  ros::Publisher pub_tf = I.nh.advertise<tf2_msgs::TFMessage>("/tf", 100);
  ASSERT_TRUE(I.load());
  ASSERT_TRUE(rcvc_test::spin_until([&] { return pub_tf.getNumSubscribers() >= 1; }, 10.0));
  ros::WallDuration(0.5).sleep();
  const double z[7] = {0, 0.2, 0.6, 0.7, 1.2, 1.3, 1.8};
  const int windows_after[7] = {0, 0, 0, 0, 1, 1, 2};
  const ros::Time t0 = ros::Time::now();
  std::vector<ros::Time> st;
  for (int i = 0; i < 7; ++i) {
    st.push_back(t0 + ros::Duration(0.1 * i));
    publish_odom_z(pub_tf, st.back(), z[i]);  // TF before its image
    I.publish(F.images[i], F.info, st.back());
    const size_t w = windows_after[i];
    if (w > 0 && windows_after[i - 1] != int(w)) {
      ASSERT_TRUE(I.wait_windows(w)) << "window " << w << " after frame " << i;
    } else {
      rcvc_test::spin_until([] { return false; }, 0.4);
    }
  }
  const auto d = I.wait_diag("frames in", "7");
  ASSERT_FALSE(d.name.empty());
  ASSERT_EQ(I.cons.size(), 2u);
  const int idx[2][3] = {{0, 2, 4}, {2, 4, 6}};
  for (int j = 0; j < 2; ++j) {
    EXPECT_EQ(I.cons[j]->previous_stamp, st[idx[j][0]]) << j;
    EXPECT_EQ(I.cons[j]->header.stamp, st[idx[j][1]]) << j;
    EXPECT_EQ(I.cons[j]->next_stamp, st[idx[j][2]]) << j;
    EXPECT_EQ(I.cons[j]->pose_source, "posenet") << j;
  }
  EXPECT_EQ(Instance::value(d, "frames accepted (stride)"), "4");
  EXPECT_EQ(Instance::value(d, "windows"), "2");
  std::printf("stride_metres without use_tf_poses: %zu windows, accepted %s, pose source %s\n",
              I.cons.size(), Instance::value(d, "frames accepted (stride)").c_str(),
              I.cons[0]->pose_source.c_str());
  I.unload();
}

// steps_per_window and checkpoint_every by count: 3 Adam steps per kept window,
// checkpoint_every 4 kept steps. Window 0 is held out (holdout_every 1000), windows 1-3 kept
// (the guard cannot refuse at threshold 1000): steps base+3, +6, +9; since the last
// checkpoint 3, then 6 >= 4 (a checkpoint at base+6, the count restarts), then 3: exactly
// one checkpoint, named base+6.
TEST(AdaptationFeatures, StepsPerWindowAndCheckpointEveryByCount) {
  const Frames F(6);
  const fs::path dir = g_dir / "count_ckpt";
  fs::create_directories(dir);
  Instance I("fk", {{"fine_tune", V(true)},
                    {"steps_per_window", V(3)},
                    {"checkpoint_every", V(4)},
                    {"checkpoint_dir", V(dir.string())},
                    {"holdout_every", V(1000)},
                    {"guard_threshold", V(1000.0)},
                    {"max_update_rate", V(0.0)},
                    {"snapshot_every", V(0)},
                    {"save_on_shutdown", V(false)},
                    {"model_key", V(std::string("fk"))}});
  ASSERT_TRUE(I.load());
  ros::WallDuration(0.3).sleep();
  const ros::Time t0 = ros::Time::now();
  for (int i = 0; i < 6; ++i) {
    I.publish(F.images[i], F.info, t0 + ros::Duration(0.1 * i));
    if (i >= 2) {
      ASSERT_TRUE(I.wait_windows(size_t(i - 1))) << "window after frame " << i;
    } else {
      ros::WallDuration(0.1).sleep();
    }
  }
  ASSERT_EQ(I.cons.size(), 4u);
  const uint64_t base = I.cons[0]->step;
  EXPECT_TRUE(I.cons[0]->held_out);
  for (size_t j = 1; j < 4; ++j) {
    EXPECT_TRUE(I.cons[j]->updated) << j;
    EXPECT_EQ(I.cons[j]->step, base + 3 * j) << j;
  }
  const auto files = checkpoints_in(dir);
  ASSERT_EQ(files.size(), 1u);
  char prefix[32];
  std::snprintf(prefix, sizeof(prefix), "adapt_step%08llu_",
                static_cast<unsigned long long>(base + 6));
  EXPECT_EQ(files[0].filename().string().rfind(prefix, 0), 0u) << files[0];
  std::printf("steps_per_window 3, checkpoint_every 4: steps %llu -> %llu, checkpoint %s\n",
              static_cast<unsigned long long>(base),
              static_cast<unsigned long long>(I.cons.back()->step),
              files[0].filename().string().c_str());
  I.unload();
}

// Frames 50 ms apart while each training window takes far longer: windows waiting in the
// slot are replaced by newer ones. Every window formed is either published or counted
// skipped, the newest one is processed, and save_on_shutdown false writes nothing.
TEST(AdaptationFeatures, BusyWindowsReplacedAndCountedSkipped) {
  const Frames F(10);
  const fs::path dir = g_dir / "busy";
  Instance I("fd", {{"fine_tune", V(true)},
                    {"steps_per_window", V(6)},
                    {"holdout_every", V(2)},
                    {"learning_rate", V(1e-7)},
                    {"guard_threshold", V(1000.0)},
                    {"snapshot_every", V(0)},
                    {"model_key", V(std::string("fd"))},
                    {"checkpoint_dir", V(dir.string())},
                    {"save_on_shutdown", V(false)}});
  ASSERT_TRUE(I.load());
  ros::WallDuration(0.5).sleep();
  const ros::Time t0 = ros::Time::now();
  std::vector<ros::Time> st;
  for (int i = 0; i < 10; ++i) {
    st.push_back(t0 + ros::Duration(0.1 * i));
    I.publish(F.images[i], F.info, st.back());
    rcvc_test::spin_until([] { return false; }, 0.05);
  }
  // 8 windows formed: each one published or skipped.
  diagnostic_msgs::DiagnosticStatus d;
  ASSERT_TRUE(rcvc_test::spin_until(
      [&] {
        if (I.diags.empty()) return false;
        d = I.diags.back();
        const std::string w = Instance::value(d, "windows"), s = Instance::value(d, "windows skipped (busy)");
        return Instance::value(d, "frames in") == "10" && w[0] != '<' && s[0] != '<' &&
               std::stol(w) + std::stol(s) == 8 && I.cons.size() == size_t(std::stol(w));
      },
      150.0))
      << "windows " << Instance::value(d, "windows") << " skipped "
      << Instance::value(d, "windows skipped (busy)") << " messages " << I.cons.size();
  const long skipped = std::stol(Instance::value(d, "windows skipped (busy)"));
  std::printf("busy: %zu windows published, %ld skipped\n", I.cons.size(), skipped);
  EXPECT_GE(skipped, 1);
  EXPECT_EQ(Instance::value(d, "frames accepted (stride)"), "10");
  // The newest window (7, 8, 9) was processed, and no older one after a newer one.
  ASSERT_FALSE(I.cons.empty());
  EXPECT_EQ(I.cons.back()->previous_stamp, st[7]);
  EXPECT_EQ(I.cons.back()->header.stamp, st[8]);
  EXPECT_EQ(I.cons.back()->next_stamp, st[9]);
  for (size_t j = 1; j < I.cons.size(); ++j)
    EXPECT_GT(I.cons[j]->header.stamp, I.cons[j - 1]->header.stamp) << j;
  long kept = 0;
  for (const auto& c : I.cons) kept += c->updated;
  EXPECT_GE(kept, 1);  // steps that a save on shutdown would write
  EXPECT_GT(I.cons.back()->step, 0u);
  I.unload();
  rcvc_test::spin_until([] { return false; }, 1.0);
  EXPECT_EQ(checkpoints_in(dir).size(), 0u) << "save_on_shutdown false wrote a checkpoint";
}

// Fine-tuning with train_parts decoder and max_update_rate 0.25: update attempts at least
// 4 s apart (window 0 held out; the windows between attempts are refused); on unload the
// unsaved steps are written (save_on_shutdown), a checkpoint with the steps of the last
// message whose encoder, PoseNet and OffsetNet are the model's to the bit and whose decoder
// changed. resume: a new instance starts at that step with exactly those weights.
TEST(AdaptationFeatures, RateTrainPartsShutdownSaveAndResume) {
  // Frames at most every 0.15 s of wall time (a camera's pace, whatever the machine's
  // speed: as fast as the windows came, 40 frames took under 4 s on a fast machine and
  // left room for one attempt only): 80 frames span >= 12 s, three 4 s gaps.
  const Frames F(80);
  const fs::path dir = g_dir / "resume";
  Instance I("fe", {{"fine_tune", V(true)},
                    {"train_parts", V(std::string("decoder"))},
                    {"max_update_rate", V(0.25)},
                    {"holdout_every", V(20)},
                    {"learning_rate", V(1e-5)},
                    {"guard_threshold", V(1000.0)},
                    {"snapshot_every", V(0)},
                    {"model_key", V(std::string("fe"))},
                    {"checkpoint_dir", V(dir.string())}});
  ASSERT_TRUE(I.load());
  ros::WallDuration(0.5).sleep();
  const ros::Time t0 = ros::Time::now();
  std::vector<double> attempts;  // wall time of each update attempt's message
  int frames = 0;
  ros::WallTime last = ros::WallTime::now();
  for (int i = 0; i < 80; ++i) {
    const double since = (ros::WallTime::now() - last).toSec();
    if (i > 0 && since < 0.15) ros::WallDuration(0.15 - since).sleep();
    last = ros::WallTime::now();
    I.publish(F.images[i], F.info, t0 + ros::Duration(0.1 * i));
    ++frames;
    if (i < 2) {
      ros::WallDuration(0.1).sleep();
      continue;
    }
    ASSERT_TRUE(I.wait_windows(size_t(i - 1))) << "window after frame " << i;
    const auto& c = *I.cons.back();
    // When its window began processing (arrival - step_time): the step and the guard
    // after it vary under load, the evaluation before it less.
    if (c.updated || c.rolled_back) attempts.push_back(I.cons_wall.back() - c.step_time);
    if (attempts.size() >= 3) break;
  }
  long held = 0, refused = 0, kept = 0;
  for (const auto& c : I.cons) {
    held += c->held_out;
    kept += c->updated;
    refused += !c->held_out && !c->updated && !c->rolled_back;
  }
  ASSERT_GE(attempts.size(), 2u);
  double min_gap = 1e9;
  for (size_t k = 1; k < attempts.size(); ++k) min_gap = std::min(min_gap, attempts[k] - attempts[k - 1]);
  const double rate = (attempts.size() - 1) / (attempts.back() - attempts.front());
  std::printf("rate: %zu windows, %ld held out, %zu attempts (%ld kept), %ld refused; min gap %.3f s, "
              "%.3f steps/s\n",
              I.cons.size(), held, attempts.size(), kept, refused, min_gap, rate);
  // Messages arrive after the step and the guard: their gaps jitter by a window's time.
  EXPECT_GE(min_gap, 4.0 - 0.5);
  EXPECT_LE(rate, 0.25 * 1.15);
  EXPECT_GE(refused, 1);
  ASSERT_GE(kept, 1);
  // Steps count on from the model's own (its card's training steps): kept ones added.
  const uint64_t steps = I.cons.back()->step, base = I.cons.front()->step;
  EXPECT_EQ(steps - base, uint64_t(kept));
  EXPECT_EQ(Instance::value(I.wait_diag("windows", std::to_string(I.cons.size())), "fine-tuning steps"),
            std::to_string(steps));

  // save_on_shutdown: the unsaved steps on unload.
  EXPECT_EQ(checkpoints_in(dir).size(), 0u);
  I.unload();
  ASSERT_TRUE(rcvc_test::spin_until([&] { return checkpoints_in(dir).size() == 1; }, 20.0))
      << "no checkpoint on shutdown in " << dir;
  const fs::path saved = checkpoints_in(dir)[0];
  char prefix[32];
  std::snprintf(prefix, sizeof(prefix), "adapt_step%08llu_", static_cast<unsigned long long>(steps));
  EXPECT_EQ(saved.filename().string().rfind(prefix, 0), 0u) << saved;
  const auto model = tensors(g_model), shut = tensors(saved.string());
  int n_enc = 0, n_dec = 0, n_pose = 0, n_off = 0;
  const double d_enc = component_diff(model, shut, "encoder.", &n_enc);
  const double d_dec = component_diff(model, shut, "depth.", &n_dec);
  const double d_pose = component_diff(model, shut, "pose.", &n_pose);
  const double d_off = component_diff(model, shut, "offset.", &n_off);
  std::printf("train_parts decoder: max change encoder %.3g (%d), decoder %.3g (%d), pose %.3g (%d), "
              "offset %.3g (%d)\n", d_enc, n_enc, d_dec, n_dec, d_pose, n_pose, d_off, n_off);
  EXPECT_GT(n_enc, 0);
  EXPECT_GT(n_dec, 0);
  EXPECT_GT(n_pose, 0);
  EXPECT_EQ(d_enc, 0.0);
  EXPECT_GT(d_dec, 0.0);
  EXPECT_EQ(d_pose, 0.0);
  EXPECT_EQ(d_off, 0.0);

  // resume: the newest checkpoint, its step and its weights.
  Instance R("ff", {{"fine_tune", V(true)},
                    {"resume", V(true)},
                    {"holdout_every", V(2)},
                    {"snapshot_every", V(0)},
                    {"model_key", V(std::string("ff"))},
                    {"checkpoint_dir", V(dir.string())}});
  ASSERT_TRUE(R.load());
  ros::WallDuration(0.3).sleep();
  const ros::Time t1 = ros::Time::now();
  for (int i = 0; i < 3; ++i) R.publish(F.images[i], F.info, t1 + ros::Duration(0.1 * i));
  ASSERT_TRUE(R.wait_windows(1));
  EXPECT_TRUE(R.cons[0]->held_out);
  EXPECT_EQ(R.cons[0]->step, steps);
  std_srvs::Trigger srv;
  ASSERT_TRUE(ros::service::call("/ff/adapt/save_checkpoint", srv));
  ASSERT_TRUE(srv.response.success) << srv.response.message;
  const auto resumed = tensors(srv.response.message);
  ASSERT_EQ(resumed.size(), shut.size());
  double d_all = 0;
  for (const std::string p : {"encoder.", "depth.", "pose.", "offset."})
    d_all = std::max(d_all, component_diff(shut, resumed, p));
  std::printf("resume: step %llu, max weight difference to the shutdown checkpoint %.3g\n",
              static_cast<unsigned long long>(R.cons[0]->step), d_all);
  EXPECT_EQ(d_all, 0.0);
  R.unload();
}

// The guard where it can act (guard_threshold 0.05, the default) on a diverging learning
// rate: every update attempt is rolled back, logged, counted; no step is kept.
TEST(AdaptationFeatures, GuardRollsBackADivergingStep) {
  const Frames F(6);
  Instance I("fg", {{"fine_tune", V(true)},
                    {"holdout_every", V(2)},
                    {"learning_rate", V(1e-2)},
                    {"guard_threshold", V(0.05)},
                    {"snapshot_every", V(1)},
                    {"model_key", V(std::string("fg"))}});
  ASSERT_TRUE(I.load());
  ros::WallDuration(0.3).sleep();
  const ros::Time t0 = ros::Time::now();
  for (int i = 0; i < 6; ++i) {
    I.publish(F.images[i], F.info, t0 + ros::Duration(0.1 * i));
    if (i >= 2) {
      ASSERT_TRUE(I.wait_windows(size_t(i - 1)));
    } else {
      ros::WallDuration(0.1).sleep();
    }
  }
  ASSERT_EQ(I.cons.size(), 4u);
  long rolled = 0;
  for (size_t j = 0; j < 4; ++j) {
    const auto& c = *I.cons[j];
    EXPECT_EQ(c.held_out, j % 2 == 0) << j;
    EXPECT_FALSE(c.updated) << j;
    EXPECT_EQ(c.rolled_back, j % 2 == 1) << j;
    EXPECT_EQ(c.step, I.cons[0]->step) << j;  // no step kept
    EXPECT_EQ(c.weights_version, 0u) << j;
    rolled += c.rolled_back;
  }
  EXPECT_EQ(rolled, 2);
  const auto d = I.wait_diag("windows", "4");
  ASSERT_FALSE(d.name.empty());
  EXPECT_EQ(Instance::value(d, "rollbacks"), "2");
  EXPECT_EQ(Instance::value(d, "updates kept"), "0");
  EXPECT_EQ(Instance::value(d, "fine-tuning steps"), std::to_string(I.cons[0]->step));
  EXPECT_TRUE(I.logged(rosgraph_msgs::Log::WARN, "rolled back: held-out objective"));
  for (const auto& l : I.logs)
    if (l.msg.find("rolled back") != std::string::npos) std::printf("log: %s\n", l.msg.c_str());
  I.unload();
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "test_adaptation_features");
  ros::NodeHandle nh;
  g_dir = rcvc_test::fresh_dir("adaptation_features");
  // The shipped relative model's weights under a 128x64 card (convolutions only: any size).
  Checkpoint ck = Checkpoint::load(std::string(RCVC_SOURCE_DIR) + "/models/default.rcvc");
  ck.card.width = kW;
  ck.card.height = kH;
  g_model = (g_dir / "tiny.rcvc").string();
  ck.save(g_model);
  int rc;
  {
    nodelet::Loader loader(false);
    g_loader = &loader;
    rc = RUN_ALL_TESTS();
    loader.clear();
    g_loader = nullptr;
  }
  fs::remove_all(g_dir);
  return rc;
}
