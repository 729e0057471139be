#include "dense/frame_to_model_tracker.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <vector>

#include <Eigen/Cholesky>
#include <Eigen/Dense>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_reduce.h>

namespace hsdslam::dense {
namespace {

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
constexpr int kLevels = 3;
constexpr double kDegToRad = 3.14159265358979323846 / 180.0;
using Mat6 = Eigen::Matrix<double, 6, 6>;

struct Level {
  geometry::PinholeCamera camera;
  cv::Mat live_vertex, live_normal, live_intensity;
  cv::Mat model_vertex, model_normal, model_intensity, model_gx, model_gy;
};

// Sums of one Gauss-Newton evaluation; combined in a fixed order for determinism.
struct Accum {
  Mat6 H = Mat6::Zero();
  Vec6 g = Vec6::Zero();
  double icp_sq = 0.0, rgb_sq = 0.0, cost = 0.0;
  int n_icp = 0, n_rgb = 0;
  void Add(const Accum& o) {
    H += o.H;
    g += o.g;
    icp_sq += o.icp_sq;
    rgb_sq += o.rgb_sq;
    cost += o.cost;
    n_icp += o.n_icp;
    n_rgb += o.n_rgb;
  }
};

bool Valid(const cv::Vec3f& v) { return !std::isnan(v[2]); }
Eigen::Vector3d ToEigen(const cv::Vec3f& v) { return {v[0], v[1], v[2]}; }

// Bilinear sample; NaN outside or when a tap is NaN.
float Sample(const cv::Mat& img, double x, double y) {
  if (!(x >= 0.0 && y >= 0.0 && x <= img.cols - 1.0 && y <= img.rows - 1.0)) return kNaN;
  const int x0 = std::min(static_cast<int>(x), img.cols - 2);
  const int y0 = std::min(static_cast<int>(y), img.rows - 2);
  const float ax = static_cast<float>(x - x0), ay = static_cast<float>(y - y0);
  const float* r0 = img.ptr<float>(y0);
  const float* r1 = img.ptr<float>(y0 + 1);
  return (1 - ay) * ((1 - ax) * r0[x0] + ax * r0[x0 + 1]) +
         ay * ((1 - ax) * r1[x0] + ax * r1[x0 + 1]);
}

// Photometric residual and Jacobian for a point p already in the model camera frame.
bool PhotometricAt(const Eigen::Vector3d& p, double i_live, const cv::Mat& I, const cv::Mat& gx,
                   const cv::Mat& gy, const geometry::PinholeCamera& camera, double* r, Vec6* J) {
  if (!(p.z() > 1e-6)) return false;
  const double iz = 1.0 / p.z();
  const double x = camera.fx() * p.x() * iz + camera.cx();
  const double y = camera.fy() * p.y() * iz + camera.cy();
  const float i_model = Sample(I, x, y);
  if (std::isnan(i_model)) return false;
  *r = i_model - i_live;
  if (J != nullptr) {
    const float dx = Sample(gx, x, y), dy = Sample(gy, x, y);
    if (std::isnan(dx) || std::isnan(dy)) return false;
    const double ax = dx * camera.fx() * iz, ay = dy * camera.fy() * iz;
    const Eigen::Vector3d a(ax, ay, -(ax * p.x() + ay * p.y()) * iz);  // dr/dp
    J->head<3>() = a;
    J->tail<3>() = p.cross(a);
  }
  return true;
}

// Nearest pixel, or false outside.
bool NearestPixel(const Eigen::Vector3d& p, const geometry::PinholeCamera& cam, int* u, int* v) {
  const double x = cam.fx() * p.x() / p.z() + cam.cx() + 0.5;
  const double y = cam.fy() * p.y() / p.z() + cam.cy() + 0.5;
  if (!(x >= 0.0 && y >= 0.0 && x < cam.width() && y < cam.height())) return false;
  *u = static_cast<int>(x);
  *v = static_cast<int>(y);
  return true;
}

geometry::PinholeCamera Half(const geometry::PinholeCamera& c) {
  // 2x2 averaging: level pixel x covers level-0 pixels 2x, 2x+1 (centre 2x + 0.5).
  return geometry::PinholeCamera(c.width() / 2, c.height() / 2, c.fx() / 2, c.fy() / 2,
                                 (c.cx() - 0.5) / 2, (c.cy() - 0.5) / 2);
}

// Mean of the valid (positive) depths of each 2x2 block that agree with the block's nearest.
cv::Mat HalveDepth(const cv::Mat& d) {
  cv::Mat out(d.rows / 2, d.cols / 2, CV_32F);
  for (int y = 0; y < out.rows; ++y) {
    for (int x = 0; x < out.cols; ++x) {
      float vals[4] = {d.at<float>(2 * y, 2 * x), d.at<float>(2 * y, 2 * x + 1),
                       d.at<float>(2 * y + 1, 2 * x), d.at<float>(2 * y + 1, 2 * x + 1)};
      float near = std::numeric_limits<float>::max();
      for (float v : vals) {
        if (v > 0.0f) near = std::min(near, v);
      }
      float sum = 0.0f;
      int n = 0;
      for (float v : vals) {
        if (v > 0.0f && v - near < std::max(0.09f, 0.03f * near)) {
          sum += v;
          ++n;
        }
      }
      out.at<float>(y, x) = n > 0 ? sum / n : 0.0f;
    }
  }
  return out;
}

// Mean of the non-NaN values of each 2x2 block.
cv::Mat HalveNanMean(const cv::Mat& img) {
  cv::Mat out(img.rows / 2, img.cols / 2, CV_32F);
  for (int y = 0; y < out.rows; ++y) {
    for (int x = 0; x < out.cols; ++x) {
      float sum = 0.0f;
      int n = 0;
      for (int k = 0; k < 4; ++k) {
        const float v = img.at<float>(2 * y + k / 2, 2 * x + k % 2);
        if (!std::isnan(v)) {
          sum += v;
          ++n;
        }
      }
      out.at<float>(y, x) = n > 0 ? sum / n : kNaN;
    }
  }
  return out;
}

// Model vertices in pixel-aligned pairs with the normals: pick both from the same tap.
void HalveModel(const cv::Mat& vertex, const cv::Mat& normal, cv::Mat* v_out, cv::Mat* n_out) {
  *v_out = cv::Mat(vertex.rows / 2, vertex.cols / 2, CV_32FC3, cv::Scalar::all(kNaN));
  *n_out = cv::Mat(vertex.rows / 2, vertex.cols / 2, CV_32FC3, cv::Scalar::all(kNaN));
  for (int y = 0; y < v_out->rows; ++y) {
    for (int x = 0; x < v_out->cols; ++x) {
      for (int k = 0; k < 4; ++k) {
        const int yy = 2 * y + k / 2, xx = 2 * x + k % 2;
        if (Valid(vertex.at<cv::Vec3f>(yy, xx)) && Valid(normal.at<cv::Vec3f>(yy, xx))) {
          v_out->at<cv::Vec3f>(y, x) = vertex.at<cv::Vec3f>(yy, xx);
          n_out->at<cv::Vec3f>(y, x) = normal.at<cv::Vec3f>(yy, xx);
          break;
        }
      }
    }
  }
}

double Huber(double r, double delta, double* weight) {
  const double a = std::abs(r);
  if (a <= delta) {
    *weight = 1.0;
    return r * r;
  }
  *weight = delta / a;
  return 2.0 * delta * a - delta * delta;
}

}  // namespace

void TrackerOptions::Check() const {
  for (int it : iterations) {
    if (it < 0 || it > 100) {
      throw std::invalid_argument("TrackerOptions: iterations per level must be in 0..100");
    }
  }
  if (iterations[0] < 1) {
    throw std::invalid_argument("TrackerOptions: level 0 needs at least one iteration");
  }
  if (!(icp_max_dist_m > 0.0f) || icp_max_dist_rel < 0.0f) {
    throw std::invalid_argument("TrackerOptions: icp_max_dist_m > 0 and _rel >= 0 required");
  }
  if (!(icp_max_angle_deg > 0.0f) || icp_max_angle_deg >= 90.0f) {
    throw std::invalid_argument("TrackerOptions: icp_max_angle_deg must be in (0, 90)");
  }
  if (w_rgb < 0.0f || !(rgb_huber > 0.0f) || !(rgb_max_depth_diff_m > 0.0f)) {
    throw std::invalid_argument(
        "TrackerOptions: w_rgb >= 0, rgb_huber > 0, rgb_max_depth_diff_m > 0 required");
  }
  if (!(min_inlier_fraction >= 0.0f && min_inlier_fraction < 1.0f)) {
    throw std::invalid_argument("TrackerOptions: min_inlier_fraction must be in [0, 1)");
  }
  if (!(max_icp_rms_m > 0.0f) || !(max_cov_diag > 0.0) || !(max_translation_jump_m > 0.0f) ||
      !(max_rotation_jump_deg > 0.0f)) {
    throw std::invalid_argument("TrackerOptions: failure thresholds must be positive");
  }
}

double IcpResidual(const geometry::SE3& T_model_live, const Eigen::Vector3d& v_live,
                   const Eigen::Vector3d& v_model, const Eigen::Vector3d& n_model, Vec6* J) {
  const Eigen::Vector3d p = T_model_live * v_live;
  if (J != nullptr) {
    J->head<3>() = n_model;
    J->tail<3>() = p.cross(n_model);
  }
  return n_model.dot(p - v_model);
}

bool PhotometricResidual(const geometry::SE3& T_model_live, const Eigen::Vector3d& v_live,
                         double i_live, const cv::Mat& model_intensity, const cv::Mat& gx,
                         const cv::Mat& gy, const geometry::PinholeCamera& camera, double* r,
                         Vec6* J) {
  return PhotometricAt(T_model_live * v_live, i_live, model_intensity, gx, gy, camera, r, J);
}

void ImageGradients(const cv::Mat& I, cv::Mat* gx, cv::Mat* gy) {
  *gx = cv::Mat(I.rows, I.cols, CV_32F, cv::Scalar(kNaN));
  *gy = cv::Mat(I.rows, I.cols, CV_32F, cv::Scalar(kNaN));
  tbb::parallel_for(1, std::max(1, I.rows - 1), [&](int y) {
    const float* a = I.ptr<float>(y - 1);
    const float* b = I.ptr<float>(y);
    const float* c = I.ptr<float>(y + 1);
    for (int x = 1; x < I.cols - 1; ++x) {
      // NaN taps propagate, which is the intent: no gradient across holes.
      gx->at<float>(y, x) = ((a[x + 1] - a[x - 1]) + 2 * (b[x + 1] - b[x - 1]) +
                             (c[x + 1] - c[x - 1])) / 8.0f;
      gy->at<float>(y, x) = ((c[x - 1] - a[x - 1]) + 2 * (c[x] - a[x]) + (c[x + 1] - a[x + 1])) /
                            8.0f;
    }
  });
}

FrameToModelTracker::FrameToModelTracker(TrackerOptions options) : options_(options) {
  options_.Check();
}

TrackingResult FrameToModelTracker::Track(const InputFrame& live, const ModelPrediction& model,
                                          const geometry::SE3& T_world_model,
                                          const geometry::SE3& T_world_init,
                                          const geometry::PinholeCamera& camera) const {
  const TrackerOptions& o = options_;
  TrackingResult result;
  result.T_world_cam = T_world_init;
  const int W = camera.width(), H = camera.height();
  if (live.depth.cols != W || live.depth.rows != H || model.width != W || model.height != H) {
    result.failure = "frame, model and camera sizes differ";
    return result;
  }
  const int min_inliers = static_cast<int>(o.min_inlier_fraction * W * H);
  if (static_cast<int>(live.valid_pixels) < std::max(min_inliers, 6)) {
    result.failure = "too few valid depth pixels (" + std::to_string(live.valid_pixels) + ")";
    return result;
  }
  const size_t model_pixels = model.ValidPixels();
  if (static_cast<int>(model_pixels) < std::max(min_inliers, 6)) {
    result.failure = "model prediction too sparse (" + std::to_string(model_pixels) + " pixels)";
    return result;
  }

  // Pyramids.
  std::array<Level, kLevels> levels;
  levels[0].camera = camera;
  levels[0].live_vertex = o.filtered_live_vertices ? live.vertex_filtered : live.vertex;
  levels[0].live_normal = live.normal;
  levels[0].live_intensity = live.intensity;
  levels[0].model_vertex = model.vertex;
  levels[0].model_normal = model.normal;
  levels[0].model_intensity = model.intensity;
  cv::Mat depth_f = live.depth_filtered, depth_raw = live.depth;
  for (int l = 1; l < kLevels; ++l) {
    Level& lv = levels[l];
    const Level& up = levels[l - 1];
    lv.camera = Half(up.camera);
    depth_f = HalveDepth(depth_f);
    ComputeVertexNormalMaps(depth_f, lv.camera, &lv.live_vertex, &lv.live_normal);
    if (!o.filtered_live_vertices) {
      depth_raw = HalveDepth(depth_raw);
      cv::Mat unused;
      ComputeVertexNormalMaps(depth_raw, lv.camera, &lv.live_vertex, &unused);
    }
    lv.live_intensity = HalveNanMean(up.live_intensity);
    HalveModel(up.model_vertex, up.model_normal, &lv.model_vertex, &lv.model_normal);
    lv.model_intensity = HalveNanMean(up.model_intensity);
  }
  for (Level& lv : levels) ImageGradients(lv.model_intensity, &lv.model_gx, &lv.model_gy);

  const double cos_gate = std::cos(o.icp_max_angle_deg * kDegToRad);
  auto evaluate = [&](const Level& lv, const geometry::SE3& T) {
    const Eigen::Matrix3d R = T.RotationMatrix();
    const Eigen::Vector3d t = T.Translation();
    const geometry::PinholeCamera& cam = lv.camera;
    const int w = cam.width(), h = cam.height();
    auto body = [&](const tbb::blocked_range<int>& rows, Accum acc) {
      Vec6 J;
      for (int v = rows.begin(); v < rows.end(); ++v) {
        const cv::Vec3f* vl_row = lv.live_vertex.ptr<cv::Vec3f>(v);
        const cv::Vec3f* nl_row = lv.live_normal.ptr<cv::Vec3f>(v);
        const float* il_row = lv.live_intensity.ptr<float>(v);
        for (int u = 0; u < w; ++u) {
          const cv::Vec3f& vl = vl_row[u];
          if (!Valid(vl)) continue;
          const Eigen::Vector3d p = R * ToEigen(vl) + t;
          if (!(p.z() > 0.0)) continue;
          int um = 0, vm = 0;
          if (!NearestPixel(p, cam, &um, &vm)) continue;
          const cv::Vec3f& vmod = lv.model_vertex.at<cv::Vec3f>(vm, um);
          if (!Valid(vmod)) continue;
          const Eigen::Vector3d v_model = ToEigen(vmod);
          // ICP row: r = n_m . (p - v_m), J = [n_m; p x n_m] (see IcpResidual).
          const cv::Vec3f& nmod = lv.model_normal.at<cv::Vec3f>(vm, um);
          if (Valid(nl_row[u]) && Valid(nmod)) {
            const Eigen::Vector3d n_model = ToEigen(nmod);
            const double gate = std::max<double>(o.icp_max_dist_m, o.icp_max_dist_rel * p.z());
            if ((p - v_model).squaredNorm() <= gate * gate &&
                (R * ToEigen(nl_row[u])).dot(n_model) >= cos_gate) {
              J.head<3>() = n_model;
              J.tail<3>() = p.cross(n_model);
              const double r = n_model.dot(p - v_model);
              acc.H.selfadjointView<Eigen::Upper>().rankUpdate(J, 1.0);
              acc.g.noalias() += J * r;
              acc.icp_sq += r * r;
              acc.cost += r * r;
              ++acc.n_icp;
            }
          }
          // Photometric row.
          if (o.w_rgb > 0.0f && std::abs(p.z() - v_model.z()) <= o.rgb_max_depth_diff_m) {
            double r = 0.0;
            if (PhotometricAt(p, il_row[u], lv.model_intensity, lv.model_gx, lv.model_gy, cam,
                              &r, &J)) {
              double wgt = 1.0;
              acc.cost += o.w_rgb * Huber(r, o.rgb_huber, &wgt);
              const double s = o.w_rgb * wgt;
              acc.H.selfadjointView<Eigen::Upper>().rankUpdate(J, s);
              acc.g.noalias() += s * J * r;
              acc.rgb_sq += r * r;
              ++acc.n_rgb;
            }
          }
        }
      }
      return acc;
    };
    // Fixed grain + deterministic reduce: the summation order never depends on scheduling.
    return tbb::parallel_deterministic_reduce(
        tbb::blocked_range<int>(0, h, 8), Accum{}, body,
        [](Accum a, const Accum& b) {
          a.Add(b);
          return a;
        });
  };

  const geometry::SE3 T_model_init = T_world_model.Inverse() * T_world_init;
  geometry::SE3 T = T_model_init;

  if (o.rotation_prealign && o.w_rgb > 0.0f) {
    // Rotation-only photometric alignment at the coarsest level, treating points as at infinity
    // (the homography K R K^-1), against the model's predicted intensity.
    const Level& lv = levels[kLevels - 1];
    const geometry::PinholeCamera& cam = lv.camera;
    auto rot_eval = [&](const geometry::SO3& Rot, Eigen::Matrix3d* Hr, Eigen::Vector3d* gr) {
      double cost = 0.0;
      int n = 0;
      Hr->setZero();
      gr->setZero();
      const geometry::SE3 Tr(Rot, geometry::Vec3::Zero());
      Vec6 J;
      for (int v = 0; v < cam.height(); ++v) {
        for (int u = 0; u < cam.width(); ++u) {
          const Eigen::Vector3d d((u - cam.cx()) / cam.fx(), (v - cam.cy()) / cam.fy(), 1.0);
          double r = 0.0;
          if (!PhotometricResidual(Tr, d, lv.live_intensity.at<float>(v, u), lv.model_intensity,
                                   lv.model_gx, lv.model_gy, cam, &r, &J)) {
            continue;
          }
          double wgt = 1.0;
          cost += Huber(r, o.rgb_huber, &wgt);
          const Eigen::Vector3d Jw = J.tail<3>();
          *Hr += wgt * Jw * Jw.transpose();
          *gr += wgt * Jw * r;
          ++n;
        }
      }
      return n > 0 ? cost / n : std::numeric_limits<double>::infinity();
    };
    geometry::SO3 Rot = T.Rotation();
    Eigen::Matrix3d Hr;
    Eigen::Vector3d gr;
    double cost = rot_eval(Rot, &Hr, &gr);
    for (int it = 0; it < 10 && std::isfinite(cost); ++it) {
      const Eigen::Vector3d dw = Hr.ldlt().solve(-gr);
      if (!dw.allFinite()) break;
      const geometry::SO3 cand = geometry::SO3::Exp(dw) * Rot;
      Eigen::Matrix3d Hc;
      Eigen::Vector3d gc;
      const double c = rot_eval(cand, &Hc, &gc);
      if (!(c < cost)) break;  // revert: keep the last better rotation
      Rot = cand;
      cost = c;
      Hr = Hc;
      gr = gc;
    }
    T = geometry::SE3(Rot, T.Translation());
  }

  for (int l = kLevels - 1; l >= 0; --l) {
    for (int it = 0; it < o.iterations[l]; ++it) {
      const Accum acc = evaluate(levels[l], T);
      if (acc.n_icp + acc.n_rgb < 6) break;
      const Mat6 Hf = acc.H.selfadjointView<Eigen::Upper>();
      const Vec6 xi = Hf.ldlt().solve(-acc.g);
      if (!xi.allFinite()) break;
      T = geometry::SE3::Exp(xi) * T;
    }
  }

  const Accum final_acc = evaluate(levels[0], T);
  result.icp_inliers = final_acc.n_icp;
  result.rgb_inliers = final_acc.n_rgb;
  result.icp_rms = final_acc.n_icp > 0 ? std::sqrt(final_acc.icp_sq / final_acc.n_icp) : 0.0;
  result.rgb_rms = final_acc.n_rgb > 0 ? std::sqrt(final_acc.rgb_sq / final_acc.n_rgb) : 0.0;
  const Mat6 H_final = final_acc.H.selfadjointView<Eigen::Upper>();
  Eigen::LDLT<Mat6> ldlt(H_final);
  const Mat6 cov = ldlt.solve(Mat6::Identity());
  result.max_cov_diag = cov.allFinite() ? cov.diagonal().maxCoeff()
                                        : std::numeric_limits<double>::infinity();
  const geometry::SE3 jump = T_model_init.Inverse() * T;
  const geometry::SE3 T_world_cam = T_world_model * T;

  if (final_acc.n_icp < std::max(min_inliers, 6)) {
    result.failure = "too few ICP inliers (" + std::to_string(final_acc.n_icp) + " < " +
                     std::to_string(min_inliers) + ")";
  } else if (!(result.icp_rms <= o.max_icp_rms_m)) {
    result.failure = "ICP RMS residual too large (" + std::to_string(result.icp_rms) + " m)";
  } else if (!(result.max_cov_diag <= o.max_cov_diag) || ldlt.info() != Eigen::Success) {
    result.failure = "pose poorly constrained (covariance " + std::to_string(result.max_cov_diag) +
                     ")";
  } else if (!(jump.Translation().norm() <= o.max_translation_jump_m) ||
             !(jump.Rotation().AngleRad() <= o.max_rotation_jump_deg * kDegToRad)) {
    result.failure = "pose jumped too far from the initial guess";
  } else if (!T_world_cam.Matrix().allFinite()) {
    result.failure = "non-finite pose";
  }
  result.ok = result.failure.empty();
  if (result.ok) result.T_world_cam = T_world_cam;
  return result;
}

}  // namespace hsdslam::dense
