// The model a node loads when ~model is not given: the shipped metric default, from the
// package's share folder (devel or install space), as image_pipeline's nodes fall back to
// sensible defaults rather than refusing to start.
#pragma once

#include <ros/package.h>

#include <string>

namespace rcvc_depth {

// "" when the package cannot be found (no ROS_PACKAGE_PATH to it).
inline std::string default_model_path() {
  const std::string share = ros::package::getPath("rcvc_depth");
  return share.empty() ? std::string() : share + "/models/default_metric.rcvc";
}

}  // namespace rcvc_depth
