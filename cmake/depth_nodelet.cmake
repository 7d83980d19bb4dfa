# The depth nodelet: core depth-image helpers, the nodelet plugin, depth_node,
# the demo recorder, the benchmark, dynamic_reconfigure, tests and install rules.
# Included from CMakeLists.txt after rcvc_depth_ros is defined.

# dynamic_reconfigure wants to run before catkin_package(); it only checks a flag, and
# everything it generates (a header in devel/include, a Python module) works after it.
set(_rcvc_catkin_package_called ${${PROJECT_NAME}_CATKIN_PACKAGE})
unset(${PROJECT_NAME}_CATKIN_PACKAGE)
generate_dynamic_reconfigure_options(cfg/Depth.cfg)
set(${PROJECT_NAME}_CATKIN_PACKAGE ${_rcvc_catkin_package_called})

# rcvc_depth_cloud: depth images -> intrinsics, clouds, colours, and the camera-height
# scale (PCL RANSAC). Core code (no ROS), a library of its own so rcvc_depth_core
# stays free of PCL.
add_library(rcvc_depth_cloud
  src/core/geometry/depth_image.cpp
  src/core/geometry/camera_height_scale.cpp
  src/core/eval/depth_evaluation.cpp
  src/core/infer/depth_pipeline.cpp
)
#catkin_lint: ignore_once external_interface_path
target_include_directories(rcvc_depth_cloud PUBLIC ${PCL_INCLUDE_DIRS})  # its headers use PCL
target_compile_definitions(rcvc_depth_cloud PUBLIC ${PCL_DEFINITIONS})
target_link_libraries(rcvc_depth_cloud PUBLIC rcvc_depth_core ${PCL_LIBRARIES})

# The nodelet plugin (nodelet_plugins.xml names lib/librcvc_depth_nodelet).
add_library(rcvc_depth_nodelet SHARED
  src/ros/cloud_conversions.cpp
  src/ros/depth_nodelet.cpp
  src/ros/depth_nodelet_frame.cpp
  src/ros/adaptation_nodelet.cpp
)
# The generated headers (Consistency.h, DepthConfig.h) are in the devel include folder.
#catkin_lint: ignore_once external_interface_path external_directory
target_include_directories(rcvc_depth_nodelet PUBLIC
  ${catkin_INCLUDE_DIRS} ${CATKIN_DEVEL_PREFIX}/${CATKIN_GLOBAL_INCLUDE_DESTINATION})
target_link_libraries(rcvc_depth_nodelet PUBLIC rcvc_depth_ros rcvc_depth_cloud rcvc_depth_core
  ${catkin_LIBRARIES})
add_dependencies(rcvc_depth_nodelet ${PROJECT_NAME}_gencfg ${PROJECT_NAME}_generate_messages_cpp
  ${catkin_EXPORTED_TARGETS})

add_executable(depth_node src/ros/depth_node.cpp)
target_include_directories(depth_node PRIVATE ${catkin_INCLUDE_DIRS})
target_link_libraries(depth_node ${catkin_LIBRARIES})

# The README's main command writes its outputs with this node.
add_executable(depth_recorder src/ros/depth_recorder.cpp)
target_link_libraries(depth_recorder rcvc_depth_nodelet)

add_executable(bench_depth_nodelet bench/bench_depth_nodelet.cpp)
target_link_libraries(bench_depth_nodelet rcvc_depth_nodelet rcvc_depth_ros)

install(TARGETS rcvc_depth_cloud rcvc_depth_nodelet depth_node depth_recorder bench_depth_nodelet
  ARCHIVE DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION}
  LIBRARY DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION}
  RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
install(FILES nodelet_plugins.xml DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})
# models/: the launch files' default $(find rcvc_depth)/models/... must exist in an install
# space too.
# "dir/": the contents, also where dir is a link (build/ws/src/rcvc_depth is links).
foreach(dir launch config rviz models)
  install(DIRECTORY ${dir}/ DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION}/${dir})
endforeach()

