#include "dense/frame_to_model_tracker.h"

#include <tbb/parallel_for.h>

#include <Eigen/Cholesky>
#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <vector>

namespace hsdslam::dense {
namespace {

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
constexpr int kLevels = 3;
constexpr double kDegToRad = 3.14159265358979323846 / 180.0;

struct Level {
  geometry::PinholeCamera camera;
  cv::Mat live_vertex, live_normal, live_intensity;
  cv::Mat model_vertex, model_normal, model_intensity, model_gx, model_gy;
};

// Model intensity and its gradients interleaved: one bilinear fetch serves all three. Any NaN
// means no sample.
struct PhotoTap {
  float i, gx, gy;
};

// Plain views of one level's maps for the Gauss-Newton inner loop (all continuous CV_32F).
struct LevelView {
  int w = 0, h = 0;
  const float* live_vertex = nullptr;  // 3 per pixel
  const float* live_normal = nullptr;  // 3 per pixel
  const float* live_intensity = nullptr;
  const float* model_vertex = nullptr;  // 3 per pixel
  const float* model_normal = nullptr;  // 3 per pixel
  std::vector<PhotoTap> photo;          // w * h
};

// Sums of one Gauss-Newton evaluation: the upper triangle of J^T W J, J^T W r and statistics.
struct Accum {
  std::array<double, 21> H{};
  std::array<double, 6> g{};
  double icp_sq = 0.0, icp_wsq = 0.0, rgb_sq = 0.0, cost = 0.0;
  int n_icp = 0, n_rgb = 0, n_live = 0;
  // Adds the partial sums of one image row: rows(0:6, 0:6) = J^T W J, rows(0:6, 6) = J^T W r.
  void AddRows(const Eigen::Matrix<float, 8, 8>& rows) {
    int k = 0;
    for (int i = 0; i < 6; ++i) {
      for (int j = i; j < 6; ++j) H[k++] += rows(i, j);
      g[i] += rows(i, 6);
    }
  }
  void Add(const Accum& o) {
    for (int k = 0; k < 21; ++k) H[k] += o.H[k];
    for (int k = 0; k < 6; ++k) g[k] += o.g[k];
    icp_sq += o.icp_sq;
    icp_wsq += o.icp_wsq;
    rgb_sq += o.rgb_sq;
    cost += o.cost;
    n_icp += o.n_icp;
    n_rgb += o.n_rgb;
    n_live += o.n_live;
  }
  Mat6 Hessian() const {
    Mat6 M;
    int k = 0;
    for (int i = 0; i < 6; ++i) {
      for (int j = i; j < 6; ++j) M(i, j) = M(j, i) = H[k++];
    }
    return M;
  }
  Vec6 Gradient() const { return Vec6(g.data()); }
};

bool Valid(const cv::Vec3f& v) { return !std::isnan(v[2]); }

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
    const double pp[3] = {p.x(), p.y(), p.z()};
    PhotometricRow<double>(pp, dx, dy, camera.fx(), camera.fy(), J->data());
  }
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
  tbb::parallel_for(0, out.rows, [&](int y) {
    const float* r0 = d.ptr<float>(2 * y);
    const float* r1 = d.ptr<float>(2 * y + 1);
    float* o = out.ptr<float>(y);
    for (int x = 0; x < out.cols; ++x) {
      const float vals[4] = {r0[2 * x], r0[2 * x + 1], r1[2 * x], r1[2 * x + 1]};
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
      o[x] = n > 0 ? sum / n : 0.0f;
    }
  });
  return out;
}

// Mean of the non-NaN values of each 2x2 block.
cv::Mat HalveNanMean(const cv::Mat& img) {
  cv::Mat out(img.rows / 2, img.cols / 2, CV_32F);
  tbb::parallel_for(0, out.rows, [&](int y) {
    const float* rows[2] = {img.ptr<float>(2 * y), img.ptr<float>(2 * y + 1)};
    float* o = out.ptr<float>(y);
    for (int x = 0; x < out.cols; ++x) {
      float sum = 0.0f;
      int n = 0;
      for (int k = 0; k < 4; ++k) {
        const float v = rows[k / 2][2 * x + k % 2];
        if (!std::isnan(v)) {
          sum += v;
          ++n;
        }
      }
      o[x] = n > 0 ? sum / n : kNaN;
    }
  });
  return out;
}

