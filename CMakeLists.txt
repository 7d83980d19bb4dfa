cmake_minimum_required(VERSION 3.16)
project(rcvc_depth)
# The repository itself: build/ws/src/rcvc_depth is a folder of links to its entries
# (scripts/build.sh), and tests and benches find ../shared and build/ beside the repository.
get_filename_component(RCVC_REPO_DIR "${CMAKE_CURRENT_SOURCE_DIR}/package.xml" REALPATH)
get_filename_component(RCVC_REPO_DIR "${RCVC_REPO_DIR}" DIRECTORY)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
add_compile_options(-Wall -Wextra)

set(RCVC_CATKIN_COMPONENTS
  roscpp rosbag sensor_msgs geometry_msgs tf2_msgs std_msgs visualization_msgs
  nodelet pluginlib image_transport tf2 tf2_ros tf2_eigen tf2_sensor_msgs
  pcl_conversions diagnostic_updater dynamic_reconfigure std_srvs roslib)
find_package(catkin REQUIRED COMPONENTS ${RCVC_CATKIN_COMPONENTS} message_generation)
find_package(PCL REQUIRED COMPONENTS common filters sample_consensus segmentation io)
find_package(Torch REQUIRED)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs calib3d)
find_package(Eigen3 REQUIRED)

# The adaptation nodelet's consistency message.
add_message_files(FILES Consistency.msg)
generate_messages(DEPENDENCIES std_msgs)

# Downstream packages (find_package(catkin COMPONENTS rcvc_depth)) get all four libraries
# and the include folders and libraries of LibTorch, OpenCV, PCL and Eigen that our
# headers need (cmake/exports.cmake; test/downstream builds against devel and install).
include(cmake/exports.cmake)
# catkin_lint cannot see through rcvc_flatten: RCVC_*_INCLUDE_DIRS / _LIBRARIES are set.
#catkin_lint: ignore_once unconfigured_system_depend
catkin_package(
  INCLUDE_DIRS include
  LIBRARIES rcvc_depth_core rcvc_depth_cloud rcvc_depth_ros rcvc_depth_nodelet
  CATKIN_DEPENDS ${RCVC_CATKIN_COMPONENTS} message_runtime
  DEPENDS RCVC_TORCH RCVC_OPENCV RCVC_PCL RCVC_EIGEN
)

# ---------------------------------------------------------------------------
# rcvc_depth_core: networks, geometry, checkpoints. LibTorch, OpenCV, Eigen;
# no ROS include path and no ROS library (target-scoped includes only).
add_library(rcvc_depth_core
  src/core/threads.cpp
  src/core/switches.cpp
  src/core/geometry/camera.cpp
  src/core/geometry/pose.cpp
  src/core/kitti/calibration.cpp
  src/core/kitti/files.cpp
  src/core/kitti/drive.cpp
  src/core/kitti/lidar.cpp
  src/core/nets/checkpoint.cpp
  src/core/nets/conv_kernels.cpp
  src/core/nets/deform_conv.cpp
  src/core/nets/depth_decoder.cpp
  src/core/nets/offset_net.cpp
  src/core/nets/pose_decoder.cpp
  src/core/nets/pose_net.cpp
  src/core/nets/resnet_encoder.cpp
  src/core/losses/photometric.cpp
  src/core/losses/vda_loss.cpp
  src/core/infer/area_resize.cpp
  src/core/infer/depth_model.cpp
  src/core/infer/pil_resize.cpp
  src/core/train/dataset.cpp
  src/core/train/loss_plot.cpp
  src/core/train/distributed.cpp
  src/core/train/objective.cpp
  src/core/train/trainer.cpp
  src/core/train/training_loop.cpp
  src/core/adapt/adaptation.cpp
  src/core/adapt/model_registry.cpp
  src/core/adapt/window_builder.cpp
  src/core/eval/metrics.cpp
  src/core/synth/drive_writer.cpp
  src/core/synth/noise.cpp
  src/core/synth/renderer.cpp
  src/core/synth/scene.cpp
  src/core/synth/sensor.cpp
  src/core/synth/sequence.cpp
  src/core/synth/variation.cpp
)
# PUBLIC on purpose: the core headers include OpenCV and Eigen; target-scoped, so core
# stays free of ROS include paths.
#catkin_lint: ignore_once external_interface_path
target_include_directories(rcvc_depth_core PUBLIC
  ${CMAKE_CURRENT_SOURCE_DIR}/include
  ${OpenCV_INCLUDE_DIRS}
  ${EIGEN3_INCLUDE_DIR}
)
target_link_libraries(rcvc_depth_core PUBLIC ${TORCH_LIBRARIES} ${OpenCV_LIBS})
# c10d (distributed training): Gloo always (Debian's LibTorch links libgloo; its headers
# come from libgloo-dev); NCCL too when this LibTorch has CUDA and ships ProcessGroupNCCL.
find_library(RCVC_GLOO_LIBRARY gloo REQUIRED)
target_link_libraries(rcvc_depth_core PRIVATE ${RCVC_GLOO_LIBRARY})
set(rcvc_c10d_defs USE_C10D_GLOO)
find_library(RCVC_NCCL_LIBRARY nccl)
if(TORCH_CUDA_LIBRARIES AND RCVC_NCCL_LIBRARY)
  list(APPEND rcvc_c10d_defs USE_C10D_NCCL RCVC_WITH_NCCL)
  target_link_libraries(rcvc_depth_core PRIVATE ${RCVC_NCCL_LIBRARY})
