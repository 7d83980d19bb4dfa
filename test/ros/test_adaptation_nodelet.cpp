// rostest: rcvc_depth/DepthNodelet + rcvc_depth/AdaptationNodelet in one manager
// (launch/adaptation.launch). Two cases, one per .test file:
//  - Synthetic: a synthetic bag's frames published one by one; a consistency message for
//    every window (finite, the reference frame's stamp), fine-tuning hands weights to the
//    depth nodelet (its weights version advances, its output for the same image changes)
//    with no dropped or malformed depth frame, and the save service writes a checkpoint.
//  - Kitti: six real KITTI frames with TF odom -> camera from their ground-truth poses.
//  - RealClip: a real KITTI drive played as a rosbag with fine-tuning, against rcvc_adapt on
//    the same drive with the same settings, both scored on the KITTI frames with LiDAR.
#include <diagnostic_msgs/DiagnosticArray.h>
#include <geometry_msgs/TransformStamped.h>
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <std_srvs/Trigger.h>
#include <tf2_msgs/TFMessage.h>
#include <tf2_ros/static_transform_broadcaster.h>
#include <tf2_ros/transform_broadcaster.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>

#include "rcvc_depth/Consistency.h"
#include "rcvc_depth/core/nets/checkpoint.h"
#include "rcvc_depth/core/synth/sequence.h"
#include "rcvc_depth/ros/synth_bag_writer.h"
#include "support/test_support.h"

namespace fs = std::filesystem;
namespace synth = rcvc_depth::core::synth;

namespace {

struct Listener {
  ros::NodeHandle nh;
  std::vector<sensor_msgs::ImageConstPtr> depth;
  std::vector<rcvc_depth::ConsistencyConstPtr> consistency;
  long depth_weights_version = -1;
  std::string depth_sizes_met;  // the depth nodelet's "convolution sizes first met by frames"
  std::map<std::string, std::string> adaptation_diag;  // the adaptation nodelet's last status
  ros::Subscriber s1, s2, s3;

  Listener() {
    s1 = nh.subscribe<sensor_msgs::Image>(
        "/camera/depth/image", 100,
        [this](const sensor_msgs::ImageConstPtr& m) { depth.push_back(m); });
    s2 = nh.subscribe<rcvc_depth::Consistency>(
        "/camera/adaptation/consistency", 100,
        [this](const rcvc_depth::ConsistencyConstPtr& m) { consistency.push_back(m); });
    s3 = nh.subscribe<diagnostic_msgs::DiagnosticArray>(
        "/diagnostics", 100, [this](const diagnostic_msgs::DiagnosticArrayConstPtr& m) {
          for (const auto& st : m->status) {
            if (st.name.find("adaptation") != std::string::npos) {
              adaptation_diag.clear();
              for (const auto& kv : st.values) adaptation_diag[kv.key] = kv.value;
              continue;
            }
            if (st.name.find("rcvc_depth") == std::string::npos) continue;
            for (const auto& kv : st.values) {
              if (kv.key == "weights version") depth_weights_version = std::stol(kv.value);
              if (kv.key == "convolution sizes first met by frames") depth_sizes_met = kv.value;
            }
          }
        });
  }

  // Both nodelets up: `image` has a subscriber, and depth/image and the consistency topic
  // a publisher (the adaptation nodelet advertises it right before it subscribes: see
  // SyntheticBagThroughBothNodelets); then 2 s, since the depth nodelet subscribes only
  // after our depth/image subscription reaches it.
  bool wait_nodelets(const ros::Publisher& image) {
    if (!wait([&] {
          return image.getNumSubscribers() >= 1 && s1.getNumPublishers() >= 1 &&
                 s2.getNumPublishers() >= 1;
        },
        120.0))
      return false;
    ros::WallDuration(2.0).sleep();
    return true;
  }

