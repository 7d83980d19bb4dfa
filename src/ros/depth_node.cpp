// depth_node: rcvc_depth/DepthNodelet as a standalone process (nodelet::Loader), the
// way image_pipeline ships its nodes. Exits non-zero when the nodelet cannot start
// (missing model, bad parameter); the reason is in the FATAL line above.
#include <malloc.h>
#include <nodelet/loader.h>
#include <ros/ros.h>

#include <cstdio>

int main(int argc, char** argv) {
  // glibc returning big buffers to the OS on every free makes LibTorch's per-frame
  // allocations page-fault afresh (measured ~5x on a large conv). A process can say so;
  // a nodelet cannot (its manager owns the allocator).
  mallopt(M_MMAP_THRESHOLD, 1 << 30);
  mallopt(M_TRIM_THRESHOLD, 1 << 30);
  ros::init(argc, argv, "depth_node");
  nodelet::Loader loader(false);
  const nodelet::M_string remap(ros::names::getRemappings());
  const nodelet::V_string nargv;
  bool loaded = false;
  try {
    loaded = loader.load(ros::this_node::getName(), "rcvc_depth/DepthNodelet", remap, nargv);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "depth_node: %s\n", e.what());
  }
  if (!loaded) {
    // stdio: rosconsole may be unusable once the failed plugin library is unloaded.
    std::fprintf(stderr, "depth_node: rcvc_depth/DepthNodelet did not start\n");
    return 1;
  }
  ros::spin();
  return 0;
}