if(CATKIN_ENABLE_TESTING)
  # Core helpers without ROS: intrinsics, back-projection, camera-height scale
  # (synthetic ground truth and real KITTI LiDAR depth).
  rcvc_test(test_depth_image test/ros/test_depth_image.cpp LIBS rcvc_depth_cloud)
  rcvc_test(test_core_depth_pipeline test/core/test_depth_pipeline.cpp LIBS rcvc_depth_cloud)
  # Message conversions without a master.
  rcvc_test(test_depth_conversions test/ros/test_depth_conversions.cpp LIBS rcvc_depth_nodelet)
  # The workspace (roslaunch / rosrun by package name, catkin_lint), downstream builds
  # against devel and install, and the install space launched by package name (needs
  # `catkin_make install` first: scripts/run_tests.sh).
  rcvc_test(test_install test/ros/test_install.cpp TOOLS rcvc_info
    DEFS RCVC_WS_PACKAGE="${CMAKE_CURRENT_SOURCE_DIR}" RCVC_DEVEL_DIR="${CATKIN_DEVEL_PREFIX}"
    RCVC_INSTALL_DIR="${CMAKE_INSTALL_PREFIX}")
  # `make demo` (scripts/demo.sh): the files it writes read back against its summary and
  # the rendered ground truth.
  rcvc_test(test_demo test/ros/test_demo.cpp LIBS rcvc_depth_cloud
    TOOLS rcvc_synth depth_node depth_recorder rcvc_depth_nodelet)
  # The nodelet through a real roscore.
  rcvc_test(test_depth_nodelet test/ros/test_depth_nodelet.cpp LIBS rcvc_depth_nodelet
    ROSTEST test/ros/depth_nodelet.test TOOLS depth_node
    DEFS RCVC_DEPTH_NODE="$<TARGET_FILE:depth_node>")
  # scale_mode camera_height end to end: the shipped relative model on an unseen town.
  rcvc_test(test_camera_height_nodelet test/ros/test_camera_height_nodelet.cpp
    LIBS rcvc_depth_core ${catkin_LIBRARIES} ROSTEST test/ros/camera_height_nodelet.test
    TOOLS depth_node)
  # Depth + adaptation nodelets in one manager (launch/adaptation.launch): a synthetic
  # drive with fine-tuning and hand-off, and real KITTI frames with TF poses.
  # A real KITTI clip played as a bag, with TF poses and with PoseNet's, against rcvc_adapt.
  rcvc_test(test_adaptation_nodelet test/ros/test_adaptation_nodelet.cpp LIBS rcvc_depth_ros
    ROSTEST test/ros/adaptation_synthetic.test TOOLS rcvc_drive_bag rcvc_adapt rcvc_eval)
  add_dependencies(test_adaptation_nodelet rcvc_depth_nodelet ${PROJECT_NAME}_generate_messages_cpp)
  #catkin_lint: ignore_once external_directory
  target_include_directories(test_adaptation_nodelet PRIVATE
    ${CATKIN_DEVEL_PREFIX}/${CATKIN_GLOBAL_INCLUDE_DESTINATION})
  add_rostest(test/ros/adaptation_kitti.test DEPENDENCIES test_adaptation_nodelet)
  add_rostest(test/ros/adaptation_real_tf.test DEPENDENCIES test_adaptation_nodelet)
  add_rostest(test/ros/adaptation_real_posenet.test DEPENDENCIES test_adaptation_nodelet)
  # The adaptation nodelet's features by value (stride, busy windows, rate, guard, TF
  # fallback, warn, error image, train_parts, shutdown save, resume), in-process nodelets.
  rcvc_test(test_adaptation_features test/ros/test_adaptation_features.cpp
    LIBS rcvc_depth_ros ${catkin_LIBRARIES} ROSTEST test/ros/adaptation_features.test)
  add_dependencies(test_adaptation_features rcvc_depth_nodelet ${PROJECT_NAME}_generate_messages_cpp)
  #catkin_lint: ignore_once external_directory
  target_include_directories(test_adaptation_features PRIVATE
    ${CATKIN_DEVEL_PREFIX}/${CATKIN_GLOBAL_INCLUDE_DESTINATION})
endif()