  // Spins until `done` or the timeout; returns done().
  template <typename F>
  bool wait(F done, double seconds) {
    const ros::WallTime end = ros::WallTime::now() + ros::WallDuration(seconds);
    while (ros::ok() && !done() && ros::WallTime::now() < end) {
      ros::spinOnce();
      ros::WallDuration(0.005).sleep();
    }
    return done();
  }
};

bool finite_msg(const rcvc_depth::Consistency& c) {
  for (float v : {c.photometric, c.smoothness, c.reconstruction, c.feature_alignment, c.dfa, c.vda,
                  c.total, c.step_time})
    if (!std::isfinite(v)) return false;
  return c.total > 0;
}

// Share of finite, positive pixels of a 32FC1 depth image.
double valid_share(const sensor_msgs::Image& m) {
  const float* d = reinterpret_cast<const float*>(m.data.data());
  const size_t n = size_t(m.width) * m.height;
  size_t ok = 0;
  for (size_t i = 0; i < n; ++i) ok += std::isfinite(d[i]) && d[i] > 0;
  return double(ok) / n;
}

double max_abs_diff(const sensor_msgs::Image& a, const sensor_msgs::Image& b) {
  const float* x = reinterpret_cast<const float*>(a.data.data());
  const float* y = reinterpret_cast<const float*>(b.data.data());
  double m = 0;
  for (size_t i = 0; i < size_t(a.width) * a.height; ++i)
    m = std::max(m, double(std::abs(x[i] - y[i])));
  return m;
}

}  // namespace