endif()
set_source_files_properties(src/core/train/distributed.cpp PROPERTIES
  COMPILE_DEFINITIONS "${rcvc_c10d_defs}")
target_compile_options(rcvc_depth_core PUBLIC ${TORCH_CXX_FLAGS})
# at::parallel_for is inline in ATen's headers: its `#pragma omp parallel` splits a range
# over LibTorch's threads only in a translation unit compiled with OpenMP (this LibTorch's
# runtime is GNU OpenMP, libgomp). Without it our own kernels (the one-pass reprojection
# error, f_dc's one-pass columns, the decoder's padded-input gather) ran on one thread
# (Threads.ParallelForOfTheLibrarySplitsOverTheConfiguredThreads).
find_package(OpenMP REQUIRED)
target_link_libraries(rcvc_depth_core PRIVATE OpenMP::OpenMP_CXX)
# oneDNN's own API (libdnnl-dev: the headers of the libdnnl.so.2 that LibTorch runs its
# oneDNN calls on): PackedConv's Winograd kernel (layout.h). Without them it is left out.
find_path(RCVC_DNNL_INCLUDE_DIR dnnl.hpp)
find_library(RCVC_DNNL_LIBRARY NAMES dnnl)
if(RCVC_DNNL_INCLUDE_DIR AND RCVC_DNNL_LIBRARY)
  target_include_directories(rcvc_depth_core PRIVATE ${RCVC_DNNL_INCLUDE_DIR})
  target_link_libraries(rcvc_depth_core PRIVATE ${RCVC_DNNL_LIBRARY})
  set_property(SOURCE src/core/nets/conv_kernels.cpp APPEND PROPERTY COMPILE_DEFINITIONS
               RCVC_HAVE_DNNL)
else()
  message(WARNING "oneDNN headers (libdnnl-dev) not found: no Winograd inference kernel")
endif()

# ---------------------------------------------------------------------------
# rcvc_depth_ros: the ROS layer (messages, bags) over core.
add_library(rcvc_depth_ros
  src/ros/synth_bag_writer.cpp
  src/ros/image_conversions.cpp
  src/ros/bag_extract.cpp
  src/ros/bag_calibration.cpp
)
#catkin_lint: ignore_once external_interface_path
target_include_directories(rcvc_depth_ros PUBLIC ${catkin_INCLUDE_DIRS})  # its headers use ROS
target_link_libraries(rcvc_depth_ros PUBLIC rcvc_depth_cloud rcvc_depth_core ${catkin_LIBRARIES})
add_dependencies(rcvc_depth_ros ${catkin_EXPORTED_TARGETS})

