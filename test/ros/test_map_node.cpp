// rostest (map_node.test): map_node fuses PointCloud2 clouds into an OctoMap in the TF
// frame it is given. A wall 10.1 m ahead of a camera that TF puts 3 m along odom's x:
// the MarkerArray's cubes are the wall's voxels (200..231 of them, at z 10.1, x 1..5 in
// odom); a cloud in a frame TF does not know is skipped and the node keeps serving;
// ~save_map writes a .bt file that OctoMap reads back with the same occupied voxels.
#include <geometry_msgs/TransformStamped.h>
#include <gtest/gtest.h>
#include <octomap/OcTree.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl_conversions/pcl_conversions.h>
#include <ros/ros.h>
#include <sensor_msgs/PointCloud2.h>
#include <std_srvs/Trigger.h>
#include <tf2_ros/static_transform_broadcaster.h>
#include <visualization_msgs/MarkerArray.h>

#include <cmath>
#include <filesystem>

namespace {

sensor_msgs::PointCloud2 wall(const std::string& frame) {
  pcl::PointCloud<pcl::PointXYZ> c(81, 41);
  for (int r = 0; r < 41; ++r)
    for (int k = 0; k < 81; ++k) c(k, r) = pcl::PointXYZ(-2.0f + 0.05f * k, -1.0f + 0.05f * r, 10.1f);
  c(0, 0).x = std::nanf("");  // an organised cloud's missing point
  sensor_msgs::PointCloud2 m;
  pcl::toROSMsg(c, m);
  m.header.frame_id = frame;
  m.header.stamp = ros::Time::now();
  return m;
}

}  // namespace

TEST(MapNode, FusesCloudsInTheTfFramePublishesTheVoxelsAndSavesTheMap) {
  ros::NodeHandle nh;
  tf2_ros::StaticTransformBroadcaster tf;
  geometry_msgs::TransformStamped t;
  t.header.stamp = ros::Time::now();
  t.header.frame_id = "odom";
  t.child_frame_id = "cam_optical";
  t.transform.translation.x = 3.0;
  t.transform.rotation.w = 1.0;
  tf.sendTransform(t);

  visualization_msgs::MarkerArray last;
  int received = 0;
  ros::Subscriber sub = nh.subscribe<visualization_msgs::MarkerArray>(
      "/rcvc_map/occupied", 5, [&](const visualization_msgs::MarkerArrayConstPtr& m) {
        last = *m;
        ++received;
      });
  ros::Publisher pub = nh.advertise<sensor_msgs::PointCloud2>("/camera/depth/points", 5);
  for (int i = 0; i < 100 && (pub.getNumSubscribers() == 0 || sub.getNumPublishers() == 0); ++i)
    ros::Duration(0.1).sleep();
  ASSERT_GT(pub.getNumSubscribers(), 0u);

  // Clouds until the node has published a map (TF may take a moment to reach it).
  for (int i = 0; i < 50 && received == 0; ++i) {
    pub.publish(wall("cam_optical"));
    for (int k = 0; k < 5; ++k) {
      ros::spinOnce();
      ros::Duration(0.02).sleep();
    }
  }
  ASSERT_GT(received, 0);
  ASSERT_EQ(last.markers.size(), 1u);
  const visualization_msgs::Marker& m = last.markers[0];
  EXPECT_EQ(m.header.frame_id, "odom");
  EXPECT_EQ(m.type, visualization_msgs::Marker::CUBE_LIST);
  EXPECT_NEAR(m.scale.x, 0.2, 1e-9);
  EXPECT_GE(m.points.size(), 200u);
  EXPECT_LE(m.points.size(), 231u);
  EXPECT_EQ(m.colors.size(), m.points.size());
  for (const auto& p : m.points) {
    EXPECT_NEAR(p.z, 10.1, 0.1 + 1e-6);
    EXPECT_GE(p.x, 0.9);  // the wall's x -2..2 in the camera, 3 m along odom's x
    EXPECT_LE(p.x, 5.1 + 1e-6);
  }

  // A cloud TF cannot place: skipped, the node keeps running and serving.
  pub.publish(wall("nowhere"));
  ros::Duration(0.5).sleep();
  std_srvs::Trigger srv;
  ASSERT_TRUE(ros::service::waitForService("/rcvc_map/save_map", ros::Duration(10)));
  ASSERT_TRUE(ros::service::call("/rcvc_map/save_map", srv));
  ASSERT_TRUE(srv.response.success) << srv.response.message;
  const std::string path = srv.response.message;
  ASSERT_TRUE(std::filesystem::exists(path)) << path;
  EXPECT_FALSE(std::filesystem::exists(path + ".tmp"));
  octomap::OcTree back(0.1);
  ASSERT_TRUE(back.readBinary(path));
  size_t occupied = 0;
  for (auto it = back.begin_leafs(); it != back.end_leafs(); ++it)
    if (back.isNodeOccupied(*it)) occupied += size_t(std::lround(std::pow(it.getSize() / 0.2, 3)));
  EXPECT_EQ(occupied, m.points.size());
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "test_map_node");
  ros::NodeHandle nh;
  return RUN_ALL_TESTS();
}
