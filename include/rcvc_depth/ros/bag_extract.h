// From rosbags to training data: camera images, camera_info and (optionally) TF become
// the KITTI raw layout that rcvc_train reads (core/kitti/files.h names the files):
// PNG images, calib_cam_to_cam.txt from camera_info (rectified intrinsics), timestamps,
// camera-to-world poses from TF (the fixed frame -> the image's frame at each image's
// stamp, interpolated by tf2), and Monodepth2-style split files (train + held-out val).
//
// Everything is written into "<out>.partial-<pid>" and renamed to <out> at the end, so an
// error or an interrupt leaves no half-written dataset (and an existing <out> is never
// touched: it is an error).
#pragma once

#include <atomic>
#include <functional>
#include <stdexcept>
#include <string>
#include <vector>

#include "rcvc_depth/core/geometry/pinhole.h"

namespace rcvc_depth {
namespace ros_layer {

// A named error: the message says what is wrong, with the topic and stamp where one applies.
class BagExtractError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct BagExtractOptions {
  std::vector<std::string> bags;  // read in this order
  std::string out;                // the dataset root to create
  std::string image_topic = "/camera/image_raw";
  std::string camera_info_topic;  // "": the image topic's namespace + "/camera_info"
  bool use_tf = true;             // poses from /tf + /tf_static when the bags have any
  std::string fixed_frame = "odom";
  std::string camera_frame;      // "": each image's header.frame_id
  bool skip_missing_tf = false;  // drop frames without a transform (default: an error)
  int every = 1;                 // keep every N-th image (after the time range)
  double start = 0;              // seconds after the first image's stamp
  double end = -1;               // seconds after the first image's stamp (< 0: to the end)
  double min_distance = 0;       // metres the camera moves between kept frames (needs TF)
  double gap = 0;             // seconds between images that start a new drive (0: 3x median period)
  double val_fraction = 0.1;  // the last share of each drive's frames, held out
  bool rectify = true;        // distorted cameras: rectify (false: refuse them)
  std::string date;           // "YYYY_MM_DD" folder; "": the first image's UTC date
  std::string split = "bag";  // splits/<split>/{train,val}_files.txt
  // Called as images are read: (images read, images in all bags).
  std::function<void(size_t, size_t)> progress;
  const std::atomic<bool>* stop = nullptr;  // set (e.g. by SIGINT): abort and clean up
};

struct BagExtractSummary {
  size_t images_read = 0, frames_written = 0;
  size_t outside_range = 0, not_every = 0, too_close = 0, no_tf = 0;
  size_t dropped_short_drive_frames = 0;  // frames of drives too short for snippets
  int drives = 0;
  bool poses = false, rectified = false;
  core::PinholeIntrinsics camera{0, 0, 0, 0, 0, 0};  // as written (after rectification)
  double gap = 0;                                    // seconds, as used
  size_t train_entries = 0, val_entries = 0;
  std::string date, train_split, val_split;  // split paths relative to out
  std::string camera_frame;                  // the TF frame of the first pose
};

// Throws BagExtractError (bag, camera_info, encoding, size, TF, distortion problems).
BagExtractSummary extract_bags(const BagExtractOptions& options);

}  // namespace ros_layer
}  // namespace rcvc_depth
