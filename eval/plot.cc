#include "eval/plot.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include <fmt/format.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "io/error.h"

namespace hsdslam::eval {

namespace {

using geometry::Vec3;

const cv::Scalar kWhite(255, 255, 255);
const cv::Scalar kBlack(0, 0, 0);
const cv::Scalar kGrid(225, 225, 225);
const cv::Scalar kGtColour(40, 40, 40);
const cv::Scalar kEstColour(200, 90, 0);  // blue (BGR)
const cv::Scalar kErrColour(30, 30, 210);  // red
constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;
constexpr double kFontScale = 0.5;

// A "nice" tick step (1, 2 or 5 times a power of ten) giving about `target` intervals.
double NiceStep(double range, int target) {
  if (!(range > 0.0)) return 1.0;
  const double raw = range / target;
  const double mag = std::pow(10.0, std::floor(std::log10(raw)));
  const double f = raw / mag;
  const double nice = f < 1.5 ? 1.0 : (f < 3.5 ? 2.0 : (f < 7.5 ? 5.0 : 10.0));
  return nice * mag;
}

std::string TickLabel(double v, double step) {
  if (std::abs(v) < 1e-9 * step) v = 0.0;
  const int decimals = std::max(0, static_cast<int>(std::ceil(-std::log10(step) - 1e-9)));
  return fmt::format("{:.{}f}", v, decimals);
}

void PutText(cv::Mat& img, const std::string& text, cv::Point org, double scale = kFontScale,
             const cv::Scalar& colour = kBlack, int thickness = 1) {
  cv::putText(img, text, org, kFont, scale, colour, thickness, cv::LINE_AA);
}

cv::Size TextSize(const std::string& text, double scale = kFontScale, int thickness = 1) {
  int baseline = 0;
  return cv::getTextSize(text, kFont, scale, thickness, &baseline);
}

// Maps data coordinates into a pixel rectangle (y up) and draws the frame, grid and ticks.
class Axes {
 public:
  Axes(cv::Rect rect, double x0, double x1, double y0, double y1)
      : rect_(rect), x0_(x0), x1_(x1), y0_(y0), y1_(y1) {}

  cv::Point2d Map(double x, double y) const {
    const double u = rect_.x + (x - x0_) / (x1_ - x0_) * rect_.width;
    const double v = rect_.y + rect_.height - (y - y0_) / (y1_ - y0_) * rect_.height;
    return {u, v};
  }

  void Draw(cv::Mat& img, const std::string& xlabel, const std::string& ylabel) const {
    const double xs = NiceStep(x1_ - x0_, 6);
    const double ys = NiceStep(y1_ - y0_, 6);
    for (double x = std::ceil(x0_ / xs) * xs; x <= x1_ + 1e-9 * xs; x += xs) {
      const int u = static_cast<int>(std::lround(Map(x, y0_).x));
      cv::line(img, {u, rect_.y}, {u, rect_.y + rect_.height}, kGrid, 1);
      cv::line(img, {u, rect_.y + rect_.height}, {u, rect_.y + rect_.height + 5}, kBlack, 1);
      const std::string label = TickLabel(x, xs);
      PutText(img, label, {u - TextSize(label).width / 2, rect_.y + rect_.height + 22});
    }
    for (double y = std::ceil(y0_ / ys) * ys; y <= y1_ + 1e-9 * ys; y += ys) {
      const int v = static_cast<int>(std::lround(Map(x0_, y).y));
      cv::line(img, {rect_.x, v}, {rect_.x + rect_.width, v}, kGrid, 1);
      cv::line(img, {rect_.x - 5, v}, {rect_.x, v}, kBlack, 1);
      const std::string label = TickLabel(y, ys);
      const cv::Size s = TextSize(label);
      PutText(img, label, {rect_.x - 9 - s.width, v + s.height / 2});
    }
    cv::rectangle(img, rect_, kBlack, 1);
    const cv::Size xs_size = TextSize(xlabel);
    PutText(img, xlabel,
            {rect_.x + rect_.width / 2 - xs_size.width / 2, rect_.y + rect_.height + 46});
    // The y label sits above the axis instead of rotated text, which Hershey fonts lack.
    PutText(img, ylabel, {rect_.x - 10, rect_.y - 10});
  }

