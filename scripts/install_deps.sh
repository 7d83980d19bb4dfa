#!/usr/bin/env bash
# Installs every Debian package rcvc_depth needs to build, test and run.
# Idempotent: packages already present are skipped, so a second run is quick.
# RCVC_WITH_RVIZ=1 also installs rviz (for the launch files' rviz:=true).
set -euo pipefail

PACKAGES=(
  # toolchain
  build-essential cmake pkg-config git
  # catkin and the ROS 1 core (roscpp, messages, rosbag, rostest, roslaunch, roscore)
  catkin python3-catkin-pkg python3-empy ros-core ros-core-dev
  python3-roslaunch python3-rosmaster python3-rostest python3-rosbag
  python3-rostopic python3-rosnode python3-rosparam rosout
  # everyday tools: rosrun/roscd (rosbash); rosservice call .../save_checkpoint and
  # rostopic echo /diagnostics need the Python service and message modules
  rosbash python3-rosservice python3-std-srvs python3-diagnostic-msgs
  # roslib: depth_node's default ~model (ros::package::getPath)
  libroslib-dev
  # Python message modules of bench/soak_monitor.py
  python3-sensor-msgs python3-rosgraph-msgs python3-std-msgs
  # nodelets, plugins, image transport, conversions
  libnodelet-dev libnodeletlib-dev libnodeletlib-tools pluginlib-dev libclass-loader-dev libbondcpp-dev
  libimage-transport-dev libcamera-info-manager-dev
  libpcl-conversions-dev libpcl-dev ros-pcl-msgs libpcl-msgs-dev
  libtf2-dev libtf2-ros-dev libtf2-eigen-dev libtf2-sensor-msgs-dev
  libtf2-geometry-msgs-dev libtf2-msgs-dev ros-tf2-msgs
  libdiagnostic-updater-dev libdynamic-reconfigure-config-init-mutex-dev
  python3-dynamic-reconfigure libdepth-image-proc-dev
  # the package's own message (msg/Consistency.msg) and the save service (std_srvs)
  ros-message-generation ros-message-runtime python3-genmsg python3-gencpp python3-genpy
  ros-std-srvs libstd-srvs-dev
  # core library: LibTorch, OpenCV, Eigen
  libtorch-dev libopencv-dev libeigen3-dev
  # mapping: rcvc_map fuses the clouds into an OctoMap (the library behind octomap_server)
  liboctomap-dev
  # map_node's MarkerArray of the occupied voxels (rviz)
  libvisualization-msgs-dev
  # oneDNN's headers (the library LibTorch uses): the Winograd inference convolutions
  libdnnl-dev
  # distributed training (c10d ProcessGroupGloo needs the gloo headers)
  libgloo-dev
  # tests: catkin_lint (test_install), gtest/gmock, the Python reference side (torch, torchvision, numpy)
  catkin-lint googletest libgtest-dev libgmock-dev python3-torch python3-torchvision python3-numpy
)
if [ "${RCVC_WITH_RVIZ:-0}" = 1 ]; then PACKAGES+=(rviz); fi

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "install_deps: all ${#PACKAGES[@]} packages present"
  exit 0
fi

echo "install_deps: installing ${#missing[@]} missing packages: ${missing[*]}"
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
