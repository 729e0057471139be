#include "geometry/umeyama.h"

#include <cmath>
#include <stdexcept>

#include <Eigen/SVD>

namespace hsdslam::geometry {

AlignmentResult UmeyamaAlign(const std::vector<Vec3>& src, const std::vector<Vec3>& dst,
                             bool with_scale) {
  if (src.size() != dst.size()) {
    throw std::invalid_argument("Umeyama: point sets differ in size");
  }
  if (src.size() < 3) {
    throw std::invalid_argument("Umeyama: at least 3 point pairs are needed");
  }
  const double n = static_cast<double>(src.size());
  Vec3 mu_x = Vec3::Zero();
  Vec3 mu_y = Vec3::Zero();
  for (size_t i = 0; i < src.size(); ++i) {
    mu_x += src[i];
    mu_y += dst[i];
  }
  mu_x /= n;
  mu_y /= n;

  double var_x = 0.0;
  Mat3 cov = Mat3::Zero();
  for (size_t i = 0; i < src.size(); ++i) {
    const Vec3 dx = src[i] - mu_x;
    var_x += dx.squaredNorm();
    cov += (dst[i] - mu_y) * dx.transpose();
  }
  var_x /= n;
  cov /= n;
  if (!cov.allFinite() || !(var_x > 0.0)) {
    throw std::invalid_argument("Umeyama: degenerate or non-finite point set");
  }

  Eigen::JacobiSVD<Mat3> svd(cov, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Mat3 S = Mat3::Identity();
  if (svd.matrixU().determinant() * svd.matrixV().determinant() < 0) S(2, 2) = -1;
  const Mat3 R = svd.matrixU() * S * svd.matrixV().transpose();
  const double scale =
      with_scale ? (svd.singularValues().asDiagonal() * S).trace() / var_x : 1.0;
  const Vec3 t = mu_y - scale * R * mu_x;

  AlignmentResult result{Sim3(SO3(R), t, scale), 0.0};
  double sum_sq = 0.0;
  for (size_t i = 0; i < src.size(); ++i) {
    sum_sq += (dst[i] - result.T_dst_src * src[i]).squaredNorm();
  }
  result.rmse = std::sqrt(sum_sq / n);
  return result;
}

}  // namespace hsdslam::geometry
