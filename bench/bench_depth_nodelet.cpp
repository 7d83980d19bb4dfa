// bench_depth_nodelet: frames per second and end-to-end latency of rcvc_depth/DepthNodelet
// over the frames of a synthetic bag, against a bare DepthModel forward on the same
// frames. The nodelet is loaded in this process (nodelet::Loader, intra-process
// messages) with every output subscribed, so the difference is the nodelet's own cost:
// conversions, depth image, camera_info, colour view and point cloud.
//   roslaunch rcvc_depth bench.launch bag:=build/demo/bags/2026_01_01_drive_0001_sync.bag
#include <malloc.h>
#include <nodelet/loader.h>
#include <ros/ros.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <sensor_msgs/PointCloud2.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <map>
#include <mutex>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "rcvc_depth/core/infer/depth_model.h"
#include "rcvc_depth/core/threads.h"
#include "rcvc_depth/ros/image_conversions.h"

namespace core = rcvc_depth::core;

namespace {

struct Options {
  std::string bag, model = "untrained:640x192";
  std::string output_size = "model";  // the nodelet's ~output_size: model or input
  int frames = 30, threads = 0;
  double rate = 10.0;  // the bag's camera rate, for the real-time pass
};

double mean(const std::vector<double>& v) {
  double s = 0;
  for (double x : v) s += x;
  return v.empty() ? 0.0 : s / v.size();
}

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[static_cast<size_t>(p * (v.size() - 1))];
}

core::DepthModel make_model(const std::string& spec) {
  if (spec.rfind("untrained:", 0) == 0) {
    core::ModelCard card;
    std::sscanf(spec.c_str() + 10, "%dx%d", &card.width, &card.height);
    torch::manual_seed(0);  // the nodelet builds the same weights
    core::DepthModel m(card);
    m.eval();
    m.fold_batch_norm();
    return m;
  }
  return core::DepthModel::load(spec);
}

// Every output of one frame arrived (depth image + info, colour, cloud).
struct Outputs {
  std::mutex mutex;
  ros::Time stamp;
  int got = 0;
  ros::WallTime done;
};

// Reads the options into *o; false (after the usage on stderr) for an unknown option.
bool parse_options(int argc, char** argv, Options* o) {
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string { return i + 1 < argc ? argv[++i] : ""; };
    if (a == "--bag")
      o->bag = next();
    else if (a == "--model")
      o->model = next();
    else if (a == "--frames")
      o->frames = std::stoi(next());
    else if (a == "--threads")
      o->threads = std::stoi(next());
    else if (a == "--rate")
      o->rate = std::stod(next());
    else if (a == "--output-size")
      o->output_size = next();
    else {
      std::fprintf(stderr,
                   "usage: bench_depth_nodelet --bag FILE [--model FILE|untrained:WxH] "
                   "[--frames N] [--threads N] [--rate HZ] [--output-size model|input]\n");
      return false;
    }
  }
  return true;
}

// Frames of the bag (image + camera_info pairs, in order).
// The first o.frames of them; frame k of a pass is frame k % n.
struct Frames {
  std::vector<sensor_msgs::Image> images;
  std::vector<sensor_msgs::CameraInfo> infos;
  size_t n = 0;
};

Frames read_frames(const Options& o) {
  Frames fr;
  rosbag::Bag bag(o.bag);
  for (const rosbag::MessageInstance& m : rosbag::View(bag)) {
    if (auto im = m.instantiate<sensor_msgs::Image>()) fr.images.push_back(*im);
    if (auto ci = m.instantiate<sensor_msgs::CameraInfo>()) fr.infos.push_back(*ci);
    if (static_cast<int>(std::min(fr.images.size(), fr.infos.size())) >= o.frames) break;
  }
  fr.n = std::min(fr.images.size(), fr.infos.size());
  return fr;
}

