#include "train/losses.h"

namespace hsdslam::train {
namespace F = torch::nn::functional;
namespace {

torch::Tensor GradX(const torch::Tensor& t) { return t.slice(3, 1) - t.slice(3, 0, -1); }
torch::Tensor GradY(const torch::Tensor& t) { return t.slice(2, 1) - t.slice(2, 0, -1); }

torch::Tensor EdgeWeight(const torch::Tensor& image_grad) {
  return torch::exp(-image_grad.abs().mean(1, true));
}

torch::Tensor Pool3(const torch::Tensor& t) {
  return F::avg_pool2d(F::pad(t, F::PadFuncOptions({1, 1, 1, 1}).mode(torch::kReflect)),
                       F::AvgPool2dFuncOptions(3).stride(1));
}

}  // namespace

torch::Tensor SsimDissimilarity(const torch::Tensor& x, const torch::Tensor& y) {
  constexpr double kC1 = 0.01 * 0.01, kC2 = 0.03 * 0.03;
  const torch::Tensor mx = Pool3(x), my = Pool3(y);
  const torch::Tensor sx = Pool3(x * x) - mx * mx;
  const torch::Tensor sy = Pool3(y * y) - my * my;
  const torch::Tensor sxy = Pool3(x * y) - mx * my;
  const torch::Tensor num = (2 * mx * my + kC1) * (2 * sxy + kC2);
  const torch::Tensor den = (mx * mx + my * my + kC1) * (sx + sy + kC2);
  return torch::clamp((1 - num / den) / 2, 0, 1);
}

torch::Tensor PhotometricError(const torch::Tensor& pred, const torch::Tensor& target) {
  const torch::Tensor l1 = (pred - target).abs().mean(1, true);
  const torch::Tensor ssim = SsimDissimilarity(pred, target).mean(1, true);
  return 0.85 * ssim + 0.15 * l1;
}

torch::Tensor MinReprojectionLoss(const std::vector<torch::Tensor>& warped_errors,
                                  const std::vector<torch::Tensor>& identity_errors, bool automask,
                                  double tie_noise) {
  std::vector<torch::Tensor> all = warped_errors;
  if (automask) {
    for (const auto& e : identity_errors) {
      all.push_back(tie_noise > 0 ? e + tie_noise * torch::randn_like(e) : e);
    }
  }
  return std::get<0>(torch::cat(all, 1).min(1)).mean();
}

torch::Tensor SmoothnessLoss(const torch::Tensor& disp, const torch::Tensor& image) {
  const torch::Tensor d = disp / (disp.mean({2, 3}, true) + 1e-7);
  return (GradX(d).abs() * EdgeWeight(GradX(image))).mean() +
         (GradY(d).abs() * EdgeWeight(GradY(image))).mean();
}

torch::Tensor DepthConsistencyLoss(const torch::Tensor& projected, const torch::Tensor& sampled,
                                   const torch::Tensor& valid) {
  const torch::Tensor diff = (projected - sampled).abs() / (projected + sampled + 1e-7);
  return (diff * valid).sum() / valid.sum().clamp_min(1.0);
}

torch::Tensor DiscriminativeTerm(const torch::Tensor& features, const torch::Tensor& image) {
  return (GradX(features).abs() * EdgeWeight(GradX(image))).mean() +
         (GradY(features).abs() * EdgeWeight(GradY(image))).mean();
}

torch::Tensor ConvergentTerm(const torch::Tensor& features, const torch::Tensor& image) {
  const torch::Tensor fx = GradX(features), fy = GradY(features);
  const torch::Tensor ix = GradX(image), iy = GradY(image);
  // xy and yx are equal in the continuum; on the grid they sit half a pixel apart, both are kept.
  return (GradX(fx).abs() * EdgeWeight(GradX(ix))).mean() +
         (GradY(fx).abs() * EdgeWeight(GradY(ix))).mean() +
         (GradX(fy).abs() * EdgeWeight(GradX(iy))).mean() +
         (GradY(fy).abs() * EdgeWeight(GradY(iy))).mean();
}

torch::Tensor FeatureMetricLoss(const torch::Tensor& target_features,
                                const std::vector<torch::Tensor>& warped_features) {
  std::vector<torch::Tensor> errors;
  for (const auto& w : warped_features) {
    const torch::Tensor d = w - target_features;
    errors.push_back(torch::sqrt(d * d + 1e-6).mean(1, true));
  }
  return std::get<0>(torch::cat(errors, 1).min(1)).mean();
}

torch::Tensor SupervisedDepthLoss(const torch::Tensor& depth, const torch::Tensor& reference) {
  const torch::Tensor valid = (reference > 0).to(depth.dtype());
  const torch::Tensor safe_ref =
      torch::where(reference > 0, reference, torch::ones_like(reference));
  const torch::Tensor err = (torch::log(depth) - torch::log(safe_ref)).abs() * valid;
  return err.sum() / valid.sum().clamp_min(1.0);
}

torch::Tensor ScaleBiasLoss(const torch::Tensor& depth, const torch::Tensor& reference,
                            double max_range) {
  const torch::Tensor in_range = (reference > 0).logical_and(reference < max_range);
  const torch::Tensor valid = in_range.to(depth.dtype());
  const torch::Tensor safe_ref = torch::where(in_range, reference, torch::ones_like(reference));
  const torch::Tensor log_ratio = (torch::log(depth) - torch::log(safe_ref)) * valid;
  const torch::Tensor count = valid.flatten(1).sum(1);
  const torch::Tensor bias = log_ratio.flatten(1).sum(1) / count.clamp_min(1.0);
  const torch::Tensor images = (count > 0).to(depth.dtype());
  return (bias.abs() * images).sum() / images.sum().clamp_min(1.0);
}

Warp WarpToTarget(const torch::Tensor& source, const torch::Tensor& depth, const torch::Tensor& K,
                  const torch::Tensor& T_src_tgt) {
  const int64_t n = depth.size(0), h = depth.size(2), w = depth.size(3);
  const auto opt = depth.options();
  const torch::Tensor v = torch::arange(h, opt).view({h, 1}).expand({h, w});
  const torch::Tensor u = torch::arange(w, opt).view({1, w}).expand({h, w});
  const torch::Tensor pix = torch::stack({u, v, torch::ones_like(u)}, 0).view({1, 3, h * w});
  const torch::Tensor rays = torch::matmul(torch::inverse(K), pix.expand({n, 3, h * w}));
  const torch::Tensor points = rays * depth.view({n, 1, h * w});
  const torch::Tensor R = T_src_tgt.slice(1, 0, 3).slice(2, 0, 3);
  const torch::Tensor t = T_src_tgt.slice(1, 0, 3).slice(2, 3, 4);
  const torch::Tensor cam = torch::matmul(K, torch::matmul(R, points) + t);  // N x 3 x HW
  const torch::Tensor z = cam.select(1, 2);
  const torch::Tensor zs = z.clamp_min(1e-3);
  const torch::Tensor us = cam.select(1, 0) / zs, vs = cam.select(1, 1) / zs;
  // Pixel centre u maps to (2u + 1) / W - 1 with align_corners = false.
  const torch::Tensor gx = (2 * us + 1) / w - 1, gy = (2 * vs + 1) / h - 1;
  Warp out;
  out.grid = torch::stack({gx, gy}, 2).view({n, h, w, 2});
  out.depth = z.view({n, 1, h, w});
  out.valid = ((z > 1e-3) & (gx.abs() <= 1) & (gy.abs() <= 1)).to(opt.dtype()).view({n, 1, h, w});
  out.image = Sample(source, out.grid);
  return out;
}

torch::Tensor Sample(const torch::Tensor& map, const torch::Tensor& grid) {
  return F::grid_sample(map, grid,
                        F::GridSampleFuncOptions()
                            .mode(torch::kBilinear)
                            .padding_mode(torch::kBorder)
                            .align_corners(false));
}

}  // namespace hsdslam::train