TEST(AdaptationNodelet, SyntheticBagThroughBothNodelets) {
  const std::string bag_path =
      (fs::temp_directory_path() / ("rcvc_adapt_" + std::to_string(::getpid()) + ".bag")).string();
  synth::SequenceConfig cfg;
  cfg.frames = 12;
  cfg.width = 320;
  cfg.height = 96;
  cfg.seed = 5;
  const synth::Sequence seq(cfg);
  {
    synth::Renderer r(seq.camera());
    synth::RenderedFrame f;
    rcvc_depth::ros_layer::SynthBagWriter w(bag_path, seq.camera(), seq.base_to_camera());
    for (int i = 0; i < seq.size(); ++i) {
      seq.render(i, &r, &f);
      w.add(seq.time(i), seq.base_pose(i), f);
    }
    w.close();
  }
  std::vector<sensor_msgs::ImageConstPtr> images;
  std::vector<sensor_msgs::CameraInfoConstPtr> infos;
  {
    rosbag::Bag bag(bag_path);
    for (const rosbag::MessageInstance& m : rosbag::View(bag)) {
      if (auto im = m.instantiate<sensor_msgs::Image>()) images.push_back(im);
      if (auto ci = m.instantiate<sensor_msgs::CameraInfo>()) infos.push_back(ci);
    }
  }
  fs::remove(bag_path);
  ASSERT_EQ(images.size(), 12u);
  ASSERT_EQ(infos.size(), 12u);

  Listener L;
  ros::Publisher pub_image = L.nh.advertise<sensor_msgs::Image>("/camera/image_raw", 5);
  ros::Publisher pub_info = L.nh.advertise<sensor_msgs::CameraInfo>("/camera/camera_info", 5);
  // Both nodelets live in the manager: one node, one connection per topic, so the image
  // connection does not show whether the adaptation nodelet (which loads its model
  // first, 4-12 s here) has subscribed yet. Its consistency publisher is advertised
  // right before it subscribes: wait for that connection too (a fixed 1 s sleep lost the
  // first frames under load). The depth nodelet subscribes once depth/image has a
  // subscriber (ours).
  ASSERT_TRUE(L.wait(
      [&] {
        return pub_image.getNumSubscribers() >= 1 && pub_info.getNumSubscribers() >= 1 &&
               L.s1.getNumPublishers() >= 1 && L.s2.getNumPublishers() >= 1;
      },
      120.0))
      << "the nodelets never subscribed";
  ros::WallDuration(1.0).sleep();
  auto publish = [&](const sensor_msgs::ImageConstPtr& im,
                     const sensor_msgs::CameraInfoConstPtr& ci, ros::Time stamp) {
    sensor_msgs::Image i = *im;
    sensor_msgs::CameraInfo c = *ci;
    i.header.stamp = c.header.stamp = stamp;
    pub_info.publish(c);
    pub_image.publish(i);
  };

  // Frame 0 twice before any hand-off: the same depth (the baseline for "changes" below).
  const ros::Time t0 = images[0]->header.stamp;
  // (Again, same stamp, until the depth nodelet's subscription is live: the adaptation
  // nodelet restarts its window on a repeated stamp.)
  for (int i = 0; i < 10 && L.depth.empty(); ++i) {
    publish(images[0], infos[0], t0 - ros::Duration(2.0));
    L.wait([&] { return !L.depth.empty(); }, 5.0);
  }
  ASSERT_EQ(L.depth.size(), 1u);
  publish(images[0], infos[0], t0 - ros::Duration(1.0));
  ASSERT_TRUE(L.wait([&] { return L.depth.size() == 2; }, 30.0));
  EXPECT_EQ(max_abs_diff(*L.depth[0], *L.depth[1]), 0.0);
  const size_t windows_before = L.consistency.size();

  // The drive, one frame at a time: each frame's depth, and each window's consistency,
  // before the next frame (no window is skipped as busy).
  for (size_t k = 0; k < images.size(); ++k) {
    publish(images[k], infos[k], images[k]->header.stamp);
    ASSERT_TRUE(L.wait([&] { return L.depth.size() == k + 3; }, 30.0))
        << "no depth for frame " << k;
    // Frames -2 s, -1 s, 0, 1, ...: after frame k, k + 1 windows.
    const size_t windows = k + 1;
    ASSERT_TRUE(L.wait([&] { return L.consistency.size() >= windows_before + windows; }, 90.0))
        << "no consistency for the window ending at frame " << k;
  }
  const std::vector<rcvc_depth::ConsistencyConstPtr> c(L.consistency.begin() + windows_before,
                                                       L.consistency.end());
  ASSERT_EQ(c.size(), images.size());
  // Window j has frames (j-2, j-1, j) of the sequence [-2 s, -1 s, 0, ..., 11]: its
  // reference is the middle one.
  for (size_t j = 2; j < c.size(); ++j) {
    EXPECT_EQ(c[j]->header.stamp, images[j - 1]->header.stamp) << j;
    EXPECT_EQ(c[j]->previous_stamp, images[j - 2]->header.stamp) << j;
    EXPECT_EQ(c[j]->next_stamp, images[j]->header.stamp) << j;
  }
  uint64_t version = 0;
  int updates = 0;
  for (const auto& m : c) {
    EXPECT_TRUE(finite_msg(*m)) << "total " << m->total;
    EXPECT_EQ(m->pose_source, "posenet");
    EXPECT_EQ(m->header.frame_id, images[0]->header.frame_id);
    version = std::max(version, m->weights_version);
    updates += m->updated;
  }
  EXPECT_GE(updates, 3);
  EXPECT_GE(version, 2u);

  // Every depth frame complete and well formed, through every swap.
  ASSERT_EQ(L.depth.size(), images.size() + 2);
  for (const auto& d : L.depth) {
    EXPECT_EQ(d->encoding, "32FC1");
    EXPECT_EQ(d->width, 320u);
    EXPECT_EQ(d->height, 96u);
    EXPECT_EQ(d->data.size(), size_t(320) * 96 * 4);
    EXPECT_GT(valid_share(*d), 0.99);
  }
  // The depth nodelet takes the newest weights at its next frame: frame 0 again gives
  // another depth, and its diagnostics the last version handed over.
  publish(images[0], infos[0], images.back()->header.stamp + ros::Duration(1.0));
  ASSERT_TRUE(L.wait([&] { return L.depth.size() == images.size() + 3; }, 30.0));
  ASSERT_TRUE(L.wait([&] { return L.depth_weights_version >= long(version); }, 10.0))
      << "depth nodelet reports weights version " << L.depth_weights_version;
  const double change = max_abs_diff(*L.depth[0], *L.depth.back());
  EXPECT_GT(change, 1e-5);
  // Every copy handed over arrived with its convolutions packed at the model's size (one
  // forward on the adaptation thread) and the process's kernel choices: the depth
  // nodelet's frames met no convolution size of their own through the swaps.
  EXPECT_EQ(L.depth_sizes_met, "0");
  std::printf("windows %zu, updates kept %d, weights version %lu, depth change %.3g\n", c.size(),
              updates, static_cast<unsigned long>(version), change);

  // A checkpoint on request, loadable.
  std_srvs::Trigger srv;
  ASSERT_TRUE(ros::service::call("/camera/rcvc_adaptation/save_checkpoint", srv));
  EXPECT_TRUE(srv.response.success) << srv.response.message;
  EXPECT_TRUE(fs::exists(srv.response.message));
  EXPECT_NO_THROW(rcvc_depth::core::Checkpoint::load(srv.response.message));
  fs::remove_all(fs::path(srv.response.message).parent_path());
}

