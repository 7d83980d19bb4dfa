// core/infer/latest_worker.h, the one-slot latest-frame worker of both nodelets: the newest
// item wins, no item is processed twice or lost uncounted, an exception does not stop the
// worker, and stop() while busy finishes the item in hand and joins.
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <mutex>
#include <set>
#include <stdexcept>
#include <thread>
#include <vector>

#include "rcvc_depth/core/infer/latest_worker.h"

using rcvc_depth::core::LatestWorker;
using namespace std::chrono_literals;

namespace {

// A gate the worker waits at inside process(), opened by the test.
struct Gate {
  std::mutex m;
  std::condition_variable cv;
  bool open = false, reached = false;
  void wait() {
    std::unique_lock<std::mutex> lock(m);
    reached = true;
    cv.notify_all();
    cv.wait(lock, [this] { return open; });
  }
  void wait_reached() {
    std::unique_lock<std::mutex> lock(m);
    cv.wait(lock, [this] { return reached; });
  }
  void release() {
    std::lock_guard<std::mutex> lock(m);
    open = true;
    cv.notify_all();
  }
};

// Waits (up to 5 s) until `done` says so.
template <typename Fn>
bool eventually(Fn done) {
  for (int i = 0; i < 500 && !done(); ++i) std::this_thread::sleep_for(10ms);
  return done();
}

}  // namespace

TEST(LatestWorker, TheNewestItemWinsWhileTheWorkerIsBusy) {
  Gate gate;
  std::mutex m;
  std::vector<int> seen;
  LatestWorker<int> w;
  std::atomic<int> setups{0};
  w.start([&] { ++setups; },
          [&](int& x) {
            if (x == 1) gate.wait();
            std::lock_guard<std::mutex> lock(m);
            seen.push_back(x);
          },
          nullptr);
  EXPECT_FALSE(w.offer(1));
  gate.wait_reached();  // 1 is in hand: the slot is empty again
  EXPECT_FALSE(w.offer(2));
  EXPECT_TRUE(w.offer(3));  // 2 dropped
  EXPECT_TRUE(w.offer(4));  // 3 dropped
  gate.release();
  ASSERT_TRUE(eventually([&] {
    std::lock_guard<std::mutex> lock(m);
    return seen.size() == 2;
  }));
  std::this_thread::sleep_for(50ms);
  std::lock_guard<std::mutex> lock(m);
  EXPECT_EQ(seen, (std::vector<int>{1, 4}));
  EXPECT_EQ(setups.load(), 1);
}

TEST(LatestWorker, NoItemTwiceAndEveryItemProcessedOrDropped) {
  std::mutex m;
  std::vector<int> seen;
  LatestWorker<int> w;
  w.start(nullptr,
          [&](int& x) {
            std::this_thread::sleep_for(std::chrono::microseconds(200 * (x % 7)));
            std::lock_guard<std::mutex> lock(m);
            seen.push_back(x);
          },
          nullptr);
  int dropped = 0;
  const int n = 2000;
  for (int i = 0; i < n; ++i) {
    dropped += w.offer(i);
    if (i % 3 == 0) std::this_thread::sleep_for(std::chrono::microseconds(150));
  }
  ASSERT_TRUE(eventually([&] {
    std::lock_guard<std::mutex> lock(m);
    return !seen.empty() && seen.back() == n - 1;  // the last offered is never dropped
  }));
  w.stop();
  std::lock_guard<std::mutex> lock(m);
  EXPECT_EQ(std::set<int>(seen.begin(), seen.end()).size(), seen.size()) << "an item twice";
  for (size_t i = 1; i < seen.size(); ++i) EXPECT_LT(seen[i - 1], seen[i]) << "out of order";
  EXPECT_EQ(int(seen.size()) + dropped, n);
  EXPECT_GT(dropped, 0) << "the test should have outpaced the worker";
  EXPECT_GT(int(seen.size()), 1);
}

TEST(LatestWorker, AnExceptionIsReportedAndTheWorkerGoesOn) {
  std::mutex m;
  std::vector<int> seen;
  std::vector<std::string> errors;
  LatestWorker<int> w;
  w.start(nullptr,
          [&](int& x) {
            if (x == 2) throw std::runtime_error("bad frame 2");
            std::lock_guard<std::mutex> lock(m);
            seen.push_back(x);
          },
          [&](int& x, const std::exception& e) {
            std::lock_guard<std::mutex> lock(m);
            errors.push_back(std::to_string(x) + ": " + e.what());
          });
  for (int i = 1; i <= 3; ++i) {
    w.offer(i);
    ASSERT_TRUE(eventually([&] {
      std::lock_guard<std::mutex> lock(m);
      return seen.size() + errors.size() == size_t(i);
    }));
  }
  std::lock_guard<std::mutex> lock(m);
  EXPECT_EQ(seen, (std::vector<int>{1, 3}));
  EXPECT_EQ(errors, (std::vector<std::string>{"2: bad frame 2"}));
}

TEST(LatestWorker, StopWhileBusyFinishesTheItemInHandAndDropsTheWaitingOne) {
  Gate gate;
  std::atomic<int> finished{0}, started{0};
  LatestWorker<int> w;
  w.start(nullptr,
          [&](int& x) {
            ++started;
            if (x == 1) gate.wait();
            std::this_thread::sleep_for(20ms);
            ++finished;
          },
          nullptr);
  w.offer(1);
  gate.wait_reached();
  w.offer(2);  // waiting in the slot when stop comes
  std::thread stopper([&] { w.stop(); });
  std::this_thread::sleep_for(50ms);
  EXPECT_EQ(finished.load(), 0) << "stop() must not abandon the item in hand";
  gate.release();
  stopper.join();  // returns once item 1 is done
  EXPECT_EQ(finished.load(), 1);
  EXPECT_EQ(started.load(), 1) << "the waiting item must not run after stop()";
  w.stop();  // twice is fine
  EXPECT_FALSE(w.offer(5));  // offered after stop: nobody takes it, no crash
}
