#include "pipeline/stop_signal.h"

#include <spdlog/spdlog.h>

#include <ctime>

namespace hsdslam::pipeline {

namespace {

sigset_t StopSignals() {
  sigset_t set;
  sigemptyset(&set);
  sigaddset(&set, SIGINT);
  sigaddset(&set, SIGTERM);
  return set;
}

}  // namespace

StopOnSignals::StopOnSignals() {
  const sigset_t set = StopSignals();
  pthread_sigmask(SIG_BLOCK, &set, &previous_);
  struct sigaction dfl {};
  dfl.sa_handler = SIG_DFL;
  sigemptyset(&dfl.sa_mask);
  sigaction(SIGINT, &dfl, &previous_int_);
  sigaction(SIGTERM, &dfl, &previous_term_);
  watcher_ = std::thread([this, set] {
    const timespec kPoll{0, 100000000};  // 0.1 s: how fast the destructor is noticed
    while (!done_.load()) {
      const int sig = sigtimedwait(&set, nullptr, &kPoll);
      if (sig == SIGINT || sig == SIGTERM) {
        if (!requested_.exchange(true)) {
          spdlog::warn("signal {}: finishing the current frame, then writing every output", sig);
        }
      }
    }
  });
}

StopOnSignals::~StopOnSignals() {
  done_.store(true);
  watcher_.join();
  sigaction(SIGINT, &previous_int_, nullptr);
  sigaction(SIGTERM, &previous_term_, nullptr);
  pthread_sigmask(SIG_SETMASK, &previous_, nullptr);
}

}  // namespace hsdslam::pipeline