// A bare forward of frame k on this thread (thread count and inference guard here).
// Its ms; an image that does not convert leaves why in *error (empty otherwise), 0 ms.
double bare_forward(core::DepthModel& model, const Frames& fr, size_t k, std::string* error) {
  cv::Mat mat;
  core::ColorOrder order;
  *error = rcvc_depth::ros_layer::image_to_mat(fr.images[k % fr.n], &mat, &order);
  if (!error->empty()) return 0.0;
  c10::InferenceMode guard;
  const auto t0 = std::chrono::steady_clock::now();
  model.infer(mat, order, false);
  const auto t1 = std::chrono::steady_clock::now();
  return std::chrono::duration<double, std::milli>(t1 - t0).count();
}

// The forward alone at the model's size: frame k resized to it beforehand (untimed), so
// what the whole path adds for a large camera (conversion, resize, depth resize, cloud)
// is the difference.
double bare_forward_at_model_size(core::DepthModel& model, const Frames& fr, size_t k) {
  cv::Mat mat, small;
  core::ColorOrder order;
  rcvc_depth::ros_layer::image_to_mat(fr.images[k % fr.n], &mat, &order);
  cv::resize(mat, small, cv::Size(model.card().width, model.card().height), 0, 0, cv::INTER_AREA);
  c10::InferenceMode guard;
  const auto t0 = std::chrono::steady_clock::now();
  model.infer(small, order, false);
  const auto t1 = std::chrono::steady_clock::now();
  return std::chrono::duration<double, std::milli>(t1 - t0).count();
}

// The nodelet's parameters, read when it loads.
void set_nodelet_params(const Options& o) {
  ros::param::set("/bench/depth_nodelet/model", o.model);
  ros::param::set("/bench/depth_nodelet/num_threads", o.threads);
  ros::param::set("/bench/depth_nodelet/output_size", o.output_size);
}

// The nodelet in this process (nodelet::Loader), every output subscribed in the namespace
// of nh, and the frames published to its inputs. Two modes: closed loop (through(): one
// frame, then wait for all its outputs) and real time (realtime(): frames at a rate, the
// latency of each depth image that comes out).
class NodeletRig {
 public:
  NodeletRig(ros::NodeHandle& nh, const Frames& fr) : nh_(nh), fr_(fr) {}

  bool load() {
    return loader_.load("/bench/depth_nodelet", "rcvc_depth/DepthNodelet", nodelet::M_string(),
                        nodelet::V_string());
  }

  // Subscribes to the outputs, advertises the inputs, starts spinning, and waits (20 s at
  // most) for the nodelet to subscribe.
  void connect() {
    s1_ = nh_.subscribe<sensor_msgs::Image>(
        "depth/image", 10, [this](const sensor_msgs::ImageConstPtr& m) { on_depth(m); });
    s2_ = nh_.subscribe<sensor_msgs::Image>(
        "depth/image_color", 10,
        [this](const sensor_msgs::ImageConstPtr& m) { on_output(m->header.stamp); });
    s3_ = nh_.subscribe<sensor_msgs::PointCloud2>(
        "depth/points", 10,
        [this](const sensor_msgs::PointCloud2ConstPtr& m) { on_output(m->header.stamp); });
    pi_ = nh_.advertise<sensor_msgs::Image>("image", 10);
    pc_ = nh_.advertise<sensor_msgs::CameraInfo>("camera_info", 10);
    spinner_.start();
    const ros::WallTime wait_until = ros::WallTime::now() + ros::WallDuration(20.0);
    while (pi_.getNumSubscribers() == 0 && ros::WallTime::now() < wait_until)
      ros::WallDuration(0.01).sleep();
  }

  // Frame k through the nodelet: its end-to-end latency, ms (until every output has
  // arrived), or -1 after 60 s without.
  double through(size_t k) {
    const ros::Time stamp = ros::Time::now();
    {
      std::lock_guard<std::mutex> lock(out_.mutex);
      out_.stamp = stamp;
      out_.got = 0;
    }
    const ros::WallTime t0 = ros::WallTime::now();
    send(k, stamp);
    for (;;) {
      {
        std::lock_guard<std::mutex> lock(out_.mutex);
        if (out_.got >= 3) return (out_.done - t0).toSec() * 1e3;
      }
      if ((ros::WallTime::now() - t0).toSec() > 60.0) return -1.0;
      ros::WallDuration(0.0005).sleep();
    }
  }