// Model vertices in pixel-aligned pairs with the normals: pick both from the same tap.
void HalveModel(const cv::Mat& vertex, const cv::Mat& normal, cv::Mat* v_out, cv::Mat* n_out) {
  *v_out = cv::Mat(vertex.rows / 2, vertex.cols / 2, CV_32FC3, cv::Scalar::all(kNaN));
  *n_out = cv::Mat(vertex.rows / 2, vertex.cols / 2, CV_32FC3, cv::Scalar::all(kNaN));
  tbb::parallel_for(0, v_out->rows, [&](int y) {
    cv::Vec3f* vo = v_out->ptr<cv::Vec3f>(y);
    cv::Vec3f* no = n_out->ptr<cv::Vec3f>(y);
    for (int x = 0; x < v_out->cols; ++x) {
      for (int k = 0; k < 4; ++k) {
        const int yy = 2 * y + k / 2, xx = 2 * x + k % 2;
        const cv::Vec3f& vi = vertex.ptr<cv::Vec3f>(yy)[xx];
        const cv::Vec3f& ni = normal.ptr<cv::Vec3f>(yy)[xx];
        if (Valid(vi) && Valid(ni)) {
          vo[x] = vi;
          no[x] = ni;
          break;
        }
      }
    }
  });
}

cv::Mat Continuous(const cv::Mat& m) { return m.isContinuous() ? m : m.clone(); }

LevelView View(Level& lv) {
  for (cv::Mat* m :
       {&lv.live_vertex, &lv.live_normal, &lv.live_intensity, &lv.model_vertex, &lv.model_normal}) {
    *m = Continuous(*m);
  }
  LevelView p;
  p.w = lv.camera.width();
  p.h = lv.camera.height();
  p.live_vertex = lv.live_vertex.ptr<float>();
  p.live_normal = lv.live_normal.ptr<float>();
  p.live_intensity = lv.live_intensity.ptr<float>();
  p.model_vertex = lv.model_vertex.ptr<float>();
  p.model_normal = lv.model_normal.ptr<float>();
  p.photo.resize(static_cast<size_t>(p.w) * p.h);
  tbb::parallel_for(0, p.h, [&](int y) {
    const float* mi_row = lv.model_intensity.ptr<float>(y);
    const float* gx_row = lv.model_gx.ptr<float>(y);
    const float* gy_row = lv.model_gy.ptr<float>(y);
    PhotoTap* out = p.photo.data() + static_cast<size_t>(y) * p.w;
    for (int x = 0; x < p.w; ++x) out[x] = {mi_row[x], gx_row[x], gy_row[x]};
  });
  return p;
}

}  // namespace

std::string TrackingFailureName(TrackingFailure f) {
  switch (f) {
    case TrackingFailure::kNone:
      return "none";
    case TrackingFailure::kBadInput:
      return "bad-input";
    case TrackingFailure::kSparseModel:
      return "sparse-model";
    case TrackingFailure::kFewInliers:
      return "few-inliers";
    case TrackingFailure::kLargeResidual:
      return "large-residual";
    case TrackingFailure::kPoorlyConstrained:
      return "poorly-constrained";
    case TrackingFailure::kJump:
      return "jump";
    case TrackingFailure::kNonFinite:
      return "non-finite";
    case TrackingFailure::kCostNotLower:
      return "cost-not-lower";
  }
  return "unknown";
}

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
  noise.Check();
  if (!(icp_huber_sigma >= 0.0f)) {
    throw std::invalid_argument("TrackerOptions: icp_huber_sigma must be >= 0");
  }
  if (w_rgb < 0.0f || !(rgb_huber > 0.0f) || !(rgb_max_depth_diff_m > 0.0f)) {
    throw std::invalid_argument(
        "TrackerOptions: w_rgb >= 0, rgb_huber > 0, rgb_max_depth_diff_m > 0 required");
  }
  if (!(min_inlier_fraction >= 0.0f && min_inlier_fraction < 1.0f) ||
      !(min_inlier_share >= 0.0f && min_inlier_share < 1.0f)) {
    throw std::invalid_argument(
        "TrackerOptions: min_inlier_fraction and min_inlier_share must be in [0, 1)");
  }
  if (!(convergence_eps >= 0.0)) {
    throw std::invalid_argument("TrackerOptions: convergence_eps must be >= 0");
  }
  if (!(max_icp_rms_sigma > 0.0f) || !(max_cov_diag > 0.0) || !(max_translation_jump_m > 0.0f) ||
      !(max_rotation_jump_deg > 0.0f)) {
    throw std::invalid_argument("TrackerOptions: failure thresholds must be positive");
  }
  if (!(min_relative_information >= 0.0) || !(min_relative_information < 1.0)) {
    throw std::invalid_argument("TrackerOptions: min_relative_information must be in [0, 1)");
  }
  if (!(early_refusal_cov_factor == 0.0 || early_refusal_cov_factor >= 1.0) ||
      !(early_refusal_jump_factor == 0.0 || early_refusal_jump_factor >= 1.0)) {
    throw std::invalid_argument("TrackerOptions: the early refusal factors must be 0 or >= 1");
  }
}

