#include "rcvc_depth/ros/bag_extract.h"

#include <rosbag/bag.h>
#include <rosbag/exceptions.h>
#include <rosbag/view.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <tf2/buffer_core.h>
#include <tf2/exceptions.h>
#include <tf2_eigen/tf2_eigen.h>
#include <tf2_msgs/TFMessage.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <ctime>
#include <filesystem>
#include <limits>
#include <map>
#include <memory>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "rcvc_depth/core/kitti/files.h"
#include "rcvc_depth/ros/bag_calibration.h"
#include "rcvc_depth/ros/image_conversions.h"

namespace rcvc_depth {
namespace ros_layer {
namespace {

namespace fs = std::filesystem;
namespace kitti = core::kitti;

std::string stamp_text(const ros::Time& t) {
  char buf[40];
  std::snprintf(buf, sizeof(buf), "%u.%09u", t.sec, t.nsec);
  return buf;
}

std::string at(const std::string& topic, const ros::Time& stamp) {
  return topic + " at stamp " + stamp_text(stamp);
}

// "YYYY_MM_DD" of a stamp (UTC) and the seconds since that day's midnight.
std::string utc_date(const ros::Time& t, double* seconds_of_day) {
  const std::time_t s = static_cast<std::time_t>(t.sec);
  std::tm tm{};
  gmtime_r(&s, &tm);
  char buf[16];
  std::strftime(buf, sizeof(buf), "%Y_%m_%d", &tm);
  if (seconds_of_day) *seconds_of_day = double(t.sec % 86400u) + t.nsec * 1e-9;
  return buf;
}

std::unique_ptr<rosbag::Bag> open_bag(const std::string& path) {
  if (!fs::exists(path)) throw BagExtractError(path + ": no such bag");
  auto bag = std::make_unique<rosbag::Bag>();
  try {
    bag->open(path, rosbag::bagmode::Read);
  } catch (const rosbag::BagException& e) {
    throw BagExtractError(path + ": cannot read the bag (" + e.what() +
                          "); a truncated recording can often be repaired with `rosbag reindex`");
  }
  return bag;
}

// Every message of `topics` in `bag`, in time order; BagException (a damaged chunk)
// becomes a named error.
template <typename Fn>
void for_each_message(rosbag::Bag& bag, const std::vector<std::string>& topics, Fn fn) {
  try {
    rosbag::View view(bag, rosbag::TopicQuery(topics));
    for (const rosbag::MessageInstance& m : view) fn(m);
  } catch (const rosbag::BagException& e) {
    throw BagExtractError(bag.getFileName() + ": cannot read a message (" + e.what() +
                          "); the bag is damaged");
  }
}

// The camera_info for an image: the one with its stamp, else the latest before it, else
// the first after it.
const sensor_msgs::CameraInfo* info_for(const std::map<ros::Time, sensor_msgs::CameraInfo>& infos,
                                        const ros::Time& stamp) {
  if (infos.empty()) return nullptr;
  auto it = infos.upper_bound(stamp);
  if (it == infos.begin()) return &it->second;
  return &std::prev(it)->second;
}

class Writer {
 public:
  Writer(const BagExtractOptions& o, const std::string& root, BagExtractSummary* s)
      : o_(o), root_(root), s_(s) {}

  void add(const cv::Mat& bgr, const ros::Time& stamp, const Eigen::Isometry3d* T_world_cam) {
    if (folder_.empty()) {
      folder_ = kitti::kitti_drive_folder(s_->date, s_->drives + 1);
      fs::create_directories(fs::path(root_) / folder_ / "image_02/data");
    }
    const int index = int(stamps_.size());
    kitti::write_png_atomic(
        (fs::path(root_) / folder_ / "image_02/data" / kitti::kitti_frame_name(index)).string(),
        bgr);
    double sod = 0;
    const std::string date = utc_date(stamp, &sod);
    stamps_.push_back(kitti::kitti_timestamp(date, sod));
    if (T_world_cam) {
      poses_.push_back(kitti::kitti_pose_line(*T_world_cam));
      last_position_ = T_world_cam->translation();
    }
  }

  // The camera position of the drive's last frame (NaN when there is none).
  Eigen::Vector3d last_position() const {
    return stamps_.empty() ? Eigen::Vector3d::Constant(std::nan("")) : last_position_;
  }

