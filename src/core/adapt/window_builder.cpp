#include "rcvc_depth/core/adapt/window_builder.h"

#include <algorithm>
#include <utility>

namespace rcvc_depth {
namespace core {

AcceptedFrame::AcceptedFrame(StreamFrame frame, std::optional<Eigen::Isometry3d> pose, long index,
                             std::shared_ptr<std::atomic<long>> preparations)
    : stamp_(frame.stamp),
      width_(frame.width),
      height_(frame.height),
      index_(index),
      pose_(std::move(pose)),
      source_(std::move(frame.source)),
      image_(std::move(frame.image)),
      order_(frame.order),
      fx_(frame.fx),
      fy_(frame.fy),
      cx_(frame.cx),
      cy_(frame.cy),
      preparations_(std::move(preparations)) {
  if (image_.empty() && frame.prepared) {
    prepared_ = std::move(frame.prepared);
    prepared_->stamp = stamp_;
    prepared_->camera_pose = pose_;
  }
}

const AdaptFrame& AcceptedFrame::prepared(const OnlineAdapter& adapter) const {
  std::lock_guard<std::mutex> lock(mutex_);
  if (!prepared_) {
    prepared_ = adapter.prepare(image_, order_, fx_, fy_, cx_, cy_, stamp_, pose_);
    image_ = cv::Mat();  // the tensor is what the windows use from now on
    if (preparations_) ++*preparations_;
  }
  return *prepared_;
}

bool AcceptedFrame::is_prepared() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return prepared_.has_value();
}

WindowResult process_window(OnlineAdapter& adapter, const AdaptWindow& window) {
  return adapter.process(window[0].prepared(adapter), window[1].prepared(adapter),
                         window[2].prepared(adapter));
}

WindowBuilder::WindowBuilder(WindowBuilderConfig config)
    : config_(config), preparations_(std::make_shared<std::atomic<long>>(0)) {
  config_.stride_frames = std::max(1, config_.stride_frames);
}

WindowBuilder::Added WindowBuilder::add(StreamFrame frame) {
  Added out;
  const long index = counters_.offered++;
  if (!ring_.empty()) {
    const AcceptedFrame& last = *ring_.back();
    if (frame.stamp <= last.stamp()) {
      // A bag restarted or time jumped back: start a new window sequence.
      ++counters_.stamp_restarts;
      out.restarted = true;
    } else if (frame.width != last.width() || frame.height != last.height()) {
      ++counters_.size_restarts;  // frames of different cameras do not pair
      out.restarted = true;
    }
    if (out.restarted) clear();
  }
  ++since_accepted_;
  if (!ring_.empty() && since_accepted_ < config_.stride_frames) return out;
  std::optional<Eigen::Isometry3d> pose;
  if (frame.pose)
    pose = frame.pose();
  else if (frame.prepared)
    pose = frame.prepared->camera_pose;
  if (!ring_.empty() && config_.stride_metres > 0 && pose && ring_.back()->pose() &&
      (pose->translation() - ring_.back()->pose()->translation()).norm() < config_.stride_metres)
    return out;  // standing still: the same view again teaches nothing
  since_accepted_ = 0;
  ring_.push_back(std::make_shared<const AcceptedFrame>(std::move(frame), std::move(pose), index,
                                                        preparations_));
  if (ring_.size() > 3) ring_.pop_front();
  ++counters_.accepted;
  out.accepted = true;
  if (ring_.size() == 3) {
    AdaptWindow w;
    std::copy(ring_.begin(), ring_.end(), w.frames.begin());
    w.index = counters_.windows++;
    out.window = std::move(w);
  }
  return out;
}

void WindowBuilder::clear() {
  ring_.clear();
  since_accepted_ = 0;
}

WindowBuilder::Counters WindowBuilder::counters() const {
  Counters c = counters_;
  c.preparations = preparations_->load();
  return c;
}

}  // namespace core
}  // namespace rcvc_depth
