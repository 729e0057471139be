// A progress bar on stderr for long work: redrawn in place on a terminal, a line every 10% else.
#pragma once

#include <chrono>
#include <cstdio>
#include <string>

#include <unistd.h>

namespace hsdslam::app {

class ProgressBar {
 public:
  ProgressBar(std::string label, size_t total)
      : label_(std::move(label)), total_(total), tty_(isatty(fileno(stderr)) != 0),
        start_(std::chrono::steady_clock::now()) {}
  ProgressBar(const ProgressBar&) = delete;
  ProgressBar& operator=(const ProgressBar&) = delete;
  ~ProgressBar() { Finish(); }

  void Update(size_t done) {
    if (total_ == 0 || finished_) return;
    const int percent = static_cast<int>(100 * done / total_);
    if (tty_) {
      constexpr int kWidth = 30;
      const int filled = kWidth * percent / 100;
      std::fprintf(stderr, "\r%s [%s%s] %3d%% %zu/%zu %.1fs", label_.c_str(),
                   std::string(filled, '#').c_str(), std::string(kWidth - filled, '.').c_str(),
                   percent, done, total_, Elapsed());
      std::fflush(stderr);
    } else if (percent / 10 > last_decile_) {
      last_decile_ = percent / 10;
      std::fprintf(stderr, "%s: %d%% (%zu/%zu) %.1fs\n", label_.c_str(), percent, done, total_,
                   Elapsed());
    }
    if (done >= total_) Finish();
  }

  void Finish() {
    if (finished_) return;
    finished_ = true;
    if (tty_) std::fprintf(stderr, "\n");
  }

 private:
  double Elapsed() const {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  }
  std::string label_;
  size_t total_;
  bool tty_;
  std::chrono::steady_clock::time_point start_;
  int last_decile_ = 0;
  bool finished_ = false;
};

}  // namespace hsdslam::app