# A gtest of this package: catkin_add_gtest (or add_rostest_gtest with ROSTEST file.test),
# linked with LIBS and gtest, seeing test/support/ and RCVC_SOURCE_DIR / RCVC_PYTHON (+ DEFS);
# each of TOOLS is built first and named by RCVC_<TOOL>_BIN (rcvc_train: RCVC_TRAIN_BIN).
function(rcvc_test name source)
  cmake_parse_arguments(T "" "ROSTEST" "LIBS;DEFS;TOOLS" ${ARGN})
  if(T_ROSTEST)
    add_rostest_gtest(${name} ${T_ROSTEST} ${source})
    target_link_libraries(${name} ${T_LIBS} ${GTEST_LIBRARIES})
  else()
    catkin_add_gtest(${name} ${source})
    target_link_libraries(${name} ${T_LIBS} gtest_main)
  endif()
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/include
    ${PROJECT_SOURCE_DIR}/test)
  target_compile_definitions(${name} PRIVATE RCVC_SOURCE_DIR="${RCVC_REPO_DIR}"
    RCVC_PYTHON="/usr/bin/python3" ${T_DEFS})
  foreach(tool ${T_TOOLS})
    string(TOUPPER ${tool} upper)
    string(REGEX REPLACE "^RCVC_" "" upper ${upper})
    target_compile_definitions(${name} PRIVATE "RCVC_${upper}_BIN=\"$<TARGET_FILE:${tool}>\"")
    add_dependencies(${name} ${tool})
  endforeach()
endfunction()
if(CATKIN_ENABLE_TESTING)
  find_package(rostest REQUIRED)
endif()

# The tools' one option parser (tools/cli.h; no LibTorch, not a part of core: only the
# command-line tools parse command lines). Static: linked into each tool, not installed.
#catkin_lint: ignore_once uninstalled_target
add_library(rcvc_depth_cli STATIC src/tools/cli.cpp)
set_target_properties(rcvc_depth_cli PROPERTIES POSITION_INDEPENDENT_CODE ON)
#catkin_lint: ignore_once external_interface_path
target_include_directories(rcvc_depth_cli PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)

# The depth nodelet, its tests and benchmark (ROS layer).
include(cmake/depth_nodelet.cmake)
# OctoMap fusion of the clouds: rcvc_map (needs rcvc_depth_cloud).
include(cmake/mapping.cmake)

# ---------------------------------------------------------------------------
# Command-line tools and benchmarks.
add_executable(rcvc_info src/tools/rcvc_info.cpp)
target_link_libraries(rcvc_info rcvc_depth_core rcvc_depth_cli)
add_executable(rcvc_train src/tools/rcvc_train.cpp)
target_link_libraries(rcvc_train rcvc_depth_core rcvc_depth_cli)
add_executable(rcvc_adapt src/tools/rcvc_adapt.cpp)
target_link_libraries(rcvc_adapt rcvc_depth_core rcvc_depth_cli)
add_executable(rcvc_eval src/tools/rcvc_eval.cpp)
target_link_libraries(rcvc_eval rcvc_depth_cloud rcvc_depth_cli)
add_executable(rcvc_infer src/tools/rcvc_infer.cpp)
target_link_libraries(rcvc_infer rcvc_depth_cloud rcvc_depth_cli)
add_executable(rcvc_synth src/tools/rcvc_synth.cpp)
target_link_libraries(rcvc_synth rcvc_depth_ros rcvc_depth_cli)
add_executable(rcvc_bag_extract src/tools/rcvc_bag_extract.cpp)
target_link_libraries(rcvc_bag_extract rcvc_depth_ros rcvc_depth_cli)
add_executable(rcvc_drive_bag src/tools/rcvc_drive_bag.cpp)
target_link_libraries(rcvc_drive_bag rcvc_depth_ros rcvc_depth_cli)
add_executable(rcvc_average src/tools/rcvc_average.cpp)
target_link_libraries(rcvc_average rcvc_depth_core rcvc_depth_cli)
# Benchmarks run from the devel space (bench/*.sh), they are not installed (bench_depth_nodelet
# is, for launch/bench.launch).
#catkin_lint: ignore uninstalled_target
add_executable(bench_synth bench/bench_synth.cpp)
target_link_libraries(bench_synth rcvc_depth_core)
add_executable(bench_vda bench/bench_vda.cpp)
target_link_libraries(bench_vda rcvc_depth_core)
add_executable(bench_adaptation bench/bench_adaptation.cpp)
target_link_libraries(bench_adaptation rcvc_depth_core)
target_compile_definitions(bench_adaptation PRIVATE RCVC_SOURCE_DIR="${RCVC_REPO_DIR}")

install(TARGETS rcvc_depth_core rcvc_depth_ros rcvc_info rcvc_synth rcvc_train rcvc_adapt rcvc_eval
  rcvc_infer rcvc_bag_extract rcvc_drive_bag rcvc_average
  ARCHIVE DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION}
  LIBRARY DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION}
  RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
