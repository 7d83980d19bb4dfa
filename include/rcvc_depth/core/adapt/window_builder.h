// The online adaptation's windows from a stream of frames (no ROS): the one window builder
// of the adaptation nodelet and of rcvc_adapt. Frames come one at a time; the builder
// keeps the ring of the last three accepted frames and returns a window (t-1, t, t+1:
// three successive accepted frames) whenever an accepted frame completes one.
//  - stride: a frame is accepted when `stride_frames` frames arrived since the last
//    accepted one (that one counted) and, with `stride_metres` > 0, when it and the last
//    accepted frame both have a position, the camera moved at least that far (a frame
//    without a position passes; a stopped car feeds no windows);
//  - restarts: a stamp not after the last accepted frame's (a looped bag, time going
//    back) or another image size (another camera) empties the ring: no window holds
//    frames from both sides of it.
// Successive windows share two frames. A frame is prepared (OnlineAdapter::prepare) once,
// by the first window that needs it, and every window holding it gets that AdaptFrame
// (the same tensors), so a stream costs one preparation per accepted frame, and the
// forward memo (forward_memo.h) still recognises the shared frames by value.
// Not thread-safe: the caller serialises add(); a window (and its frames) may be handed
// to another thread, whose AcceptedFrame::prepared calls are serialised per frame.
#pragma once

#include <Eigen/Geometry>
#include <any>
#include <array>
#include <atomic>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <opencv2/core.hpp>
#include <optional>

#include "rcvc_depth/core/adapt/adaptation.h"

namespace rcvc_depth {
namespace core {

struct WindowBuilderConfig {
  int stride_frames = 1;       // < 1 counts as 1
  double stride_metres = 0.0;  // <= 0: no travel asked for
};

// One frame of the stream, as offered to WindowBuilder::add.
struct StreamFrame {
  double stamp = 0.0;         // seconds, finite
  int width = 0, height = 0;  // the camera image's size (a change restarts the windows)
  // The image with its colour order and its intrinsics at its own size, prepared when a
  // window first needs it: its pixels must stay valid until then (the nodelet keeps the
  // message that holds them in `source`) ...
  cv::Mat image;
  ColorOrder order = ColorOrder::kRGB;
  double fx = 0, fy = 0, cx = 0, cy = 0;
  // ... or the frame prepared already (taken when `image` is empty); its stamp and
  // camera_pose become `stamp` and the frame's position.
  std::optional<AdaptFrame> prepared;
  // The camera's pose (optical frame in a fixed frame), asked for only once the frame
  // passed the stride_frames rule (a TF lookup is made only for a frame that may be
  // accepted). Unset: prepared->camera_pose when given, else none.
  std::function<std::optional<Eigen::Isometry3d>()> pose;
  std::any source;  // the caller's, handed back with the frame (the nodelet: the message)
};

// An accepted frame, shared by the windows that hold it.
class AcceptedFrame {
 public:
  AcceptedFrame(StreamFrame frame, std::optional<Eigen::Isometry3d> pose, long index,
                std::shared_ptr<std::atomic<long>> preparations);

  double stamp() const { return stamp_; }
  int width() const { return width_; }
  int height() const { return height_; }
  long index() const { return index_; }  // its number among the frames offered (0: first)
  const std::optional<Eigen::Isometry3d>& pose() const { return pose_; }
  const std::any& source() const { return source_; }

  // The frame for OnlineAdapter::process: prepared by `adapter` on the first call (the
  // image is let go then), the same AdaptFrame on every later call.
  const AdaptFrame& prepared(const OnlineAdapter& adapter) const;
  bool is_prepared() const;

 private:
  double stamp_;
  int width_, height_;
  long index_;
  std::optional<Eigen::Isometry3d> pose_;
  std::any source_;
  mutable std::mutex mutex_;  // guards what follows
  mutable cv::Mat image_;
  ColorOrder order_;
  double fx_, fy_, cx_, cy_;
  mutable std::optional<AdaptFrame> prepared_;
  std::shared_ptr<std::atomic<long>> preparations_;  // the builder's count
};

// Three successive accepted frames: t-1, t, t+1.
struct AdaptWindow {
  std::array<std::shared_ptr<const AcceptedFrame>, 3> frames;
  long index = 0;  // the windows formed before this one
  const AcceptedFrame& operator[](size_t i) const { return *frames.at(i); }
};

// The window through adapter.process, its frames prepared by `adapter` where not yet.
WindowResult process_window(OnlineAdapter& adapter, const AdaptWindow& window);

class WindowBuilder {
 public:
  // What add() did with a frame.
  struct Added {
    bool restarted = false;             // the ring was emptied before this frame (stamp or size)
    bool accepted = false;              // the frame joined the ring
    std::optional<AdaptWindow> window;  // the window it completed
  };
  struct Counters {
    long offered = 0, accepted = 0, windows = 0;
    long stamp_restarts = 0, size_restarts = 0;
    long preparations = 0;  // frames prepared so far, by any window
  };

  explicit WindowBuilder(WindowBuilderConfig config = {});

  Added add(StreamFrame frame);
  // Empties the ring (the next frame starts a new window sequence); counters stay.
  void clear();

  const WindowBuilderConfig& config() const { return config_; }
  Counters counters() const;
  // The accepted frames in the ring, the oldest first (at most three).
  const std::deque<std::shared_ptr<const AcceptedFrame>>& ring() const { return ring_; }

 private:
  WindowBuilderConfig config_;
  std::deque<std::shared_ptr<const AcceptedFrame>> ring_;
  long since_accepted_ = 0;
  Counters counters_;
  std::shared_ptr<std::atomic<long>> preparations_;
};

}  // namespace core
}  // namespace rcvc_depth