Vec6 RangeScaling(const Mat6& H) {
  const double tt = H.topLeftCorner<3, 3>().trace(), rr = H.bottomRightCorner<3, 3>().trace();
  if (!(tt > 0.0) || !(rr > 0.0) || !std::isfinite(tt) || !std::isfinite(rr)) {
    return Vec6::Constant(std::numeric_limits<double>::quiet_NaN());
  }
  const double r = std::sqrt(rr / tt);
  Vec6 s;
  s << 1.0, 1.0, 1.0, 1.0 / r, 1.0 / r, 1.0 / r;
  return s;
}

double RelativeInformation(const Mat6& H) {
  const Vec6 s = RangeScaling(H);
  if (!s.allFinite() || !H.allFinite()) return 0.0;
  const Eigen::SelfAdjointEigenSolver<Mat6> eig(s.asDiagonal() * H * s.asDiagonal());
  if (eig.info() != Eigen::Success || !(eig.eigenvalues()[5] > 0.0)) return 0.0;
  return std::max(0.0, eig.eigenvalues()[0]) / eig.eigenvalues()[5];
}

double IcpResidual(const geometry::SE3& T_model_live, const Eigen::Vector3d& v_live,
                   const Eigen::Vector3d& v_model, const Eigen::Vector3d& n_model, Vec6* J) {
  const Eigen::Vector3d p = T_model_live * v_live;
  Vec6 J_local;
  return IcpRow<double>(p.data(), v_model.data(), n_model.data(),
                        J != nullptr ? J->data() : J_local.data());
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
      gx->at<float>(y, x) =
          ((a[x + 1] - a[x - 1]) + 2 * (b[x + 1] - b[x - 1]) + (c[x + 1] - c[x - 1])) / 8.0f;
      gy->at<float>(y, x) =
          ((c[x - 1] - a[x - 1]) + 2 * (c[x] - a[x]) + (c[x + 1] - a[x + 1])) / 8.0f;
    }
  });
}