install(DIRECTORY include/${PROJECT_NAME}/ DESTINATION ${CATKIN_PACKAGE_INCLUDE_DESTINATION})
install(PROGRAMS scripts/import_monodepth2.py scripts/rcvc_checkpoint.py scripts/monodepth2_arch.py
  DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})

# ---------------------------------------------------------------------------
if(CATKIN_ENABLE_TESTING)
  # Paths the tests need: the source tree (scripts, shared data) and Python.
  rcvc_test(test_core_geometry test/core/test_geometry.cpp LIBS rcvc_depth_core Eigen3::Eigen)
  rcvc_test(test_core_nets test/core/test_nets.cpp LIBS rcvc_depth_core)
  rcvc_test(test_core_checkpoint test/core/test_checkpoint.cpp LIBS rcvc_depth_core
    TOOLS rcvc_average)
  rcvc_test(test_core_deform_conv test/core/test_deform_conv.cpp LIBS rcvc_depth_core)
  rcvc_test(test_core_losses test/core/test_losses.cpp LIBS rcvc_depth_core)
  rcvc_test(test_core_loss_references test/core/test_loss_references.cpp LIBS rcvc_depth_core)
  rcvc_test(test_core_pil_resize test/core/test_pil_resize.cpp LIBS rcvc_depth_core
    TOOLS rcvc_eval rcvc_infer)  # Pillow's LANCZOS byte for byte, --preprocess monodepth2
  rcvc_test(test_core_area_resize test/core/test_area_resize.cpp LIBS rcvc_depth_core)
  rcvc_test(test_core_offset_net test/core/test_offset_net.cpp LIBS rcvc_depth_core)
  rcvc_test(test_core_objective test/core/test_objective.cpp LIBS rcvc_depth_core)
  rcvc_test(test_core_metrics test/core/test_metrics.cpp LIBS rcvc_depth_core)
  rcvc_test(test_core_shipped_models test/core/test_shipped_models.cpp
    LIBS rcvc_depth_cloud)  # + camera_height
  rcvc_test(test_core_trainer test/core/test_trainer.cpp LIBS rcvc_depth_core)
  rcvc_test(test_core_distributed test/core/test_distributed.cpp LIBS rcvc_depth_core
    TOOLS rcvc_train rcvc_synth)
  rcvc_test(test_core_adaptation test/core/test_adaptation.cpp LIBS rcvc_depth_core)
  rcvc_test(test_core_window_builder test/core/test_window_builder.cpp LIBS rcvc_depth_core)
  rcvc_test(test_core_train_resume test/core/test_train_resume.cpp LIBS rcvc_depth_core
    TOOLS rcvc_train rcvc_synth)  # rcvc_train --resume after kill -9 and Ctrl-C
  rcvc_test(test_core_synth test/core/test_synth.cpp LIBS rcvc_depth_core)
  rcvc_test(test_core_synth_variation test/core/test_synth_variation.cpp LIBS rcvc_depth_core
    TOOLS rcvc_synth)
  rcvc_test(test_core_cli test/core/test_cli.cpp LIBS rcvc_depth_core rcvc_depth_cli
    TOOLS rcvc_info rcvc_infer rcvc_eval rcvc_adapt rcvc_synth rcvc_train rcvc_bag_extract
    rcvc_average)
  rcvc_test(test_core_tool_outputs test/core/test_tool_outputs.cpp LIBS rcvc_depth_core TOOLS rcvc_eval rcvc_infer rcvc_adapt)
  rcvc_test(test_core_latest_worker test/core/test_latest_worker.cpp LIBS pthread)
  rcvc_test(test_core_ros_free test/core/test_ros_free.cpp)
  rcvc_test(test_core_summarize_tests test/core/test_summarize_tests.cpp)
  rcvc_test(test_core_ablation_table test/core/test_ablation_table.cpp)
  rcvc_test(test_ros_synth_bag test/ros/test_synth_bag.cpp LIBS rcvc_depth_ros)
  rcvc_test(test_ros_bag_extract test/ros/test_bag_extract.cpp LIBS rcvc_depth_ros
    TOOLS rcvc_train rcvc_synth rcvc_bag_extract rcvc_info rcvc_drive_bag)
  rcvc_test(test_synth_bag_play test/ros/test_synth_bag_play.cpp LIBS rcvc_depth_ros
    ROSTEST test/ros/synth_bag_play.test)
endif()

include(cmake/bench.cmake)