  // Real time: frames at the bag's rate, whatever the nodelet keeps up with (hz, --rate);
  // then 1.5 s for the last to come out, and the spinning stops.
  void realtime(double hz) {
    {
      std::lock_guard<std::mutex> lock(out_.mutex);
      realtime_ = true;
    }
    ros::WallRate rate(hz);
    for (size_t k = 0; k < fr_.n; ++k) {
      const ros::Time stamp = ros::Time::now();
      {
        std::lock_guard<std::mutex> lock(rt_mutex_);
        rt_sent_[stamp] = ros::WallTime::now();
      }
      send(k, stamp);
      rate.sleep();
    }
    ros::WallDuration(1.5).sleep();
    spinner_.stop();
  }

  // The real-time pass's depth images out, and their latencies (ms).
  int rt_received() const { return rt_received_.load(); }
  const std::vector<double>& rt_latency() const { return rt_latency_; }
  std::mutex& rt_mutex() { return rt_mutex_; }

 private:
  void on_output(const ros::Time& stamp) {
    std::lock_guard<std::mutex> lock(out_.mutex);
    if (realtime_) return;
    if (stamp == out_.stamp && ++out_.got == 3) out_.done = ros::WallTime::now();
  }

  void on_depth(const sensor_msgs::ImageConstPtr& m) {
    on_output(m->header.stamp);
    std::lock_guard<std::mutex> lock(rt_mutex_);
    auto it = rt_sent_.find(m->header.stamp);
    if (realtime_ && it != rt_sent_.end()) {
      rt_latency_.push_back((ros::WallTime::now() - it->second).toSec() * 1e3);
      ++rt_received_;
    }
  }

  void send(size_t k, const ros::Time& stamp) {
    sensor_msgs::ImagePtr im = boost::make_shared<sensor_msgs::Image>(fr_.images[k % fr_.n]);
    sensor_msgs::CameraInfoPtr ci =
        boost::make_shared<sensor_msgs::CameraInfo>(fr_.infos[k % fr_.n]);
    im->header.stamp = ci->header.stamp = stamp;
    pc_.publish(ci);
    pi_.publish(im);
  }

  ros::NodeHandle& nh_;
  const Frames& fr_;
  nodelet::Loader loader_{false};
  Outputs out_;
  std::vector<double> rt_latency_;
  std::atomic<int> rt_received_{0};
  std::map<ros::Time, ros::WallTime> rt_sent_;
  std::mutex rt_mutex_;
  bool realtime_ = false;
  ros::Subscriber s1_, s2_, s3_;
  ros::Publisher pi_, pc_;
  ros::AsyncSpinner spinner_{2};
};

// The closed loop's times per frame, ms, and its whole time, s.
struct ClosedLoop {
  std::vector<double> bare_ms, loop_ms, overhead_ms, forward_ms;
  double loop_s = 0;
};

// Closed loop, paired: frame k through a bare forward, then through the nodelet (the
// next frame goes out when every output of the last has arrived). Pairs share the
// machine's load of the moment, which here varies several-fold (a shared CPU).
// False (after saying so) when a frame's outputs did not all come.
bool closed_loop(core::DepthModel& model, const Frames& fr, NodeletRig& rig, ClosedLoop* c) {
  std::string error;
  for (size_t k = 0; k < fr.n + 2; ++k) {
    const double f = bare_forward_at_model_size(model, fr, k);
    const double b = bare_forward(model, fr, k, &error);
    const ros::WallTime t0 = ros::WallTime::now();
    const double l = rig.through(k);
    if (l < 0) {
      std::fprintf(stderr, "bench_depth_nodelet: no output for frame %zu\n", k);
      return false;
    }
    if (k < 2) continue;  // warm-up
    c->loop_s += (ros::WallTime::now() - t0).toSec();
    c->bare_ms.push_back(b);
    c->forward_ms.push_back(f);
    c->loop_ms.push_back(l);
    c->overhead_ms.push_back(l - b);
  }
  return true;
}

