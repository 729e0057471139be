// Procedural textures and lighting. Textures are evaluated from the hit's map-frame position and
// are box-filtered analytically over the pixel's footprint, so one ray per pixel does not alias.
#pragma once

#include <Eigen/Core>

#include "synth/town.h"

namespace hsdslam::synth {

struct SurfaceHit {
  Eigen::Vector3f p;       // map frame
  Eigen::Vector3f n;       // unit geometric normal, facing the viewer
  Eigen::Vector3f dir;     // unit ray direction
  float pixel_size = 0.0f; // world size of one pixel at the hit, perpendicular to the ray
};

// Albedo (RGB in [0, 1]) of `material` at the hit.
Eigen::Vector3f Albedo(const Material& material, const TownOptions& town, const SurfaceHit& hit);

// Sky radiance for a map-frame ray direction (no depth there).
Eigen::Vector3f SkyColor(const Eigen::Vector3f& dir);

// Box-filtered periodic pulse: the fraction of [x - fw/2, x + fw/2] where (y mod period) < width.
float FilteredPulse(float x, float period, float width, float fw);
// The fraction of [x - fw/2, x + fw/2] inside [a, b].
float FilteredRect(float x, float a, float b, float fw);

}  // namespace hsdslam::synth
