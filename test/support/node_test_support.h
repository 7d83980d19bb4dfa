// Helpers of the rostests that run depth_node as a child process: spin until a condition
// holds, spawn / stop a node with its output in a log, the newest message per stamp.
#pragma once

#include <fcntl.h>
#include <ros/ros.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <functional>
#include <map>
#include <string>
#include <vector>

namespace rcvc_test {

// Spins ros callbacks until done() or `seconds` of wall time; returns done().
inline bool spin_until(const std::function<bool()>& done, double seconds) {
  const ros::WallTime end = ros::WallTime::now() + ros::WallDuration(seconds);
  while (ros::ok() && !done() && ros::WallTime::now() < end) {
    ros::spinOnce();
    ros::WallDuration(0.005).sleep();
  }
  ros::spinOnce();
  return done();
}

// Runs `binary args...` with stdout and stderr in `log`; returns its pid.
inline pid_t spawn_node(const std::string& binary, const std::vector<std::string>& args,
                        const std::string& log) {
  const pid_t pid = fork();
  if (pid == 0) {
    const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    dup2(fd, 1);
    dup2(fd, 2);
    std::vector<char*> argv;
    argv.push_back(const_cast<char*>(binary.c_str()));
    for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    execv(binary.c_str(), argv.data());
    _exit(127);
  }
  return pid;
}

// Exit status of `pid` once it ends (-1 after `seconds`, -2 when killed by a signal).
inline int wait_exit(pid_t pid, double seconds) {
  const ros::WallTime end = ros::WallTime::now() + ros::WallDuration(seconds);
  int status = 0;
  while (ros::WallTime::now() < end) {
    if (waitpid(pid, &status, WNOHANG) == pid) return WIFEXITED(status) ? WEXITSTATUS(status) : -2;
    ros::WallDuration(0.05).sleep();
  }
  return -1;
}

// SIGINT, then SIGKILL after 10 s.
inline void stop_node(pid_t pid) {
  if (pid <= 0) return;
  kill(pid, SIGINT);
  if (wait_exit(pid, 10.0) == -1) {
    kill(pid, SIGKILL);
    waitpid(pid, nullptr, 0);
  }
}

// Every message received on one topic, by stamp (the newest per stamp).
template <typename M>
struct Latest {
  std::map<ros::Time, boost::shared_ptr<const M>> by_stamp;
  ros::Subscriber sub;
  void listen(ros::NodeHandle& nh, const std::string& topic) {
    sub = nh.subscribe<M>(
        topic, 50, [this](const boost::shared_ptr<const M>& m) { by_stamp[m->header.stamp] = m; });
  }
  boost::shared_ptr<const M> at(const ros::Time& t) const {
    auto it = by_stamp.find(t);
    return it == by_stamp.end() ? nullptr : it->second;
  }
};

}  // namespace rcvc_test