  void Polyline(cv::Mat& img, const std::vector<cv::Point2d>& pts, const cv::Scalar& colour,
                int thickness) const {
    if (pts.empty()) return;
    // Fixed-point coordinates (4 fractional bits) keep thin lines smooth.
    constexpr int kShift = 4;
    std::vector<cv::Point> ip;
    ip.reserve(pts.size());
    for (const cv::Point2d& p : pts) {
      ip.emplace_back(static_cast<int>(std::lround(p.x * (1 << kShift))),
                      static_cast<int>(std::lround(p.y * (1 << kShift))));
    }
    // Drawn on a copy and pasted back inside the frame, so nothing spills out of the panel.
    cv::Mat clip = img.clone();
    cv::polylines(clip, std::vector<std::vector<cv::Point>>{ip}, false, colour, thickness,
                  cv::LINE_AA, kShift);
    clip(rect_).copyTo(img(rect_));
  }

  const cv::Rect& rect() const { return rect_; }

 private:
  cv::Rect rect_;
  double x0_, x1_, y0_, y1_;
};

const char* AxisName(int axis) { return axis == 0 ? "x" : (axis == 1 ? "y" : "z"); }

void DrawLegend(cv::Mat& img, cv::Point origin, const std::vector<std::string>& labels,
                const std::vector<cv::Scalar>& colours, const std::vector<bool>& dashed = {}) {
  int w = 0;
  for (const std::string& l : labels) w = std::max(w, TextSize(l).width);
  const int row = 22;
  const cv::Rect box(origin.x, origin.y, w + 50, row * static_cast<int>(labels.size()) + 8);
  cv::rectangle(img, box, kWhite, cv::FILLED);
  cv::rectangle(img, box, kBlack, 1);
  for (size_t i = 0; i < labels.size(); ++i) {
    const int y = origin.y + 4 + row * static_cast<int>(i) + row / 2;
    if (i < dashed.size() && dashed[i]) {
      for (int u = origin.x + 8; u < origin.x + 36; u += 12) {
        cv::line(img, {u, y}, {u + 6, y}, colours[i], 1);
      }
    } else {
      cv::line(img, {origin.x + 8, y}, {origin.x + 36, y}, colours[i], 2, cv::LINE_AA);
    }
    PutText(img, labels[i], {origin.x + 42, y + 5});
  }
}

}  // namespace

void TrajectoryPlotOptions::Check() const {
  if (width < 400 || height < 300 || width > 8000 || height > 8000) {
    throw std::invalid_argument(
        fmt::format("TrajectoryPlotOptions: size {}x{} outside 400x300 .. 8000x8000", width,
                    height));
  }
}

std::pair<int, int> TopViewAxes(const std::vector<Vec3>& points) {
  if (points.empty()) return {0, 2};
  Vec3 lo = points.front();
  Vec3 hi = points.front();
  for (const Vec3& p : points) {
    lo = lo.cwiseMin(p);
    hi = hi.cwiseMax(p);
  }
  const Vec3 extent = hi - lo;
  int smallest = 0;
  for (int a = 1; a < 3; ++a) {
    if (extent[a] < extent[smallest]) smallest = a;
  }
  const int a = smallest == 0 ? 1 : 0;
  const int b = smallest == 2 ? 1 : 2;
  return {a, b};
}

cv::Mat RenderTrajectoryPlot(const TrajectoryPlotData& data,
                             const TrajectoryPlotOptions& options) {
  options.Check();
  const size_t n = data.gt.size();
  if (n == 0) throw std::invalid_argument("plot: no poses");
  if (data.est_aligned.size() != n || data.errors_m.size() != n || data.distance_m.size() != n) {
    throw std::invalid_argument("plot: ground truth, estimate, errors, distances differ in size");
  }
  cv::Mat img(options.height, options.width, CV_8UC3, kWhite);
  const int top = options.title.empty() ? 40 : 70;
  if (!options.title.empty()) {
    PutText(img, options.title, {20, 32}, 0.7, kBlack, 2);
  }

  // Left panel: top view with equal aspect. Data ranges are widened on one axis to fit.
  const auto [ax, ay] = TopViewAxes(data.gt);
  double xmin = data.gt[0][ax], xmax = xmin, ymin = data.gt[0][ay], ymax = ymin;
  for (size_t i = 0; i < n; ++i) {
    for (const Vec3* p : {&data.gt[i], &data.est_aligned[i]}) {
      xmin = std::min(xmin, (*p)[ax]);
      xmax = std::max(xmax, (*p)[ax]);
      ymin = std::min(ymin, (*p)[ay]);
      ymax = std::max(ymax, (*p)[ay]);
    }
  }
  const int left_w = options.width / 2;
  const cv::Rect view_rect(80, top, left_w - 110, options.height - top - 70);
  double xr = std::max(xmax - xmin, 1e-3);
  double yr = std::max(ymax - ymin, 1e-3);
  xr *= 1.06;
  yr *= 1.06;
  const double px_per_m = std::min(view_rect.width / xr, view_rect.height / yr);
  const double half_w = 0.5 * view_rect.width / px_per_m;
  const double half_h = 0.5 * view_rect.height / px_per_m;
  const double xc = 0.5 * (xmin + xmax);
  const double yc = 0.5 * (ymin + ymax);
  const Axes view(view_rect, xc - half_w, xc + half_w, yc - half_h, yc + half_h);
  view.Draw(img, fmt::format("{} [m]", AxisName(ax)), fmt::format("{} [m]", AxisName(ay)));
  std::vector<cv::Point2d> gt_px, est_px;
  for (size_t i = 0; i < n; ++i) {
    gt_px.push_back(view.Map(data.gt[i][ax], data.gt[i][ay]));
    est_px.push_back(view.Map(data.est_aligned[i][ax], data.est_aligned[i][ay]));
  }
  // The estimate is drawn thinner on top so that the ground truth stays visible under it.
  view.Polyline(img, gt_px, kGtColour, 3);
  view.Polyline(img, est_px, kEstColour, 1);
  cv::circle(img, gt_px.front(), 6, kGtColour, 2, cv::LINE_AA);
  PutText(img, "start", cv::Point(gt_px.front()) + cv::Point(9, -9), 0.45, kGtColour);
  PutText(img, fmt::format("top view ({}-{})", AxisName(ax), AxisName(ay)),
          {view_rect.x + view_rect.width / 2 - 60, top - 12}, 0.55);
  DrawLegend(img, {view_rect.x + 10, view_rect.y + 10}, {"ground truth", "estimate (aligned)"},
             {kGtColour, kEstColour});

  // Right panel: ATE error against the distance travelled (frame index when standing still).
  const bool by_distance = data.distance_m.back() > 1e-6;
  std::vector<double> xs(n);
  for (size_t i = 0; i < n; ++i) {
    xs[i] = by_distance ? data.distance_m[i] : static_cast<double>(i);
  }
  // A millimetre floor keeps tick labels readable when the estimate equals the ground truth.
  const double emax =
      std::max(1e-3, *std::max_element(data.errors_m.begin(), data.errors_m.end()));
  double sum_sq = 0.0;
  for (double e : data.errors_m) sum_sq += e * e;
  const double rmse = std::sqrt(sum_sq / static_cast<double>(n));
  const cv::Rect err_rect(left_w + 80, top, options.width - left_w - 110,
                          options.height - top - 70);
  const double x_end = std::max(xs.back(), 1e-3);
  const Axes err(err_rect, 0.0, x_end, 0.0, emax * 1.08);
  err.Draw(img, by_distance ? "distance along ground truth [m]" : "frame", "ATE error [m]");
  std::vector<cv::Point2d> err_px;
  for (size_t i = 0; i < n; ++i) err_px.push_back(err.Map(xs[i], data.errors_m[i]));
  err.Polyline(img, err_px, kErrColour, 1);
  const int v_rmse = static_cast<int>(std::lround(err.Map(0.0, rmse).y));
  for (int u = err_rect.x; u < err_rect.x + err_rect.width; u += 12) {
    cv::line(img, {u, v_rmse}, {std::min(u + 6, err_rect.x + err_rect.width), v_rmse}, kBlack, 1);
  }
  PutText(img, "ATE error along the path", {err_rect.x + err_rect.width / 2 - 100, top - 12},
          0.55);
  DrawLegend(img, {err_rect.x + err_rect.width - 230, err_rect.y + 10},
             {"error per pose", fmt::format("RMSE {:.4g} m", rmse)}, {kErrColour, kBlack},
             {false, true});
  return img;
}

void WriteTrajectoryPlot(const std::filesystem::path& file, const TrajectoryPlotData& data,
                         const TrajectoryPlotOptions& options) {
  const cv::Mat img = RenderTrajectoryPlot(data, options);
  if (file.has_parent_path()) {
    std::error_code ec;
    std::filesystem::create_directories(file.parent_path(), ec);
  }
  bool ok = false;
  try {
    ok = cv::imwrite(file.string(), img);
  } catch (const cv::Exception& e) {
    throw io::IoError(file, std::string("cannot write PNG: ") + e.what());
  }
  if (!ok) throw io::IoError(file, "cannot write PNG");
}

}  // namespace hsdslam::eval