namespace {

// Both sides of one alignment as image pyramids, with the plain views of the inner loop.
struct Pyramid {
  std::array<Level, kLevels> levels;
  std::array<LevelView, kLevels> views;
  int num_levels = kLevels;
};

void BuildPyramid(const InputFrame& live, const ModelPrediction& model,
                  const geometry::PinholeCamera& camera, const TrackerOptions& o, int num_levels,
                  Pyramid* pyr) {
  pyr->num_levels = num_levels;
  auto& levels = pyr->levels;
  levels[0].camera = camera;
  levels[0].live_vertex = o.filtered_live_vertices ? live.vertex_filtered : live.vertex;
  levels[0].live_normal = live.normal;
  levels[0].live_intensity = live.intensity;
  levels[0].model_vertex = model.vertex;
  levels[0].model_normal = model.normal;
  levels[0].model_intensity = model.intensity;
  cv::Mat depth_f = live.depth_filtered, depth_raw = live.depth;
  for (int l = 1; l < num_levels; ++l) {
    Level& lv = levels[l];
    const Level& up = levels[l - 1];
    lv.camera = Half(up.camera);
    depth_f = HalveDepth(depth_f);
    ComputeVertexNormalMaps(depth_f, lv.camera, &lv.live_vertex, &lv.live_normal);
    if (!o.filtered_live_vertices) {
      depth_raw = HalveDepth(depth_raw);
      ComputeVertexMap(depth_raw, lv.camera, &lv.live_vertex);
    }
    lv.live_intensity = HalveNanMean(up.live_intensity);
    HalveModel(up.model_vertex, up.model_normal, &lv.model_vertex, &lv.model_normal);
    lv.model_intensity = HalveNanMean(up.model_intensity);
  }
  for (int l = 0; l < num_levels; ++l) {
    ImageGradients(levels[l].model_intensity, &levels[l].model_gx, &levels[l].model_gy);
    pyr->views[l] = View(levels[l]);
  }
}

// Per-pixel constants of one evaluation.
struct EvalConstants {
  Eigen::Matrix3f R;
  Eigen::Vector3f t;
  float fx, fy, cx, cy, fw, fh;
  int w, h;
  bool use_rgb, robust;
  float icp_huber, icp_cap_scale, rgb_cap;
};

// One image row of the joint cost: the rows of J^T W J / J^T W r into `rows`, statistics and the
// truncated cost into `acc` (see TrackingCost). Uses IcpRow / PhotometricRow / HuberCost.
void EvaluateRow(const LevelView& pl, const EvalConstants& k, const TrackerOptions& o, int v,
                 Eigen::Matrix<float, 8, 8>* rows, Accum* acc) {
  const float cos_gate = static_cast<float>(std::cos(o.icp_max_angle_deg * kDegToRad));
  const float w_rgb = o.w_rgb, rgb_huber = o.rgb_huber;
  Eigen::Matrix<float, 8, 1> a;
  a[7] = 0.0f;
  double cost = 0.0;
  const size_t row = static_cast<size_t>(v) * k.w;
  for (int u = 0; u < k.w; ++u) {
    const float* lv = pl.live_vertex + 3 * (row + u);
    if (std::isnan(lv[2])) continue;
    const float* ln = pl.live_normal + 3 * (row + u);
    const bool icp_candidate = !std::isnan(ln[2]);
    const float inv_sigma = k.robust ? 1.0f / o.noise.SigmaF(lv[2]) : 1.0f;
    // Truncated cost: what an unmatched candidate costs (a residual at the gate).
    float icp_cap = 0.0f, rgb_cap = 0.0f, wgt = 1.0f;
    if (icp_candidate) {
      ++acc->n_live;
      const float gate = std::max(o.icp_max_dist_m, o.icp_max_dist_rel * lv[2]);
      icp_cap = HuberCost(gate * inv_sigma * k.icp_cap_scale, k.icp_huber, &wgt);
    }
    if (k.use_rgb) rgb_cap = w_rgb * HuberCost(k.rgb_cap, rgb_huber, &wgt);
    const Eigen::Vector3f pe = k.R * Eigen::Map<const Eigen::Vector3f>(lv) + k.t;
    const float p[3] = {pe.x(), pe.y(), pe.z()};
    float xf = -1.0f, yf = -1.0f;
    const float* mv = nullptr;
    const float* mn = nullptr;
    if (p[2] > 1e-6f) {
      xf = k.fx * p[0] / p[2] + k.cx;
      yf = k.fy * p[1] / p[2] + k.cy;
      // Projective association: the nearest model pixel.
      const float xn = xf + 0.5f, yn = yf + 0.5f;
      if (xn >= 0.0f && yn >= 0.0f && xn < k.fw && yn < k.fh) {
        const size_t mi =
            3 * (static_cast<size_t>(static_cast<int>(yn)) * k.w + static_cast<int>(xn));
        if (!std::isnan(pl.model_vertex[mi + 2])) {
          mv = pl.model_vertex + mi;
          mn = pl.model_normal + mi;
        }
      }
    }
    bool icp_used = false;
    if (icp_candidate && mv != nullptr && !std::isnan(mn[2])) {
      const float dx = p[0] - mv[0], dy = p[1] - mv[1], dz = p[2] - mv[2];
      const float gate = std::max(o.icp_max_dist_m, o.icp_max_dist_rel * lv[2]);
      const Eigen::Vector3f n_live = k.R * Eigen::Map<const Eigen::Vector3f>(ln);
      if (dx * dx + dy * dy + dz * dz <= gate * gate &&
          n_live.dot(Eigen::Map<const Eigen::Vector3f>(mn)) >= cos_gate) {
        float J[6];
        const float r = IcpRow<float>(p, mv, mn, J);
        const float rw = r * inv_sigma;  // whitened by the live point's sigma(z)
        const float rho = HuberCost(rw, k.icp_huber, &wgt);
        for (int i = 0; i < 6; ++i) a[i] = J[i] * inv_sigma;
        a[6] = rw;
        rows->noalias() += (wgt * a) * a.transpose();
        cost += std::min(rho, icp_cap);
        acc->icp_sq += static_cast<double>(r) * r;
        acc->icp_wsq += static_cast<double>(rw) * rw;
        ++acc->n_icp;
        icp_used = true;
      }
    }
    if (icp_candidate && !icp_used) cost += icp_cap;
    if (!k.use_rgb) continue;
    bool rgb_used = false;
    // Photometric row: one bilinear fetch of I, gx, gy (see PhotometricResidual).
    if (mv != nullptr && std::abs(p[2] - mv[2]) <= o.rgb_max_depth_diff_m && xf >= 0.0f &&
        yf >= 0.0f && xf <= k.fw - 1.0f && yf <= k.fh - 1.0f) {
      const int x0 = std::min(static_cast<int>(xf), k.w - 2);
      const int y0 = std::min(static_cast<int>(yf), k.h - 2);
      const float ax = xf - static_cast<float>(x0), ay = yf - static_cast<float>(y0);
      const PhotoTap* t0 = pl.photo.data() + static_cast<size_t>(y0) * k.w + x0;
      const PhotoTap* t1 = t0 + k.w;
      const float w00 = (1 - ay) * (1 - ax), w01 = (1 - ay) * ax;
      const float w10 = ay * (1 - ax), w11 = ay * ax;
      const float im = w00 * t0[0].i + w01 * t0[1].i + w10 * t1[0].i + w11 * t1[1].i;
      const float gx = w00 * t0[0].gx + w01 * t0[1].gx + w10 * t1[0].gx + w11 * t1[1].gx;
      const float gy = w00 * t0[0].gy + w01 * t0[1].gy + w10 * t1[0].gy + w11 * t1[1].gy;
      // NaN taps propagate through the weights (even zero ones): no sample across holes.
      if (!std::isnan(im) && !std::isnan(gx) && !std::isnan(gy)) {
        const float r = im - pl.live_intensity[row + u];
        float J[6];
        PhotometricRow<float>(p, gx, gy, k.fx, k.fy, J);
        for (int i = 0; i < 6; ++i) a[i] = J[i];
        a[6] = r;
        const float rho = w_rgb * HuberCost(r, rgb_huber, &wgt);
        rows->noalias() += (w_rgb * wgt * a) * a.transpose();
        cost += std::min(rho, rgb_cap);
        acc->rgb_sq += static_cast<double>(r) * r;
        ++acc->n_rgb;
        rgb_used = true;
      }
    }
    if (!rgb_used) cost += rgb_cap;
  }
  acc->cost += cost;
}

// Rows per reduction chunk: fixed, so that the summation order never depends on scheduling.
constexpr int kChunkRows = 8;

// The joint cost and its normal equations at level `l` and pose T (model <- live). `robust` off:
// plain, unwhitened least squares (the degeneracy check reads that information).
Accum EvaluateLevel(const Pyramid& pyr, int l, const geometry::SE3& T, const TrackerOptions& o,
                    bool robust, std::vector<Accum>* chunk_sums) {
  const LevelView& pl = pyr.views[l];
  const geometry::PinholeCamera& cam = pyr.levels[l].camera;
  EvalConstants k;
  // Single precision inside the loop: positions to ~1e-7 relative, far below the noise.
  k.R = T.RotationMatrix().cast<float>();
  k.t = T.Translation().cast<float>();
  k.fx = static_cast<float>(cam.fx());
  k.fy = static_cast<float>(cam.fy());
  k.cx = static_cast<float>(cam.cx());
  k.cy = static_cast<float>(cam.cy());
  k.w = pl.w;
  k.h = pl.h;
  k.fw = static_cast<float>(pl.w);
  k.fh = static_cast<float>(pl.h);
  k.use_rgb = o.w_rgb > 0.0f;
  k.robust = robust;
  k.icp_huber = robust ? o.icp_huber_sigma : 0.0f;  // 0 = plain least squares
  k.icp_cap_scale = 1.0f;
  k.rgb_cap = 3.0f * o.rgb_huber;  // an unsampled pixel counts as three Huber thresholds
  const int chunks = (k.h + kChunkRows - 1) / kChunkRows;
  chunk_sums->assign(chunks, Accum{});
  // Each chunk sums its own rows; the chunk sums are added in order below (deterministic).
  tbb::parallel_for(0, chunks, [&](int c) {
    Accum acc;
    // Rank-one updates of [J r 0]^T [J r 0] in single precision (vectorised), summed over one
    // image row at a time and then added in double.
    Eigen::Matrix<float, 8, 8> row_sum;
    for (int v = c * kChunkRows; v < std::min(k.h, (c + 1) * kChunkRows); ++v) {
      row_sum.setZero();
      EvaluateRow(pl, k, o, v, &row_sum, &acc);
      acc.AddRows(row_sum);
    }
    (*chunk_sums)[c] = acc;
  });
  Accum total;
  for (const Accum& a : *chunk_sums) total.Add(a);
  return total;
}

// Rotation-only photometric alignment at the coarsest level, treating points as at infinity
// (the homography K R K^-1), against the model's predicted intensity; returns the new rotation.
geometry::SO3 RotationPrealign(const Level& lv, const geometry::SO3& start,
                               const TrackerOptions& o) {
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
        cost += HuberCost(r, static_cast<double>(o.rgb_huber), &wgt);
        const Eigen::Vector3d Jw = J.tail<3>();
        *Hr += wgt * Jw * Jw.transpose();
        *gr += wgt * Jw * r;
        ++n;
      }
    }
    return n > 0 ? cost / n : std::numeric_limits<double>::infinity();
  };
  geometry::SO3 Rot = start;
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
  return Rot;
}