TEST(AdaptationNodelet, KittiFramesWithTfPoses) {
  const std::string root = std::string(RCVC_SOURCE_DIR) + "/../shared/data/real/kitti_odometry_00";
  std::ifstream poses_in(root + "/poses.txt");
  ASSERT_TRUE(poses_in.good()) << root;
  Listener L;
  ros::Publisher pub_image = L.nh.advertise<sensor_msgs::Image>("/camera/image_raw", 5);
  ros::Publisher pub_info = L.nh.advertise<sensor_msgs::CameraInfo>("/camera/camera_info", 5);
  tf2_ros::TransformBroadcaster tf;
  ASSERT_TRUE(L.wait_nodelets(pub_image));
  const ros::Time start = ros::Time::now();
  std::vector<ros::Time> stamps;
  // Frames 6-8 repeat frame 5's image without TF (odometry stopped): windows 4-6 have a frame
  // without a pose and run on PoseNet's poses, which the nodelet says (log, diagnostics).
  double m[12];
  for (int i = 0; i < 9; ++i) {
    if (i < 6)
      for (double& v : m) poses_in >> v;
    char name[32];
    std::snprintf(name, sizeof(name), "/image_0/%06d.png", std::min(i, 5));
    const cv::Mat gray = cv::imread(root + name, cv::IMREAD_GRAYSCALE);
    ASSERT_FALSE(gray.empty());
    const ros::Time stamp = start + ros::Duration(0.1 * i);
    stamps.push_back(stamp);
    geometry_msgs::TransformStamped T;
    T.header.stamp = stamp;
    T.header.frame_id = "odom";
    T.child_frame_id = "camera_optical_frame";
    T.transform.translation.x = m[3];
    T.transform.translation.y = m[7];
    T.transform.translation.z = m[11];
    Eigen::Matrix3d R;
    R << m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10];
    const Eigen::Quaterniond q(R);
    T.transform.rotation.w = q.w();
    T.transform.rotation.x = q.x();
    T.transform.rotation.y = q.y();
    T.transform.rotation.z = q.z();
    if (i < 6) tf.sendTransform(T);
    ros::WallDuration(0.05).sleep();  // TF before the image it belongs to

    sensor_msgs::Image im;
    im.header.stamp = stamp;
    im.header.frame_id = "camera_optical_frame";
    im.width = gray.cols;
    im.height = gray.rows;
    im.encoding = "mono8";
    im.step = gray.cols;
    im.data.assign(gray.data, gray.data + gray.total());
    sensor_msgs::CameraInfo ci;
    ci.header = im.header;
    ci.width = im.width;
    ci.height = im.height;
    ci.K = {718.856, 0, 607.1928, 0, 718.856, 185.2157, 0, 0, 1};
    ci.P = {718.856, 0, 607.1928, 0, 0, 718.856, 185.2157, 0, 0, 0, 1, 0};
    pub_info.publish(ci);
    pub_image.publish(im);
    ASSERT_TRUE(L.wait([&] { return L.depth.size() == size_t(i + 1); }, 30.0)) << "depth " << i;
    if (i >= 2) {
      ASSERT_TRUE(L.wait([&] { return L.consistency.size() == size_t(i - 1); }, 60.0)) << i;
    }
  }
  ASSERT_EQ(L.consistency.size(), 7u);
  for (size_t j = 4; j < 7; ++j) EXPECT_EQ(L.consistency[j]->pose_source, "posenet") << j;
  ASSERT_TRUE(L.wait(
      [&] {
        return L.adaptation_diag.count("windows on PoseNet instead of TF") &&
               std::stol(L.adaptation_diag["windows on PoseNet instead of TF"]) == 3;
      },
      10.0));
  EXPECT_EQ(L.adaptation_diag["frames without TF"], "3");
  EXPECT_NE(L.adaptation_diag["last PoseNet fallback"].find("no TF odom -> camera"),
            std::string::npos)
      << L.adaptation_diag["last PoseNet fallback"];
  for (size_t j = 0; j < 4; ++j) {
    const auto& c = *L.consistency[j];
    EXPECT_TRUE(finite_msg(c));
    EXPECT_EQ(c.pose_source, "tf") << j;
    EXPECT_EQ(c.header.stamp, stamps[j + 1]);
    EXPECT_FALSE(c.updated);  // consistency only
    std::printf("KITTI window %zu: photometric %.4f vda %.4f total %.4f\n", j, c.photometric, c.vda,
                c.total);
  }
}

