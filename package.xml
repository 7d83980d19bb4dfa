<?xml version="1.0"?>
<package format="3">
  <name>rcvc_depth</name>
  <version>0.1.0</version>
  <description>
    Monocular depth for ROS 1 with a self-supervised depth network (LibTorch):
    depth images and point clouds from one camera, and the Depth Feature
    Alignment and Voxel Density Alignment cross-view consistency losses for
    online checking and fine-tuning.
  </description>
  <maintainer email="rcvc-depth@example.org">rcvc_depth maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>catkin</buildtool_depend>


  <!-- core library: LibTorch, OpenCV, Eigen (no ROS) -->
  <depend>libtorch-dev</depend>
  <depend>libopencv-dev</depend>
  <depend>eigen</depend>
  <depend>octomap</depend>  <!-- Debian: liboctomap-dev (scripts/install_deps.sh) -->

  <!-- ROS layer -->
  <depend>roscpp</depend>
  <depend>rosbag</depend>
  <depend>sensor_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>tf2_msgs</depend>
  <depend>std_msgs</depend>
  <depend>visualization_msgs</depend>
  <depend>nodelet</depend>
  <depend>pluginlib</depend>
  <depend>image_transport</depend>
  <depend>tf2</depend>
  <depend>tf2_ros</depend>
  <depend>tf2_eigen</depend>
  <depend>tf2_sensor_msgs</depend>
  <depend>pcl_conversions</depend>
  <depend>libpcl-all-dev</depend>
  <depend>diagnostic_updater</depend>
  <depend>dynamic_reconfigure</depend>
  <depend>std_srvs</depend>
  <depend>roslib</depend>
  <build_depend>message_generation</build_depend>
  <build_export_depend>message_runtime</build_export_depend>
  <exec_depend>message_runtime</exec_depend>

  <!-- tests and the Monodepth2 checkpoint importer -->
  <test_depend>rosunit</test_depend>
  <test_depend>rostest</test_depend>
  <test_depend>gtest</test_depend>
  <exec_depend>rviz</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-torchvision</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <export>
    <nodelet plugin="${prefix}/nodelet_plugins.xml"/>
  </export>
</package>