using Basis = Eigen::Matrix<double, 6, Eigen::Dynamic>;

// The directions a step may move (columns): all six, or with kKeepInitial the eigenvectors of
// S H S mapped back to xi = S xi' whose eigenvalue reaches max(s)^2 / max_cov_diag (so that the
// covariance within them meets the gate) and min_relative_information x the largest. S is the
// RangeScaling with the relative test, the identity without it (the plain Hessian's
// orthonormal eigenvectors).
Basis ConstrainedBasis(const TrackerOptions& o, const Mat6& H_plain) {
  if (o.degenerate_directions == DegenerateDirections::kReject) return Mat6::Identity();
  const bool relative = o.min_relative_information > 0.0;
  const Vec6 s = relative ? RangeScaling(H_plain) : Vec6::Ones();
  if (relative && (!s.allFinite() || !H_plain.allFinite())) return Basis(6, 0);
  const Eigen::SelfAdjointEigenSolver<Mat6> eig(s.asDiagonal() * H_plain * s.asDiagonal());
  if (eig.info() != Eigen::Success) return Basis(6, 0);
  const double floor = std::max(o.min_relative_information * eig.eigenvalues()[5],
                                s.maxCoeff() * s.maxCoeff() / o.max_cov_diag);
  std::vector<int> keep;
  for (int i = 0; i < 6; ++i) {
    if (eig.eigenvalues()[i] >= floor) keep.push_back(i);
  }
  if (keep.size() == 6) return Mat6::Identity();  // the plain solve, bit for bit
  Basis B(6, static_cast<Eigen::Index>(keep.size()));
  for (size_t j = 0; j < keep.size(); ++j) {
    B.col(static_cast<Eigen::Index>(j)) = s.asDiagonal() * eig.eigenvectors().col(keep[j]);
  }
  return B;
}