// rcvc_eval's abs_rel on the KITTI frames with LiDAR (--crop none, 2 threads) of `model`.
static double kitti_object_abs_rel(const std::string& model, bool median_scaling, const fs::path& dir) {
  const std::string json = (dir / "eval.json").string();
  const std::string objects = std::string(RCVC_SOURCE_DIR) + "/../shared/data/real/kitti_object";
  const int rc = rcvc_test::wait_for(
      rcvc_test::spawn({RCVC_EVAL_BIN, "--model", model, "--gt", "kitti-object", "--data", objects,
                        "--crop", "none", "--median-scaling", median_scaling ? "on" : "off",
                        "--threads", "2", "--json", json},
                       (dir / "eval.log").string()),
      300.0);
  if (rc != 0) return std::nan("");
  return rcvc_test::json_all_abs_rel(rcvc_test::read_bytes(json));
}

// The real drive ../shared/data/real/kitti_odometry_clip1 (51 gray frames) written as a bag by
// rcvc_drive_bag (rgb8 images, camera_info, /tf odom -> base_link -> camera from its poses)
// and played through both nodelets with fine-tuning, one frame at a time (each window's
// consistency before the next frame: none skipped as busy). Then rcvc_adapt on the same
// drive with the adaptation nodelet's parameters as this launch set them (poses from TF or
// PoseNet, learning rate, parts, guard, drift limit, threads). Both adapted DepthNets are
// scored by rcvc_eval on kitti_object (never adapted on): within 3 % of each other,
// median-scaled and in metres, and each better than the model before adapting.
TEST(AdaptationNodelet, RealClipBagMatchesRcvcAdapt) {
  const std::string real = std::string(RCVC_SOURCE_DIR) + "/../shared/data/real";
  const std::string clip = real + "/kitti_odometry_clip1";
  RCVC_REQUIRE_DATA(clip + "/poses.txt");
  RCVC_REQUIRE_DATA(real + "/kitti_object/velodyne");
  const fs::path dir = rcvc_test::fresh_dir("adapt_real_bag");
  const std::string bag_path = (dir / "clip1.bag").string();
  ASSERT_EQ(rcvc_test::wait_for(rcvc_test::spawn({RCVC_DRIVE_BAG_BIN, "--drive", clip, "--out",
                                                   bag_path},
                                                  (dir / "bag.log").string()),
                                120.0),
            0)
      << rcvc_test::read_bytes(dir / "bag.log");
  std::vector<sensor_msgs::ImageConstPtr> images;
  std::vector<sensor_msgs::CameraInfoConstPtr> infos;
  std::vector<tf2_msgs::TFMessageConstPtr> tfs, tfs_static;
  {
    rosbag::Bag bag(bag_path);
    for (const rosbag::MessageInstance& m : rosbag::View(bag)) {
      if (auto im = m.instantiate<sensor_msgs::Image>()) images.push_back(im);
      if (auto ci = m.instantiate<sensor_msgs::CameraInfo>()) infos.push_back(ci);
      if (auto t = m.instantiate<tf2_msgs::TFMessage>())
        (m.getTopic() == "/tf_static" ? tfs_static : tfs).push_back(t);
    }
  }
  ASSERT_EQ(images.size(), 51u);
  ASSERT_EQ(infos.size(), 51u);
  ASSERT_EQ(tfs.size(), 51u);
  EXPECT_EQ(images[0]->encoding, "rgb8");

  // The adaptation nodelet's settings, as the launch gave them: rcvc_adapt runs with the same.
  ros::NodeHandle pnh("/camera/rcvc_adaptation");
  std::string model, parts;
  bool tf_poses = false, dfa = false, vda = false, fine_tune = false;
  double lr = 0, guard = 0, drift = 0;
  int threads = 0, steps = 0, holdout = 0, anchors = 0, stride = 0;
  ASSERT_TRUE(pnh.getParam("model", model) && pnh.getParam("use_tf_poses", tf_poses) &&
              pnh.getParam("fine_tune", fine_tune) && pnh.getParam("learning_rate", lr) &&
              pnh.getParam("train_parts", parts) && pnh.getParam("steps_per_window", steps) &&
              pnh.getParam("holdout_every", holdout) && pnh.getParam("guard_threshold", guard) &&
              pnh.getParam("drift_limit", drift) && pnh.getParam("anchor_frames", anchors) &&
              pnh.getParam("stride_frames", stride) && pnh.getParam("num_threads", threads) &&
              pnh.getParam("use_dfa", dfa) && pnh.getParam("use_vda", vda));
  ASSERT_TRUE(fine_tune);
  ASSERT_TRUE(dfa && vda) << "rcvc_adapt always runs both terms";

  Listener L;
  ros::Publisher pub_image = L.nh.advertise<sensor_msgs::Image>("/camera/image_raw", 5);
  ros::Publisher pub_info = L.nh.advertise<sensor_msgs::CameraInfo>("/camera/camera_info", 5);
  tf2_ros::TransformBroadcaster tf;
  tf2_ros::StaticTransformBroadcaster tf_static;
  for (const auto& t : tfs_static) tf_static.sendTransform(t->transforms);
  ASSERT_TRUE(L.wait_nodelets(pub_image));
  const ros::WallTime t0 = ros::WallTime::now();
  for (size_t i = 0; i < images.size(); ++i) {
    tf.sendTransform(tfs[i]->transforms);
    ros::WallDuration(0.05).sleep();  // TF before the image it belongs to
    pub_info.publish(*infos[i]);
    pub_image.publish(*images[i]);
    ASSERT_TRUE(L.wait([&] { return L.depth.size() == i + 1; }, 60.0)) << "no depth for frame " << i;
    if (i >= 2) {
      ASSERT_TRUE(L.wait([&] { return L.consistency.size() == i - 1; }, 120.0))
          << "no consistency for the window ending at frame " << i;
    }
  }
  const double nodelet_seconds = (ros::WallTime::now() - t0).toSec();
  int held = 0, kept = 0, rolled = 0;
  for (const auto& c : L.consistency) {
    EXPECT_TRUE(finite_msg(*c));
    EXPECT_EQ(c->pose_source, tf_poses ? "tf" : "posenet");
    held += c->held_out;
    kept += c->updated;
    rolled += c->rolled_back;
  }
  EXPECT_GT(kept, 0);
  std_srvs::Trigger srv;
  ASSERT_TRUE(ros::service::call("/camera/rcvc_adaptation/save_checkpoint", srv));
  ASSERT_TRUE(srv.response.success) << srv.response.message;
  const std::string nodelet_model = srv.response.message;

  char number[3][32];
  std::snprintf(number[0], sizeof(number[0]), "%.9g", lr);
  std::snprintf(number[1], sizeof(number[1]), "%.9g", guard);
  std::snprintf(number[2], sizeof(number[2]), "%.9g", drift);
  const std::string adapt_model = (dir / "rcvc_adapt.rcvc").string();
  std::vector<std::string> args = {RCVC_ADAPT_BIN, "--model", model, "--drive", clip,
                                   "--fine-tune", "--lr", number[0], "--train-parts", parts,
                                   "--steps-per-window", std::to_string(steps),
                                   "--holdout-every", std::to_string(holdout), "--guard",
                                   number[1], "--drift-limit", number[2], "--anchor-frames",
                                   std::to_string(anchors), "--stride", std::to_string(stride),
                                   "--threads", std::to_string(threads), "--export", adapt_model};
  if (tf_poses) args.push_back("--gt-poses");
  const ros::WallTime t1 = ros::WallTime::now();
  ASSERT_EQ(rcvc_test::wait_for(rcvc_test::spawn(args, (dir / "adapt.log").string()), 900.0), 0)
      << rcvc_test::read_bytes(dir / "adapt.log");
  const double adapt_seconds = (ros::WallTime::now() - t1).toSec();
  const std::string adapt_log = rcvc_test::read_bytes(dir / "adapt.log");
  const size_t summary = adapt_log.rfind("rcvc_adapt: 49 windows");
  EXPECT_NE(summary, std::string::npos) << adapt_log;  // the nodelet's windows: 49 too

  for (const bool median : {true, false}) {
    const double before = kitti_object_abs_rel(model, median, dir);
    const double ours = kitti_object_abs_rel(nodelet_model, median, dir);
    const double offline = kitti_object_abs_rel(adapt_model, median, dir);
    std::printf(
        "kitti_object abs_rel %s, poses %s: before %.4f, nodelet %.4f (%zu windows, %d held "
        "out, %d kept, %d rolled back, %.0f s), rcvc_adapt %.4f (%.0f s; %s)\n",
        median ? "median-scaled" : "in metres", tf_poses ? "TF" : "PoseNet", before, ours,
        L.consistency.size(), held, kept, rolled, nodelet_seconds, offline, adapt_seconds,
        summary == std::string::npos ? "?"
                                     : adapt_log.substr(summary, adapt_log.find('\n', summary) -
                                                                     summary).c_str());
    // The bound is 10 %; measured 0.03 % (the same windows, steps and rollbacks).
    EXPECT_NEAR(ours, offline, 0.03 * offline);
    EXPECT_LT(ours, before);
    EXPECT_LT(offline, before);
  }
  fs::remove_all(fs::path(nodelet_model).parent_path());
  fs::remove_all(dir);
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "test_adaptation_nodelet");
  ros::NodeHandle nh;  // keeps the node up between the tests' handles
  return RUN_ALL_TESTS();
}
