# Mapping: the clouds fused into an OctoMap (Debian's liboctomap-dev, the library behind
# octomap_server), rcvc_map, its test and benchmark. Included from CMakeLists.txt after the
# depth nodelet (rcvc_depth_cloud: the depth pipeline the maps are made with).
find_package(octomap REQUIRED)

# rcvc_depth_map: OccupancyMap (ray casting, comparison, top view) and map_drive. Core code
# (no ROS); OctoMap stays out of its headers, so users of the other libraries need none.
add_library(rcvc_depth_map
  src/core/mapping/occupancy_map.cpp
  src/core/mapping/drive_map.cpp
)
#catkin_lint: ignore_once external_interface_path
target_include_directories(rcvc_depth_map PRIVATE ${OCTOMAP_INCLUDE_DIRS})
target_link_libraries(rcvc_depth_map PUBLIC rcvc_depth_cloud PRIVATE ${OCTOMAP_LIBRARIES})

add_executable(rcvc_map src/tools/rcvc_map.cpp)
# map_node: depth/points fused live by TF, the voxels as a MarkerArray for rviz.
add_executable(map_node src/ros/map_node.cpp)
#catkin_lint: ignore_once external_interface_path
target_include_directories(map_node PRIVATE ${catkin_INCLUDE_DIRS} ${PCL_INCLUDE_DIRS})
target_link_libraries(map_node rcvc_depth_map ${catkin_LIBRARIES} ${PCL_LIBRARIES})
add_dependencies(map_node ${catkin_EXPORTED_TARGETS})
target_link_libraries(rcvc_map rcvc_depth_map rcvc_depth_cli)
#catkin_lint: ignore uninstalled_target
add_executable(bench_map bench/bench_map.cpp)
target_link_libraries(bench_map rcvc_depth_map rcvc_depth_cli)

install(TARGETS rcvc_depth_map rcvc_map map_node
  ARCHIVE DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION}
  LIBRARY DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION}
  RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})

if(CATKIN_ENABLE_TESTING)
  rcvc_test(test_core_mapping test/core/test_mapping.cpp
    LIBS rcvc_depth_map ${OCTOMAP_LIBRARIES} TOOLS rcvc_map rcvc_synth)
  target_include_directories(test_core_mapping PRIVATE ${OCTOMAP_INCLUDE_DIRS})
  rcvc_test(test_map_node test/ros/test_map_node.cpp ROSTEST test/ros/map_node.test
    LIBS ${catkin_LIBRARIES} ${PCL_LIBRARIES} ${OCTOMAP_LIBRARIES})
  target_include_directories(test_map_node PRIVATE ${catkin_INCLUDE_DIRS} ${PCL_INCLUDE_DIRS}
    ${OCTOMAP_INCLUDE_DIRS})
  add_dependencies(test_map_node map_node)
  rcvc_test(test_map_real_bag test/ros/test_map_real_bag.cpp ROSTEST test/ros/map_real_bag.test
    LIBS ${catkin_LIBRARIES} ${OCTOMAP_LIBRARIES} TOOLS rcvc_drive_bag rcvc_map)
  target_include_directories(test_map_real_bag PRIVATE ${catkin_INCLUDE_DIRS} ${OCTOMAP_INCLUDE_DIRS})
  add_dependencies(test_map_real_bag map_node depth_node)
endif()
