// Per-message log throttling for the nodelets' "dropped frame" errors: each distinct
// message is logged at most once a period, so two different bad inputs in a row are
// both named while a flood of one is not. Not thread-safe: call under the caller's lock.
#pragma once

#include <ros/time.h>

#include <map>
#include <string>

namespace rcvc_depth {
namespace ros_layer {

class LogThrottle {
 public:
  explicit LogThrottle(double period_s = 5.0) : period_(period_s) {}

  // True when `what` was not logged within the period (and records it as logged now).
  bool should_log(const std::string& what) {
    const ros::WallTime now = ros::WallTime::now();
    auto it = last_.find(what);
    if (it != last_.end() && (now - it->second).toSec() <= period_) return false;
    if (last_.size() > 64) last_.clear();  // bounded: messages carry sizes and stamps
    last_[what] = now;
    return true;
  }

  // An input a nodelet drops: counted, kept as the last error for the diagnostics, and
  // whether to log it now. Under the caller's lock, as should_log.
  bool drop(const std::string& what, long* count, std::string* last_error) {
    ++*count;
    *last_error = what;
    return should_log(what);
  }

 private:
  double period_;
  std::map<std::string, ros::WallTime> last_;
};

}  // namespace ros_layer
}  // namespace rcvc_depth
