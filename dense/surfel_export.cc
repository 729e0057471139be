#include "dense/surfel_export.h"

#include <utility>
#include <vector>

namespace hsdslam::dense {

io::PointCloud StableSurfelCloud(const SurfelMap& map) {
  io::PointCloud cloud;
  std::vector<float> radius, confidence, t, t0;
  map.ForEach([&](const Surfel& s) {
    if (!map.IsStable(s)) return;
    cloud.points.push_back(s.position);
    cloud.normals.push_back(s.normal);
    cloud.colors.push_back(s.color);
    radius.push_back(s.radius);
    confidence.push_back(s.confidence);
    t.push_back(static_cast<float>(s.t));
    t0.push_back(static_cast<float>(s.t0));
  });
  cloud.extra["radius"] = std::move(radius);
  cloud.extra["confidence"] = std::move(confidence);
  cloud.extra["t"] = std::move(t);
  cloud.extra["t0"] = std::move(t0);
  return cloud;
}

}  // namespace hsdslam::dense