  // Closes the current drive: written when it has enough frames for snippets (t-1, t, t+1).
  void finish_drive() {
    if (folder_.empty()) return;
    const fs::path dir = fs::path(root_) / folder_;
    const int n = int(stamps_.size());
    if (n < 3) {
      fs::remove_all(dir);
      s_->dropped_short_drive_frames += size_t(n);
    } else {
      std::string stamps, poses;
      for (const auto& t : stamps_) stamps += t + "\n";
      for (const auto& p : poses_) poses += p + "\n";
      kitti::write_text_atomic((dir / "image_02/timestamps.txt").string(), stamps);
      if (!poses_.empty()) kitti::write_text_atomic((dir / "poses.txt").string(), poses);
      // The last share of the drive is held out; each part lists only frames whose
      // neighbours are in the same part.
      int n_val = int(std::lround(n * o_.val_fraction));
      if (n_val < 3) n_val = 0;
      const int n_train = n - n_val;
      for (int i = 1; i + 1 < n_train; ++i) train_ << folder_ << " " << i << " l\n";
      for (int i = n_train + 1; i + 1 < n; ++i) val_ << folder_ << " " << i << " l\n";
      s_->train_entries += size_t(std::max(0, n_train - 2));
      s_->val_entries += size_t(std::max(0, n_val - 2));
      s_->frames_written += size_t(n);
      ++s_->drives;
    }
    folder_.clear();
    stamps_.clear();
    poses_.clear();
  }

  void finish_splits() {
    const fs::path dir = fs::path(root_) / "splits" / o_.split;
    fs::create_directories(dir);
    s_->train_split = "splits/" + o_.split + "/train_files.txt";
    s_->val_split = "splits/" + o_.split + "/val_files.txt";
    kitti::write_text_atomic((fs::path(root_) / s_->train_split).string(), train_.str());
    kitti::write_text_atomic((fs::path(root_) / s_->val_split).string(), val_.str());
  }

