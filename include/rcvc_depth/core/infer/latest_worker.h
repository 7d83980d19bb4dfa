// A worker thread behind a one-slot latest-item queue, as both nodelets run their model:
// a slow consumer drops the items it had no time for (offer() says so) and never builds
// a backlog; each item is processed at most once; stop() lets the item in hand finish,
// drops the one waiting and joins. Standard library only.
#pragma once

#include <condition_variable>
#include <exception>
#include <functional>
#include <mutex>
#include <optional>
#include <thread>

namespace rcvc_depth {
namespace core {

template <typename T>
class LatestWorker {
 public:
  using Process = std::function<void(T&)>;
  using OnError = std::function<void(T&, const std::exception&)>;

  LatestWorker() = default;
  LatestWorker(const LatestWorker&) = delete;
  LatestWorker& operator=(const LatestWorker&) = delete;
  ~LatestWorker() { stop(); }

  // `setup` runs once on the worker thread (thread-local settings such as OpenMP's thread
  // count), `process` for each item; an exception from process goes to `on_error` and the
  // worker goes on with the next item.
  void start(std::function<void()> setup, Process process, OnError on_error) {
    stop();
    {
      std::lock_guard<std::mutex> lock(mutex_);
      running_ = true;
    }
    thread_ = std::thread([this, setup = std::move(setup), process = std::move(process),
                           on_error = std::move(on_error)]() {
      if (setup) setup();
      for (;;) {
        T item;
        {
          std::unique_lock<std::mutex> lock(mutex_);
          cv_.wait(lock, [this] { return !running_ || slot_.has_value(); });
          if (!running_) return;
          item = std::move(*slot_);
          slot_.reset();
        }
        try {
          process(item);
        } catch (const std::exception& e) {
          if (on_error) on_error(item, e);
        }
      }
    });
  }

  // Puts `item` in the slot; true when it replaced one the worker had not taken yet (that
  // one is dropped, never processed).
  bool offer(T item) {
    bool dropped = false;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      dropped = slot_.has_value();
      slot_ = std::move(item);
    }
    cv_.notify_one();
    return dropped;
  }

  // Waits for the item in hand, drops a waiting one, joins. Safe to call twice.
  void stop() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      running_ = false;
      slot_.reset();
    }
    cv_.notify_all();
    if (thread_.joinable()) thread_.join();
  }

 private:
  std::mutex mutex_;
  std::condition_variable cv_;
  std::optional<T> slot_;
  bool running_ = false;
  std::thread thread_;
};

}  // namespace core
}  // namespace rcvc_depth
