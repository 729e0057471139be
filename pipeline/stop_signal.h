// SIGINT/SIGTERM as a request to stop a run cleanly: while a StopOnSignals lives, the two signals
// are blocked in the calling thread (and in every thread it starts afterwards) and a watcher
// thread turns their arrival into `requested()`, which the SequenceRunner checks between frames.
// No signal handler and no global state: the watcher receives them with sigtimedwait. An ignored
// signal (a shell's background job ignores SIGINT) would be discarded even while blocked, so the
// two are set to their default action meanwhile (blocked, that action never runs).
#pragma once

#include <signal.h>

#include <atomic>
#include <thread>

namespace hsdslam::pipeline {

class StopOnSignals {
 public:
  // Construct before starting any thread that must not receive the signals itself.
  StopOnSignals();
  ~StopOnSignals();  // restores the previous signal mask
  StopOnSignals(const StopOnSignals&) = delete;
  StopOnSignals& operator=(const StopOnSignals&) = delete;

  const std::atomic<bool>* flag() const { return &requested_; }
  bool requested() const { return requested_.load(); }

 private:
  sigset_t previous_{};
  struct sigaction previous_int_ {
  }, previous_term_{};
  std::atomic<bool> requested_{false};
  std::atomic<bool> done_{false};
  std::thread watcher_;
};

}  // namespace hsdslam::pipeline