// The Gauss-Newton step restricted to span(B): xi = B (B^T H B)^-1 B^T (-g); with all six
// directions (B = I) the plain solve.
Vec6 Step(const Mat6& H, const Vec6& g, const Basis& B) {
  if (B.cols() == 6) return H.ldlt().solve(-g);
  const Eigen::MatrixXd Hb = B.transpose() * H * B;
  const Eigen::VectorXd gb = B.transpose() * g;
  return B * Hb.ldlt().solve(-gb);
}

// The covariance within span(B), B (B^T H B)^-1 B^T, by eigenvalues: LDLT would give an exactly
// singular direction (a flat wall's sideways slide) a covariance of 0. `ok` false when singular.
Mat6 Covariance(const Mat6& H_plain, const Basis& B, bool* ok) {
  const Eigen::MatrixXd Hb = B.transpose() * H_plain * B;
  const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(Hb);
  *ok = B.cols() > 0 && eig.info() == Eigen::Success && eig.eigenvalues().minCoeff() > 0.0;
  if (!*ok) return Mat6::Constant(std::numeric_limits<double>::infinity());
  const Eigen::MatrixXd V = B * eig.eigenvectors();
  return V * eig.eigenvalues().cwiseInverse().asDiagonal() * V.transpose();
}

// The jump gates (max_translation_jump_m, max_rotation_jump_deg) scaled by `scale`; false for a
// non-finite jump.
bool WithinJumpGates(const TrackerOptions& o, const geometry::SE3& jump, double scale) {
  return jump.Translation().norm() <= scale * o.max_translation_jump_m &&
         jump.Rotation().AngleRad() <= scale * o.max_rotation_jump_deg * kDegToRad;
}

// Before the full-resolution steps: true (and the result filled as a kJump failure) when the
// coarse levels moved the pose by more than early_refusal_jump_factor x the jump limits.
bool JumpedTooFarEarly(const TrackerOptions& o, const geometry::SE3& jump, TrackingResult* result) {
  if (o.early_refusal_jump_factor <= 0.0 || WithinJumpGates(o, jump, o.early_refusal_jump_factor)) {
    return false;
  }
  result->why = TrackingFailure::kJump;
  result->failure =
      "pose jumped too far from the initial guess before the full-resolution steps (" +
      std::to_string(jump.Translation().norm()) + " m, " +
      std::to_string(jump.Rotation().AngleRad() / kDegToRad) + " deg)";
  return true;
}

