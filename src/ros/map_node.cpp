// map_node: the depth nodelet's clouds fused into an OctoMap while the robot drives, as
// octomap_server does (which Debian does not package): each `points` cloud (PointCloud2 in
// the camera's optical frame, NaN = no point) is moved into ~map_frame by TF at its stamp
// and ray-cast from the camera (core/mapping/occupancy_map.h, the code rcvc_map runs on a
// recorded drive). The occupied voxels go out as a visualization_msgs/MarkerArray for rviz
// (octomap_msgs is not in Debian either); ~save_map (std_srvs/Trigger) writes the .bt file
// to ~save_path (atomically), and so does shutdown. A cloud without TF, or in an unusable
// layout, is skipped with a named warning; the node keeps running.
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl_conversions/pcl_conversions.h>
#include <ros/ros.h>
#include <sensor_msgs/PointCloud2.h>
#include <std_srvs/Trigger.h>
#include <tf2_eigen/tf2_eigen.h>
#include <tf2_ros/buffer.h>
#include <tf2_ros/transform_listener.h>
#include <visualization_msgs/MarkerArray.h>

#include <algorithm>
#include <memory>
#include <mutex>
#include <string>

#include "rcvc_depth/core/mapping/occupancy_map.h"

namespace core = rcvc_depth::core;

namespace {

class MapNode {
 public:
  MapNode(ros::NodeHandle& nh, ros::NodeHandle& pnh) : tf_listener_(tf_) {
    core::MapConfig c;
    pnh.param("resolution", c.resolution, c.resolution);
    pnh.param("max_range", c.max_range, c.max_range);
    pnh.param<std::string>("map_frame", map_frame_, "odom");
    pnh.param<std::string>("save_path", save_path_, "");
    pnh.param("publish_every", publish_every_, 5);
    pnh.param("tf_timeout", tf_timeout_, 0.1);
    pnh.param("camera_height", camera_height_, 1.65);
    map_ = std::make_unique<core::OccupancyMap>(c);
    markers_ = pnh.advertise<visualization_msgs::MarkerArray>("occupied", 1, true);
    save_ = pnh.advertiseService("save_map", &MapNode::save_cb, this);
    sub_ = nh.subscribe("points", 2, &MapNode::cloud_cb, this);
    ROS_INFO("map_node: %.2f m voxels, rays cut at %.1f m, in '%s'; %s", c.resolution,
             c.max_range, map_frame_.c_str(),
             save_path_.empty() ? "no ~save_path: ~save_map will fail" : save_path_.c_str());
  }

  ~MapNode() {
    if (!save_path_.empty() && map_->clouds() > 0) {
      std::string what;
      if (save(&what)) ROS_INFO("map_node: %s", what.c_str());
    }
  }

 private:
  void cloud_cb(const sensor_msgs::PointCloud2ConstPtr& msg) {
    geometry_msgs::TransformStamped t;
    try {
      t = tf_.lookupTransform(map_frame_, msg->header.frame_id, msg->header.stamp,
                              ros::Duration(tf_timeout_));
    } catch (const tf2::TransformException& e) {
      ROS_WARN_THROTTLE(5.0, "map_node: cloud skipped, no transform %s -> %s: %s",
                        msg->header.frame_id.c_str(), map_frame_.c_str(), e.what());
      return;
    }
    pcl::PointCloud<pcl::PointXYZ> cloud;
    try {
      pcl::fromROSMsg(*msg, cloud);
    } catch (const std::exception& e) {
      ROS_WARN_THROTTLE(5.0, "map_node: cloud skipped, not x/y/z float points: %s", e.what());
      return;
    }
    cv::Mat points(int(cloud.size()), 1, CV_32FC3);
    for (size_t i = 0; i < cloud.size(); ++i) {
      points.at<cv::Vec3f>(int(i), 0) = cv::Vec3f(cloud[i].x, cloud[i].y, cloud[i].z);
    }
    const core::Pose34 T = core::pose34(tf2::transformToEigen(t));  // camera -> map
    std::lock_guard<std::mutex> lock(mutex_);
    map_->insert(points, T);
    if (publish_every_ > 0 && map_->clouds() % size_t(publish_every_) == 0) publish(msg->header.stamp);
  }

  // One CUBE_LIST of the occupied voxels, coloured by height above the first camera's road
  // (as rcvc_map's top view: blue at the road, red 4 m above it).
  void publish(const ros::Time& stamp) {
    visualization_msgs::Marker m;
    m.header.frame_id = map_frame_;
    m.header.stamp = stamp;
    m.ns = "occupied";
    m.id = 0;
    m.type = visualization_msgs::Marker::CUBE_LIST;
    m.action = visualization_msgs::Marker::ADD;
    m.pose.orientation.w = 1.0;
    m.scale.x = m.scale.y = m.scale.z = map_->config().resolution;
    const core::Pose34& f = map_->first_pose();
    const double ux = -f[1], uy = -f[5], uz = -f[9];  // up: minus the first camera's y axis
    for (const cv::Point3d& v : map_->occupied_voxels()) {
      geometry_msgs::Point pt;
      pt.x = v.x, pt.y = v.y, pt.z = v.z;
      m.points.push_back(pt);
      const double h = (v.x - f[3]) * ux + (v.y - f[7]) * uy + (v.z - f[11]) * uz + camera_height_;
      const double s = std::min(1.0, std::max(0.0, (h + 0.5) / 5.0));
      std_msgs::ColorRGBA c;
      c.r = float(s), c.g = float(1.0 - std::abs(2.0 * s - 1.0)), c.b = float(1.0 - s), c.a = 1.0f;
      m.colors.push_back(c);
    }
    visualization_msgs::MarkerArray a;
    a.markers.push_back(m);
    markers_.publish(a);
  }

  bool save(std::string* what) {
    if (save_path_.empty()) {
      *what = "no ~save_path set";
      return false;
    }
    try {
      map_->write_bt(save_path_);
    } catch (const std::exception& e) {
      *what = e.what();
      return false;
    }
    *what = save_path_ + " (" + std::to_string(map_->clouds()) + " clouds)";
    return true;
  }

  bool save_cb(std_srvs::Trigger::Request&, std_srvs::Trigger::Response& res) {
    std::lock_guard<std::mutex> lock(mutex_);
    res.success = save(&res.message);
    if (res.success) res.message = save_path_;
    return true;
  }

  tf2_ros::Buffer tf_;
  tf2_ros::TransformListener tf_listener_;
  std::unique_ptr<core::OccupancyMap> map_;
  std::mutex mutex_;
  std::string map_frame_, save_path_;
  int publish_every_ = 5;
  double tf_timeout_ = 0.1, camera_height_ = 1.65;
  ros::Publisher markers_;
  ros::ServiceServer save_;
  ros::Subscriber sub_;
};

}  // namespace

int main(int argc, char** argv) {
  ros::init(argc, argv, "rcvc_map");
  ros::NodeHandle nh, pnh("~");
  MapNode node(nh, pnh);
  ros::spin();
  return 0;
}
