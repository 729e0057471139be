// The stable surfels of a map as a point cloud for io::WritePly (binary PLY with normals, colours
// and the extra fields radius, confidence, t, t0).
#pragma once

#include "dense/surfel_map.h"
#include "io/ply.h"

namespace hsdslam::dense {

io::PointCloud StableSurfelCloud(const SurfelMap& map);

}  // namespace hsdslam::dense
