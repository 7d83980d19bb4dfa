#include "rcvc_depth/ros/cloud_conversions.h"

#include <pcl/common/transforms.h>
#include <pcl/filters/voxel_grid.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl_conversions/pcl_conversions.h>

#include <boost/make_shared.hpp>
#include <stdexcept>

namespace rcvc_depth {
namespace ros_layer {

namespace {

void set_xyz(pcl::PointXYZ& p, const cv::Vec3f& v) {
  p.x = v[0];
  p.y = v[1];
  p.z = v[2];
}
void set_xyz(pcl::PointXYZRGB& p, const cv::Vec3f& v) {
  p.x = v[0];
  p.y = v[1];
  p.z = v[2];
}

template <typename PointT>
sensor_msgs::PointCloud2Ptr build(const std_msgs::Header& header, const cv::Mat& xyz,
                                  const cv::Mat& bgr, const CloudOptions& options) {
  pcl::PointCloud<PointT> cloud(xyz.cols, xyz.rows);  // organized: width x height
  cloud.is_dense = false;
  for (int i = 0; i < xyz.rows; ++i) {
    const cv::Vec3f* row = xyz.ptr<cv::Vec3f>(i);
    for (int j = 0; j < xyz.cols; ++j) {
      PointT& p = cloud.at(j, i);
      set_xyz(p, row[j]);
      if constexpr (std::is_same_v<PointT, pcl::PointXYZRGB>) {
        const cv::Vec3b c = bgr.at<cv::Vec3b>(i, j);
        p.b = c[0];
        p.g = c[1];
        p.r = c[2];
        p.a = 255;
      }
    }
  }
  if (options.transform) {  // NaN points stay NaN (PCL skips them when !is_dense)
    pcl::transformPointCloud(cloud, cloud, options.transform->matrix().cast<float>());
  }
  if (options.voxel_leaf > 0.0) {
    typename pcl::PointCloud<PointT>::Ptr in(new pcl::PointCloud<PointT>(std::move(cloud)));
    pcl::VoxelGrid<PointT> grid;
    const float leaf = static_cast<float>(options.voxel_leaf);
    grid.setLeafSize(leaf, leaf, leaf);
    grid.setInputCloud(in);
    pcl::PointCloud<PointT> down;
    grid.filter(down);  // drops NaN points: unorganized and dense now
    cloud = std::move(down);
  }
  auto msg = boost::make_shared<sensor_msgs::PointCloud2>();
  pcl::toROSMsg(cloud, *msg);
  msg->header = header;
  return msg;
}

}  // namespace

sensor_msgs::PointCloud2Ptr make_cloud(const std_msgs::Header& header, const cv::Mat& xyz,
                                       const cv::Mat& bgr, const CloudOptions& options) {
  if (xyz.type() != CV_32FC3) throw std::invalid_argument("make_cloud: xyz must be CV_32FC3");
  if (bgr.empty()) return build<pcl::PointXYZ>(header, xyz, bgr, options);
  if (bgr.type() != CV_8UC3 || bgr.size() != xyz.size())
    throw std::invalid_argument("make_cloud: bgr must be CV_8UC3 of the xyz grid's size");
  return build<pcl::PointXYZRGB>(header, xyz, bgr, options);
}

}  // namespace ros_layer
}  // namespace rcvc_depth
