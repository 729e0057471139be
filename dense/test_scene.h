// Test helper (header only, used by dense/*_test.cc): a textured box room rendered by exact ray
// casting, so that depth, colour and the true surface are known.
#pragma once

#include <algorithm>
#include <cmath>
#include <limits>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"

namespace hsdslam::dense::testing {

struct BoxRoom {
  Eigen::Vector3d half{3.0, 2.0, 4.0};  // the room is [-half, half], seen from inside

  // Smooth texture (low frequencies, so that blocky surfel colours stay close to it).
  double Texture(const Eigen::Vector3d& p) const {
    return 0.5 + 0.2 * std::sin(2.1 * p.x() + 0.7 * p.y()) * std::cos(1.7 * p.z() + 0.5 * p.y()) +
           0.1 * std::sin(1.3 * (p.x() - p.y() + p.z())) +
           0.1 * std::sin(7.0 * p.x() + 5.0 * p.z()) * std::sin(6.0 * p.y());
  }

  // Distance of a point near the surface to the nearest wall.
  double Distance(const Eigen::Vector3d& p) const {
    double d = std::numeric_limits<double>::max();
    for (int i = 0; i < 3; ++i) d = std::min(d, std::abs(half[i] - std::abs(p[i])));
    return d;
  }

  void Render(const geometry::PinholeCamera& cam, const geometry::SE3& T_world_cam,
              cv::Mat* depth, cv::Mat* bgr) const {
    depth->create(cam.height(), cam.width(), CV_32F);
    bgr->create(cam.height(), cam.width(), CV_8UC3);
    const Eigen::Matrix3d R = T_world_cam.RotationMatrix();
    const Eigen::Vector3d o = T_world_cam.Translation();
    for (int v = 0; v < cam.height(); ++v) {
      for (int u = 0; u < cam.width(); ++u) {
        const Eigen::Vector3d d =
            R * Eigen::Vector3d((u - cam.cx()) / cam.fx(), (v - cam.cy()) / cam.fy(), 1.0);
        double t = std::numeric_limits<double>::max();
        for (int i = 0; i < 3; ++i) {
          if (std::abs(d[i]) < 1e-12) continue;
          const double ti = ((d[i] > 0 ? half[i] : -half[i]) - o[i]) / d[i];
          if (ti > 0) t = std::min(t, ti);
        }
        depth->at<float>(v, u) = static_cast<float>(t);  // camera z, since d has z = 1
        const double g = std::clamp(Texture(o + t * d), 0.0, 1.0) * 255.0;
        const auto c = static_cast<uint8_t>(std::lround(g));
        bgr->at<cv::Vec3b>(v, u) = cv::Vec3b(c, c, c);
      }
    }
  }
};

}  // namespace hsdslam::dense::testing
