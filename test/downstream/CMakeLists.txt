# A package of someone else's that builds against rcvc_depth as catkin exports it (devel or
# install space on CMAKE_PREFIX_PATH): test_downstream configures, builds and runs it.
cmake_minimum_required(VERSION 3.10)
project(rcvc_depth_downstream CXX)
set(CMAKE_CXX_STANDARD 17)
find_package(catkin REQUIRED COMPONENTS rcvc_depth)
add_executable(downstream main.cpp)
target_include_directories(downstream PRIVATE ${catkin_INCLUDE_DIRS})
target_link_libraries(downstream ${catkin_LIBRARIES})