// Before the full-resolution steps: true (and the result filled as a kPoorlyConstrained failure)
// when the plain covariance at T is above early_refusal_cov_factor x max_cov_diag.
bool PoorlyConstrainedEarly(const TrackerOptions& o, const Accum& plain, const Basis& B,
                            TrackingResult* result) {
  if (o.early_refusal_cov_factor <= 0.0) return false;
  bool ok = false;
  const Mat6 cov = Covariance(plain.Hessian(), B, &ok);
  const double c =
      cov.allFinite() ? cov.diagonal().maxCoeff() : std::numeric_limits<double>::infinity();
  if (ok && c <= o.early_refusal_cov_factor * o.max_cov_diag) return false;
  result->icp_inliers = plain.n_icp;
  result->rgb_inliers = plain.n_rgb;
  result->live_points = plain.n_live;
  result->max_cov_diag = c;
  result->why = TrackingFailure::kPoorlyConstrained;
  result->failure = "pose poorly constrained before the full-resolution steps (covariance " +
                    std::to_string(c) + ")";
  return true;
}

// Fills the result's statistics and failure from the final evaluation.
void Judge(const TrackerOptions& o, const Accum& final_acc, const Mat6& cov, bool cov_ok,
           const geometry::SE3& jump, const geometry::SE3& T_world_cam, int min_inliers,
           TrackingResult* result) {
  result->icp_inliers = final_acc.n_icp;
  result->rgb_inliers = final_acc.n_rgb;
  result->live_points = final_acc.n_live;
  result->cost = final_acc.cost;
  result->icp_rms = final_acc.n_icp > 0 ? std::sqrt(final_acc.icp_sq / final_acc.n_icp) : 0.0;
  result->icp_rms_sigma =
      final_acc.n_icp > 0 ? std::sqrt(final_acc.icp_wsq / final_acc.n_icp) : 0.0;
  result->rgb_rms = final_acc.n_rgb > 0 ? std::sqrt(final_acc.rgb_sq / final_acc.n_rgb) : 0.0;
  result->max_cov_diag =
      cov.allFinite() ? cov.diagonal().maxCoeff() : std::numeric_limits<double>::infinity();
  const double share =
      final_acc.n_live > 0 ? static_cast<double>(final_acc.n_icp) / final_acc.n_live : 0.0;
  if (final_acc.n_icp < std::max(min_inliers, 6)) {
    result->why = TrackingFailure::kFewInliers;
    result->failure = "too few ICP inliers (" + std::to_string(final_acc.n_icp) + " < " +
                      std::to_string(min_inliers) + ")";
  } else if (share < o.min_inlier_share) {
    result->why = TrackingFailure::kFewInliers;
    result->failure = "ICP inlier share too small (" + std::to_string(share) + ")";
  } else if (!(result->icp_rms_sigma <= o.max_icp_rms_sigma)) {
    result->why = TrackingFailure::kLargeResidual;
    result->failure =
        "ICP RMS residual too large (" + std::to_string(result->icp_rms_sigma) + " sigma)";
  } else if (!(result->max_cov_diag <= o.max_cov_diag) || !cov_ok) {
    result->why = TrackingFailure::kPoorlyConstrained;
    result->failure =
        "pose poorly constrained (covariance " + std::to_string(result->max_cov_diag) + ")";
  } else if (o.degenerate_directions == DegenerateDirections::kReject &&
             result->relative_information < o.min_relative_information) {
    result->why = TrackingFailure::kPoorlyConstrained;
    result->failure = "pose poorly constrained (relative information " +
                      std::to_string(result->relative_information) + ")";
  } else if (!WithinJumpGates(o, jump, 1.0)) {
    result->why = TrackingFailure::kJump;
    result->failure = "pose jumped too far from the initial guess";
  } else if (!T_world_cam.Matrix().allFinite()) {
    result->why = TrackingFailure::kNonFinite;
    result->failure = "non-finite pose";
  } else if (o.require_lower_cost && !(result->cost <= result->cost_init)) {
    result->why = TrackingFailure::kCostNotLower;
    result->failure = "the alignment did not lower the cost of the initial pose";
  }
}

}  // namespace

FrameToModelTracker::FrameToModelTracker(TrackerOptions options) : options_(options) {
  options_.Check();
}

