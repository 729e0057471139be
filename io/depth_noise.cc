#include "io/depth_noise.h"

#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>

namespace hsdslam::io {

std::string DepthNoiseKindName(DepthNoiseKind kind) {
  switch (kind) {
    case DepthNoiseKind::kConstant:
      return "constant";
    case DepthNoiseKind::kStructuredLight:
      return "structured-light";
    case DepthNoiseKind::kStereo:
      return "stereo";
    case DepthNoiseKind::kRelative:
      return "relative";
    case DepthNoiseKind::kExact:
      return "exact";
    case DepthNoiseKind::kFromSource:
      return "from-source";
  }
  return "unknown";
}

double DepthNoiseModel::Sigma(double z) const { return std::max(floor, c0 + z * (c1 + z * c2)); }

void DepthNoiseModel::Check() const {
  if (IsFromSource()) {
    throw std::invalid_argument(
        "DepthNoiseModel: 'from-source' was not resolved to the depth source's model");
  }
  if (!(floor > 0.0) || !std::isfinite(floor) || !std::isfinite(c0) || !std::isfinite(c1) ||
      !std::isfinite(c2)) {
    throw std::invalid_argument("DepthNoiseModel: the floor must be positive and finite");
  }
  // Non-decreasing on z >= 0 where it rises above the floor: c2 >= 0 and the slope at the floor's
  // crossing is not negative. A simple sufficient test: c1 >= 0 or (c2 > 0, vertex below floor).
  if (c2 < 0.0) throw std::invalid_argument("DepthNoiseModel: c2 must be >= 0");
  if (c1 < 0.0) {
    const double z_min = -c1 / (2.0 * c2);  // c2 > 0 here, else sigma falls forever
    if (!(c2 > 0.0) || c0 + z_min * (c1 + z_min * c2) > floor + 1e-12) {
      throw std::invalid_argument(
          "DepthNoiseModel: sigma must not fall with range above the floor");
    }
  }
}

std::string DepthNoiseModel::Describe() const {
  std::ostringstream out;
  out << DepthNoiseKindName(kind) << " sigma=";
  switch (kind) {
    case DepthNoiseKind::kConstant:
      out << Sigma(0.0) << "m";
      break;
    case DepthNoiseKind::kStructuredLight:
      out << c0 << (c1 < 0 ? "" : "+") << c1 << "z+" << c2 << "z^2";
      break;
    case DepthNoiseKind::kStereo:
      out << c2 << "z^2";
      break;
    case DepthNoiseKind::kRelative:
    case DepthNoiseKind::kExact:
      out << c1 << "z";
      break;
    case DepthNoiseKind::kFromSource:
      return "from the depth source";
  }
  out << " (floor " << floor << "m)";
  return out.str();
}

DepthNoiseModel DepthNoiseModel::Constant(double sigma_m) {
  DepthNoiseModel m;
  m.kind = DepthNoiseKind::kConstant;
  m.c0 = sigma_m;
  m.c1 = m.c2 = 0.0;
  m.floor = sigma_m;
  m.Check();
  return m;
}

DepthNoiseModel DepthNoiseModel::StructuredLight() {
  // 0.0012 + 0.0019 (z - 0.4)^2, expanded; its minimum 1.2 mm at 0.4 m is the floor.
  DepthNoiseModel m;
  m.kind = DepthNoiseKind::kStructuredLight;
  m.c2 = 0.0019;
  m.c1 = -2.0 * 0.0019 * 0.4;
  m.c0 = 0.0012 + 0.0019 * 0.4 * 0.4;
  m.floor = 0.0012;
  return m;
}

DepthNoiseModel DepthNoiseModel::Stereo(double disparity_sigma_px, double fb) {
  if (!(disparity_sigma_px > 0.0) || !(fb > 0.0)) {
    throw std::invalid_argument("DepthNoiseModel::Stereo: sigma_d and f*b must be positive");
  }
  DepthNoiseModel m;
  m.kind = DepthNoiseKind::kStereo;
  m.c0 = m.c1 = 0.0;
  m.c2 = disparity_sigma_px / fb;
  m.floor = 1e-3;
  return m;
}

DepthNoiseModel DepthNoiseModel::Relative(double k, double floor_m) {
  if (!(k > 0.0) || !(k < 1.0)) {
    throw std::invalid_argument("DepthNoiseModel::Relative: k must be in (0, 1)");
  }
  DepthNoiseModel m;
  m.kind = DepthNoiseKind::kRelative;
  m.c0 = m.c2 = 0.0;
  m.c1 = k;
  m.floor = floor_m;
  m.Check();
  return m;
}

DepthNoiseModel DepthNoiseModel::Exact(double k, double floor_m) {
  DepthNoiseModel m = Relative(k, floor_m);
  m.kind = DepthNoiseKind::kExact;
  return m;
}

DepthNoiseModel DepthNoiseModel::FromSource() {
  DepthNoiseModel m;
  m.kind = DepthNoiseKind::kFromSource;
  return m;
}

}  // namespace hsdslam::io