 private:
  const BagExtractOptions& o_;
  std::string root_;
  BagExtractSummary* s_;
  std::string folder_;
  std::vector<std::string> stamps_, poses_;
  Eigen::Vector3d last_position_ = Eigen::Vector3d::Zero();
  std::ostringstream train_, val_;
};

std::string default_info_topic(const std::string& image_topic) {
  const size_t slash = image_topic.rfind('/');
  return (slash == std::string::npos ? std::string() : image_topic.substr(0, slash)) +
         "/camera_info";
}

BagExtractSummary extract_into(const BagExtractOptions& o, const std::string& root) {
  BagExtractSummary s;
  const std::string info_topic =
      o.camera_info_topic.empty() ? default_info_topic(o.image_topic) : o.camera_info_topic;
  std::vector<std::unique_ptr<rosbag::Bag>> bags;
  for (const auto& path : o.bags) bags.push_back(open_bag(path));

  // Pass 1: TF, camera_info, the image stream's period.
  // One TF buffer per recording: bags that follow each other in time (a recording split
  // by `rosbag record --split`) share one, so poses interpolate across their boundary;
  // a bag that overlaps the one before it in time is another recording. /tf_static
  // holds for every bag.
  std::vector<std::shared_ptr<tf2::BufferCore>> tf(bags.size());
  std::vector<tf2_msgs::TFMessage> statics;
  size_t tf_messages = 0, images_total = 0;
  if (o.use_tf) {
    ros::Time last_end;
    for (size_t b = 0; b < bags.size(); ++b) {
      rosbag::View all(*bags[b]);
      const bool follows = b > 0 && all.size() > 0 && all.getBeginTime() >= last_end;
      tf[b] = follows ? tf[b - 1]
                      : std::make_shared<tf2::BufferCore>(
                            ros::Duration(std::numeric_limits<int32_t>::max() / 2));
      if (all.size() > 0) last_end = all.getEndTime();
      for_each_message(*bags[b], {"/tf_static"}, [&](const rosbag::MessageInstance& m) {
        if (const auto msg = m.instantiate<tf2_msgs::TFMessage>()) statics.push_back(*msg);
      });
    }
    for (size_t b = 0; b < bags.size(); ++b) {
      if (b > 0 && tf[b] == tf[b - 1]) continue;
      for (const auto& msg : statics)
        for (const auto& t : msg.transforms) tf[b]->setTransform(t, "bag", true);
    }
    tf_messages += statics.size();
  }
  std::map<ros::Time, sensor_msgs::CameraInfo> infos;
  std::vector<double> periods;
  for (size_t b = 0; b < bags.size(); ++b) {
    auto& bag = bags[b];
    if (o.use_tf) {
      for_each_message(*bag, {"/tf"}, [&](const rosbag::MessageInstance& m) {
        const auto msg = m.instantiate<tf2_msgs::TFMessage>();
        if (!msg) return;
        ++tf_messages;
        for (const auto& t : msg->transforms) tf[b]->setTransform(t, "bag", false);
      });
    }
    for_each_message(*bag, {info_topic}, [&](const rosbag::MessageInstance& m) {
      if (const auto msg = m.instantiate<sensor_msgs::CameraInfo>())
        infos[msg->header.stamp] = *msg;
    });
    {
      rosbag::View view(*bag, rosbag::TopicQuery(o.image_topic));
      for (const auto* c : view.getConnections()) {
        if (c->datatype != "sensor_msgs/Image") {
          throw BagExtractError(bag->getFileName() + ": topic " + o.image_topic + " holds " +
                                c->datatype + ", not sensor_msgs/Image (decompress it first, " +
                                "e.g. with image_transport's republish node)");
        }
      }
      double last = -1;
      for_each_message(*bag, {o.image_topic}, [&](const rosbag::MessageInstance& m) {
        const double t = m.getTime().toSec();
        if (last >= 0 && t > last) periods.push_back(t - last);
        last = t;
        ++images_total;
      });
    }
  }
  if (images_total == 0) {
    std::string topics;
    for (auto& bag : bags) {
      rosbag::View view(*bag);
      for (const auto* c : view.getConnections())
        if (c->datatype == "sensor_msgs/Image") topics += " " + c->topic;
    }
    throw BagExtractError("no images on " + o.image_topic + " in the bags (image topics there:" +
                          (topics.empty() ? std::string(" none") : topics) + ")");
  }
  if (infos.empty()) {
    throw BagExtractError("no camera_info on " + info_topic + " in the bags: the images on " +
                          o.image_topic +
                          " need their calibration (name its topic with --camera-info-topic)");
  }
  s.poses = o.use_tf && tf_messages > 0;
  if (o.min_distance > 0 && !s.poses) {
    throw BagExtractError("--min-distance needs the camera's motion, and the bags have no /tf" +
                          std::string(o.use_tf ? "" : " (--no-tf is set)"));
  }
  if (o.gap > 0) {
    s.gap = o.gap;
  } else if (!periods.empty()) {
    std::nth_element(periods.begin(), periods.begin() + periods.size() / 2, periods.end());
    s.gap = 3.0 * periods[periods.size() / 2];
  } else {
    s.gap = std::numeric_limits<double>::infinity();
  }

  std::string fixed_frame = o.fixed_frame;
  if (!fixed_frame.empty() && fixed_frame[0] == '/') fixed_frame.erase(0, 1);

  // Pass 2: the images.
  Writer writer(o, root, &s);
  const sensor_msgs::CameraInfo* calibrated_info = nullptr;
  Calibration calib;
  bool have_first = false;
  ros::Time first;
  size_t in_range = 0;
  for (size_t b = 0; b < bags.size(); ++b) {
    auto& bag = bags[b];
    writer.finish_drive();  // a new bag starts a new drive
    ros::Time prev;
    for_each_message(*bag, {o.image_topic}, [&](const rosbag::MessageInstance& m) {
      if (o.stop && *o.stop) throw BagExtractError("interrupted: nothing was written");
      ++s.images_read;
      if (o.progress) o.progress(s.images_read, images_total);
      const auto img = m.instantiate<sensor_msgs::Image>();
      if (!img) return;
      const ros::Time stamp = img->header.stamp.isZero() ? m.getTime() : img->header.stamp;
      const std::string where = at(o.image_topic, stamp);
      if (!have_first) {
        first = stamp;
        have_first = true;
        s.date = o.date.empty() ? utc_date(stamp, nullptr) : o.date;
      }
      const double rel = (stamp - first).toSec();
      if (rel < o.start || (o.end >= 0 && rel > o.end)) {
        ++s.outside_range;
        return;
      }
      if (!prev.isZero() && (stamp - prev).toSec() > s.gap) writer.finish_drive();
      prev = stamp;
      if (in_range++ % size_t(std::max(1, o.every)) != 0) {
        ++s.not_every;
        return;
      }

      cv::Mat mat;
      core::ColorOrder order;
      const std::string bad = image_to_mat(*img, &mat, &order);
      if (!bad.empty()) throw BagExtractError(where + ": " + bad);
      const core::PinholeIntrinsics& cam = s.camera;
      if (cam.width && (int(img->width) != cam.width || int(img->height) != cam.height)) {
        throw BagExtractError(where + ": the image size changed from " + std::to_string(cam.width) +
                              "x" + std::to_string(cam.height) + " to " +
                              std::to_string(img->width) + "x" + std::to_string(img->height) +
                              " (one camera size per extraction: split the recording)");
      }
      const sensor_msgs::CameraInfo* info = info_for(infos, stamp);
      const std::string info_bad = check_camera_info(*info, *img);
      if (!info_bad.empty())
        throw BagExtractError("camera_info on " + at(info_topic, info->header.stamp) + ": " +
                              info_bad);
      if (!calibrated_info || !same_info(*info, *calibrated_info)) {
        const Calibration c =
            calibration_from(*info, *img, o.rectify, at(info_topic, info->header.stamp));
        const core::PinholeIntrinsics& a = cam;
        const core::PinholeIntrinsics& n = c.camera;
        if (calibrated_info && (a.fx != n.fx || a.fy != n.fy || a.cx != n.cx || a.cy != n.cy)) {
          std::ostringstream msg;
          msg << "camera_info on " << at(info_topic, info->header.stamp)
              << ": the calibration changed (fx fy cx cy " << a.fx << " " << a.fy << " " << a.cx
              << " " << a.cy << " -> " << n.fx << " " << n.fy << " " << n.cx << " " << n.cy
              << "); one calibration per extraction: split the recording";
          throw BagExtractError(msg.str());
        }
        calib = c;
        calibrated_info = info;
        s.camera = c.camera;
        s.rectified = !c.map1.empty();
      }

      Eigen::Isometry3d T_world_cam = Eigen::Isometry3d::Identity();
      if (s.poses) {
        std::string frame = o.camera_frame.empty() ? img->header.frame_id : o.camera_frame;
        if (!frame.empty() && frame[0] == '/') frame.erase(0, 1);  // tf2 ids have no slash
        try {
          if (frame.empty()) throw tf2::LookupException("the image has no frame_id");
          T_world_cam = tf2::transformToEigen(tf[b]->lookupTransform(fixed_frame, frame, stamp));
          if (s.camera_frame.empty()) s.camera_frame = frame;
        } catch (const tf2::TransformException& e) {
          if (o.skip_missing_tf) {
            ++s.no_tf;
            return;
          }
          throw BagExtractError(where + ": no transform " + o.fixed_frame + " -> '" + frame +
                                "' (" + e.what() +
                                "); --skip-missing-tf drops such frames, --no-tf ignores TF");
        }
        const Eigen::Vector3d last = writer.last_position();
        if (o.min_distance > 0 && std::isfinite(last.x()) &&
            (T_world_cam.translation() - last).norm() < o.min_distance) {
          ++s.too_close;
          return;
        }
      }
      cv::Mat bgr = to_bgr8(mat, order);
      if (!calib.map1.empty()) {
        cv::Mat rect;
        cv::remap(bgr, rect, calib.map1, calib.map2, cv::INTER_LINEAR, cv::BORDER_CONSTANT);
        bgr = rect;
      }
      writer.add(bgr, stamp, s.poses ? &T_world_cam : nullptr);
    });
  }
  writer.finish_drive();
  if (s.train_entries == 0) {
    std::ostringstream msg;
    msg << "no training snippets: " << s.images_read << " images read, " << s.outside_range
        << " outside the time range, " << s.not_every << " skipped by --every, " << s.too_close
        << " closer than --min-distance, " << s.no_tf << " without TF, "
        << s.dropped_short_drive_frames
        << " in drives shorter than 3 frames (a drive needs 3 frames in a row, with no gap over "
        << s.gap << " s)";
    throw BagExtractError(msg.str());
  }
  kitti::write_text_atomic(
      (fs::path(root) / s.date / "calib_cam_to_cam.txt").string(),
      kitti::kitti_calib_text(s.date, s.camera,
                              s.rectified ? "from camera_info, rectified" : "from camera_info"));
  writer.finish_splits();
  return s;
}

}  // namespace

BagExtractSummary extract_bags(const BagExtractOptions& o) {
  if (o.bags.empty()) throw BagExtractError("no bags given");
  if (o.out.empty()) throw BagExtractError("no output folder given");
  if (o.every < 1) throw BagExtractError("--every must be >= 1");
  if (o.val_fraction < 0 || o.val_fraction >= 1)
    throw BagExtractError("--val-fraction must be in [0, 1)");
  const fs::path out = fs::absolute(o.out);
  if (fs::exists(out)) {
    throw BagExtractError(out.string() +
                          " exists: choose a new output folder (nothing is "
                          "written over an existing dataset)");
  }
  fs::create_directories(out.parent_path());
  const fs::path tmp = out.string() + ".partial-" + std::to_string(::getpid());
  fs::remove_all(tmp);
  fs::create_directories(tmp);
  try {
    BagExtractSummary s = extract_into(o, tmp.string());
    fs::rename(tmp, out);
    return s;
  } catch (...) {
    std::error_code ec;
    fs::remove_all(tmp, ec);
    throw;
  }
}

}  // namespace ros_layer
}  // namespace rcvc_depth