TrackingCost FrameToModelTracker::Evaluate(const InputFrame& live, const ModelPrediction& model,
                                           const geometry::SE3& T_world_model,
                                           const geometry::SE3& T_world_cam,
                                           const geometry::PinholeCamera& camera) const {
  const int W = camera.width(), H = camera.height();
  if (live.depth.cols != W || live.depth.rows != H || model.width != W || model.height != H) {
    throw std::invalid_argument(
        "FrameToModelTracker::Evaluate: frame, model and camera sizes differ");
  }
  Pyramid pyr;
  BuildPyramid(live, model, camera, options_, 1, &pyr);
  std::vector<Accum> scratch;
  const Accum acc = EvaluateLevel(pyr, 0, T_world_model.Inverse() * T_world_cam, options_,
                                  /*robust=*/true, &scratch);
  TrackingCost out;
  out.cost = acc.cost;
  out.gradient = acc.Gradient();
  out.hessian = acc.Hessian();
  out.icp_inliers = acc.n_icp;
  out.rgb_inliers = acc.n_rgb;
  out.live_points = acc.n_live;
  return out;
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
    result.why = TrackingFailure::kBadInput;
    result.failure = "frame, model and camera sizes differ";
    return result;
  }
  const int min_inliers = static_cast<int>(o.min_inlier_fraction * W * H);
  if (static_cast<int>(live.valid_pixels) < std::max(min_inliers, 6)) {
    result.why = TrackingFailure::kBadInput;
    result.failure = "too few valid depth pixels (" + std::to_string(live.valid_pixels) + ")";
    return result;
  }
  const size_t model_pixels = model.ValidPixels();
  if (static_cast<int>(model_pixels) < std::max(min_inliers, 6)) {
    result.why = TrackingFailure::kSparseModel;
    result.failure = "model prediction too sparse (" + std::to_string(model_pixels) + " pixels)";
    return result;
  }
  Pyramid pyr;
  BuildPyramid(live, model, camera, o, kLevels, &pyr);
  std::vector<Accum> scratch;
  auto evaluate = [&](int l, const geometry::SE3& T, bool robust = true) {
    return EvaluateLevel(pyr, l, T, o, robust, &scratch);
  };

  const geometry::SE3 T_model_init = T_world_model.Inverse() * T_world_init;
  geometry::SE3 T = T_model_init;
  Basis basis = Mat6::Identity();
  if (o.degenerate_directions == DegenerateDirections::kKeepInitial) {
    basis = ConstrainedBasis(o, evaluate(0, T_model_init, /*robust=*/false).Hessian());
    result.constrained_directions = static_cast<int>(basis.cols());
    if (basis.cols() == 0) {
      result.why = TrackingFailure::kPoorlyConstrained;
      result.failure = "pose poorly constrained (no direction pinned down by the model)";
      return result;
    }
  }
  if (o.rotation_prealign && o.w_rgb > 0.0f) {
    T = geometry::SE3(RotationPrealign(pyr.levels[kLevels - 1], T.Rotation(), o), T.Translation());
  }

  // A step below convergence_eps ends the level; at level 0 it is not taken, so that evaluation
  // (at the final pose) also serves the failure checks instead of one more full evaluation.
  Accum final_acc;
  bool have_final = false;
  for (int l = kLevels - 1; l >= 0; --l) {
    if (l == 0 && (JumpedTooFarEarly(o, T_model_init.Inverse() * T, &result) ||
                   PoorlyConstrainedEarly(o, evaluate(0, T, /*robust=*/false), basis, &result))) {
      return result;
    }
    for (int it = 0; it < o.iterations[l]; ++it) {
      const Accum acc = evaluate(l, T);
      if (acc.n_icp + acc.n_rgb < 6) break;
      const Vec6 xi = Step(acc.Hessian(), acc.Gradient(), basis);
      if (!xi.allFinite()) break;
      if (l == 0 && xi.norm() < o.convergence_eps) {
        final_acc = acc;
        have_final = true;
        break;
      }
      T = geometry::SE3::Exp(xi) * T;
      ++result.iterations;
      if (xi.norm() < o.convergence_eps) break;
    }
  }
  if (!have_final) final_acc = evaluate(0, T);
  if (o.require_lower_cost) result.cost_init = evaluate(0, T_model_init).cost;
  // The degeneracy check asks how well the geometry pins the pose down, so it uses the plain
  // least-squares information: Huber weights shrink it with the residuals (with a 4 mm threshold
  // on 7-Scenes the weighted covariance crossed max_cov_diag and tracking was lost for good).
  const Mat6 H_plain = evaluate(0, T, /*robust=*/false).Hessian();
  bool cov_ok = false;
  const Mat6 cov = Covariance(H_plain, basis, &cov_ok);
  result.relative_information = RelativeInformation(H_plain);
  const geometry::SE3 T_world_cam = T_world_model * T;
  Judge(o, final_acc, cov, cov_ok, T_model_init.Inverse() * T, T_world_cam, min_inliers, &result);
  result.ok = result.failure.empty();
  if (result.ok) result.T_world_cam = T_world_cam;
  return result;
}

}  // namespace hsdslam::dense
