// depth_recorder: writes what the depth nodelet publishes during a bag replay, for the
// README's main command: depth PNGs (KITTI format, uint16 m x 256), one PCD of a cloud
// and summary.txt (frames in / out, end-to-end latency, depth and cloud error against
// the synthetic ground truth). Exits after ~idle_timeout s without new depth.
#include <diagnostic_msgs/DiagnosticArray.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl_conversions/pcl_conversions.h>
#include <ros/ros.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <sensor_msgs/PointCloud2.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <vector>

#include "rcvc_depth/core/kitti/files.h"
#include "rcvc_depth/ros/image_conversions.h"

namespace fs = std::filesystem;

namespace {

struct DepthErrors {  // over pixels with ground truth, Eigen et al.'s metrics
  double abs_rel = 0, rmse = 0, delta1 = 0, abs_rel_median_scaled = 0;
  long pixels = 0;
};

double median(std::vector<double> v) {
  if (v.empty()) return std::nan("");
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

class Recorder {
 public:
  Recorder(ros::NodeHandle& nh, ros::NodeHandle& pnh) {
    pnh.param<std::string>("out_dir", out_dir_, "depth_demo");
    pnh.param<std::string>("groundtruth_dir", gt_dir_, "");
    pnh.param("pcd_frame", pcd_frame_, 10);
    pnh.param("idle_timeout", idle_timeout_, 10.0);
    pnh.param<std::string>("model_note", model_note_, "");
    fs::create_directories(fs::path(out_dir_) / "depth");
    sub_raw_ = nh.subscribe("image", 100, &Recorder::raw_cb, this);
    sub_depth_ = nh.subscribe("depth/image", 100, &Recorder::depth_cb, this);
    sub_points_ = nh.subscribe("depth/points", 20, &Recorder::points_cb, this);
    sub_info_ = nh.subscribe("depth/camera_info", 10, &Recorder::info_cb, this);
    sub_diag_ = nh.subscribe("/diagnostics", 10, &Recorder::diag_cb, this);
    start_ = ros::WallTime::now();
  }

  bool idle() const {
    const double since = (ros::WallTime::now() - last_).toSec();
    return last_.isZero() ? (ros::WallTime::now() - start_).toSec() > 120.0 : since > idle_timeout_;
  }

  void finish() {
    std::vector<double> lat;
    for (const auto& [stamp, ms] : latency_ms_) lat.push_back(ms);
    std::sort(lat.begin(), lat.end());
    auto mean = [](const std::vector<double>& v) {
      double s = 0;
      for (double x : v) s += x;
      return v.empty() ? std::nan("") : s / v.size();
    };
    std::ostringstream s;
    char line[256];
    s << "rcvc_depth demo: bag replay through rcvc_depth/DepthNodelet\n";
    if (!model_note_.empty()) s << "model: " << model_note_ << "\n";
    s << "frames in (camera images seen):  " << index_of_.size() << "\n";
    s << "frames out (depth images):       " << depth_frames_ << "\n";
    s << "point clouds:                    " << clouds_ << "\n";
    std::snprintf(line, sizeof line,
                  "end-to-end latency (image published -> depth received, wall): mean %.1f ms, "
                  "median %.1f ms, max %.1f ms\n",
                  mean(lat), lat.empty() ? NAN : lat[lat.size() / 2],
                  lat.empty() ? NAN : lat.back());
    s << line;
    if (errors_.pixels > 0) {
      const double n = static_cast<double>(error_frames_);
      std::snprintf(line, sizeof line,
                    "depth vs ground truth (%ld frames, %ld pixels): abs_rel %.3f, rmse %.2f m, "
                    "delta<1.25 %.3f; median-scaled abs_rel %.3f\n",
                    error_frames_, errors_.pixels, errors_.abs_rel / n, errors_.rmse / n,
                    errors_.delta1 / n, errors_.abs_rel_median_scaled / n);
      s << line;
    } else {
      s << "depth vs ground truth: no ground truth given\n";
    }
    if (!std::isnan(cloud_error_)) {
      std::snprintf(line, sizeof line,
                    "cloud of frame %d vs ground-truth points: median |p - p_gt| / |p_gt| = %.3f "
                    "(%ld points), median reprojection error %.4f px\n",
                    pcd_saved_frame_, cloud_error_, cloud_points_, cloud_reproj_px_);
      s << line;
    }
    if (!diag_.empty()) {
      s << "depth nodelet diagnostics (its last 1 Hz status):\n";
      for (const auto& [k, v] : diag_)
        if (k != "input rate (Hz)" && k != "output rate (Hz)") s << "  " << k << ": " << v << "\n";
    }
    s << "outputs: " << out_dir_ << "/depth/*.png (uint16 m x 256), " << pcd_path_ << "\n";
    const std::string text = s.str();
    std::ofstream(fs::path(out_dir_) / "summary.txt") << text;
    std::fputs(text.c_str(), stdout);
    std::fflush(stdout);
  }

 private:
  void raw_cb(const sensor_msgs::ImageConstPtr& m) {
    const int i = static_cast<int>(index_of_.size());
    index_of_[m->header.stamp] = i;
    sent_[m->header.stamp] = ros::WallTime::now();
  }

  cv::Mat groundtruth(int index) const {
    if (gt_dir_.empty() || index < 0) return cv::Mat();
    char name[32];
    std::snprintf(name, sizeof name, "%010d.png", index);
    const cv::Mat png = cv::imread((fs::path(gt_dir_) / name).string(), cv::IMREAD_UNCHANGED);
    return png.empty() ? cv::Mat() : rcvc_depth::core::kitti::kitti_png_to_depth(png);
  }

  int index(const ros::Time& stamp) const {
    auto it = index_of_.find(stamp);
    return it == index_of_.end() ? -1 : it->second;
  }

  void depth_cb(const sensor_msgs::ImageConstPtr& m) {
    last_ = ros::WallTime::now();
    auto sent = sent_.find(m->header.stamp);
    if (sent != sent_.end()) latency_ms_[m->header.stamp] = (last_ - sent->second).toSec() * 1e3;
    if (m->encoding != "32FC1") return;
    cv::Mat depth(m->height, m->width, CV_32FC1, const_cast<uint8_t*>(m->data.data()), m->step);
    depth = depth.clone();
    ++depth_frames_;
    const int i = index(m->header.stamp);
    char name[32];
    std::snprintf(name, sizeof name, "%010d.png", std::max(i, 0));
    cv::Mat finite = depth.clone();
    finite.setTo(0.0f, finite != finite);  // NaN -> 0 = no value
    rcvc_depth::core::kitti::write_png_atomic((fs::path(out_dir_) / "depth" / name).string(),
                                              rcvc_depth::core::kitti::depth_to_kitti_png(finite));
    cv::Mat gt = groundtruth(i);
    if (gt.empty()) return;
    if (gt.size() != depth.size()) cv::resize(gt, gt, depth.size(), 0, 0, cv::INTER_NEAREST);
    std::vector<double> pred, truth;
    for (int v = 0; v < depth.rows; ++v)
      for (int u = 0; u < depth.cols; ++u) {
        const float g = gt.at<float>(v, u), p = depth.at<float>(v, u);
        if (g > 1e-3f && g < 80.0f && std::isfinite(p) && p > 0.0f) {
          pred.push_back(p);
          truth.push_back(g);
        }
      }
    if (pred.empty()) return;
    const double s = median(truth) / median(pred);
    double abs_rel = 0, sq = 0, d1 = 0, abs_rel_s = 0;
    for (size_t k = 0; k < pred.size(); ++k) {
      const double p = pred[k], g = truth[k];
      abs_rel += std::abs(p - g) / g;
      sq += (p - g) * (p - g);
      d1 += std::max(p / g, g / p) < 1.25 ? 1.0 : 0.0;
      abs_rel_s += std::abs(p * s - g) / g;
    }
    const double n = static_cast<double>(pred.size());
    errors_.abs_rel += abs_rel / n;
    errors_.rmse += std::sqrt(sq / n);
    errors_.delta1 += d1 / n;
    errors_.abs_rel_median_scaled += abs_rel_s / n;
    errors_.pixels += static_cast<long>(pred.size());
    ++error_frames_;
  }

  // One cloud (frame pcd_frame, or the first after it) goes to a PCD and is compared
  // point by point with the ground-truth geometry of the same pixels.
  void points_cb(const sensor_msgs::PointCloud2ConstPtr& m) {
    last_ = ros::WallTime::now();
    ++clouds_;
    const int i = index(m->header.stamp);
    if (!pcd_path_.empty() || i < pcd_frame_) return;
    pcl::PointCloud<pcl::PointXYZRGB> cloud;
    pcl::fromROSMsg(*m, cloud);
    char name[40];
    std::snprintf(name, sizeof name, "cloud_%010d.pcd", i);
    pcd_path_ = (fs::path(out_dir_) / name).string();
    pcl::io::savePCDFileBinary(pcd_path_, cloud);
    pcd_saved_frame_ = i;
    const cv::Mat gt = groundtruth(i);
    if (gt.empty() || !info_ || cloud.height <= 1) return;
    // Grid (row r, col c) of a decimated organized cloud comes from pixel (c*d, r*d).
    const rcvc_depth::core::PinholeIntrinsics K = rcvc_depth::ros_layer::intrinsics_from(*info_);
    const int d = std::max(1, static_cast<int>(std::lround(double(K.width) / cloud.width)));
    const double sx = double(gt.cols) / K.width, sy = double(gt.rows) / K.height;
    std::vector<double> rel, reproj;
    for (uint32_t r = 0; r < cloud.height; ++r)
      for (uint32_t c = 0; c < cloud.width; ++c) {
        const auto& p = cloud.at(c, r);
        if (!std::isfinite(p.z)) continue;
        const int u = c * d, v = r * d;
        reproj.push_back(std::hypot(K.fx * p.x / p.z + K.cx - u, K.fy * p.y / p.z + K.cy - v));
        const float g =
            gt.at<float>(std::min(gt.rows - 1, int(v * sy)), std::min(gt.cols - 1, int(u * sx)));
        if (!(g > 1e-3f && g < 80.0f)) continue;
        const double gx = (u - K.cx) / K.fx * g, gy = (v - K.cy) / K.fy * g;
        rel.push_back(
            std::sqrt((p.x - gx) * (p.x - gx) + (p.y - gy) * (p.y - gy) + (p.z - g) * (p.z - g)) /
            std::sqrt(gx * gx + gy * gy + double(g) * g));
      }
    cloud_points_ = static_cast<long>(rel.size());
    cloud_error_ = median(rel);
    cloud_reproj_px_ = median(reproj);
  }

  void info_cb(const sensor_msgs::CameraInfoConstPtr& m) { info_ = m; }

  // The depth nodelet's own view: its last diagnostics status.
  void diag_cb(const diagnostic_msgs::DiagnosticArrayConstPtr& m) {
    for (const auto& st : m->status)
      if (st.name.find("rcvc_depth: depth") != std::string::npos) {
        diag_.clear();
        for (const auto& kv : st.values) diag_.emplace_back(kv.key, kv.value);
      }
  }

  std::string out_dir_, gt_dir_, pcd_path_, model_note_;
  int pcd_frame_ = 10, pcd_saved_frame_ = -1;
  double idle_timeout_ = 10.0;
  ros::Subscriber sub_raw_, sub_depth_, sub_points_, sub_info_, sub_diag_;
  std::vector<std::pair<std::string, std::string>> diag_;
  std::map<ros::Time, int> index_of_;
  std::map<ros::Time, ros::WallTime> sent_;
  std::map<ros::Time, double> latency_ms_;
  sensor_msgs::CameraInfoConstPtr info_;
  long depth_frames_ = 0, clouds_ = 0, error_frames_ = 0, cloud_points_ = 0;
  DepthErrors errors_;
  double cloud_error_ = std::nan(""), cloud_reproj_px_ = std::nan("");
  ros::WallTime start_, last_;
};

}  // namespace

int main(int argc, char** argv) {
  ros::init(argc, argv, "depth_recorder");
  ros::NodeHandle nh, pnh("~");
  Recorder rec(nh, pnh);
  ros::WallRate r(50);  // wall clock: the bag's /clock stops when playback ends
  while (ros::ok() && !rec.idle()) {
    ros::spinOnce();
    r.sleep();
  }
  rec.finish();
  return 0;
}