// The results: the bare forwards, the closed loop and its overhead, the real-time pass.
void print_report(const Options& o, const Frames& fr, const core::DepthModel& model, int threads,
                  const ClosedLoop& c, NodeletRig& rig) {
  const size_t n = fr.n;
  const double b50 = percentile(c.bare_ms, 0.5), l50 = percentile(c.loop_ms, 0.5);
  const double o50 = percentile(c.overhead_ms, 0.5);
  std::printf("bench_depth_nodelet: %zu frames %ux%u from %s, model %s (%dx%d), %d threads\n", n,
              fr.images[0].width, fr.images[0].height, o.bag.c_str(), o.model.c_str(),
              model.card().width, model.card().height, threads);
  std::printf(
      "  bare DepthModel::infer:  median %.1f ms/frame (mean %.1f, p90 %.1f) = %.2f "
      "frames/s\n",
      b50, mean(c.bare_ms), percentile(c.bare_ms, 0.9), 1e3 / b50);
  const double f50 = percentile(c.forward_ms, 0.5);
  std::printf(
      "  bare forward at the model's size (the frame resized beforehand): median %.1f ms; "
      "the nodelet's whole path (output_size %s) is %.2fx that\n",
      f50, o.output_size.c_str(), l50 / f50);
  std::printf(
      "  nodelet, closed loop:    median end-to-end latency %.1f ms (mean %.1f, p90 %.1f)"
      " = %.2f frames/s (%.2f over the whole loop), all outputs subscribed\n",
      l50, mean(c.loop_ms), percentile(c.loop_ms, 0.9), 1e3 / l50, c.loop_ms.size() / c.loop_s);
  std::printf(
      "  nodelet overhead over the bare forward (paired per frame): median %.1f ms "
      "(%.1f %% of the forward), mean %.1f ms\n",
      o50, 100.0 * o50 / b50, mean(c.overhead_ms));
  std::lock_guard<std::mutex> lock(rig.rt_mutex());
  std::printf(
      "  nodelet at %.0f Hz input:     %d of %zu frames out (%.0f %% dropped by the "
      "one-slot queue), latency %.1f ms (p90 %.1f)\n",
      o.rate, rig.rt_received(), n, 100.0 * (n - rig.rt_received()) / n, mean(rig.rt_latency()),
      percentile(rig.rt_latency(), 0.9));
}

}  // namespace

int main(int argc, char** argv) {
  mallopt(M_MMAP_THRESHOLD, 1 << 30);  // see depth_node.cpp: LibTorch is ~5x slower without
  mallopt(M_TRIM_THRESHOLD, 1 << 30);
  ros::init(argc, argv, "bench_depth_nodelet");
  Options o;
  if (!parse_options(argc, argv, &o)) return 2;
  if (o.bag.empty() || !ros::master::check()) {
    std::fprintf(stderr,
                 "bench_depth_nodelet: needs --bag and a ROS master; run it as\n"
                 "  roslaunch rcvc_depth bench.launch bag:=FILE\n");
    return 2;
  }
  const Frames fr = read_frames(o);
  if (fr.n == 0) {
    std::fprintf(stderr, "bench_depth_nodelet: no image/camera_info in %s\n", o.bag.c_str());
    return 1;
  }

  core::DepthModel model = make_model(o.model);
  const int threads = core::configure_threads(o.threads);  // OpenMP's count is per thread
  std::string bare_error;
  bare_forward(model, fr, 0, &bare_error);
  if (!bare_error.empty()) {
    std::fprintf(stderr, "bench_depth_nodelet: %s\n", bare_error.c_str());
    return 1;
  }

  // 2. The nodelet, in this process, every output subscribed.
  ros::NodeHandle nh("bench");
  set_nodelet_params(o);
  NodeletRig rig(nh, fr);
  if (!rig.load()) {
    std::fprintf(stderr, "bench_depth_nodelet: the nodelet did not load\n");
    return 1;
  }
  rig.connect();
  ClosedLoop c;
  if (!closed_loop(model, fr, rig, &c)) return 1;
  rig.realtime(o.rate);
  print_report(o, fr, model, threads, c, rig);
  return 0;
}
