// Every module's options as JSON (all fields, under their C++ names, enums as the names the
// command line uses), for configuration files: `ToJson` writes a complete object, `MergeJson`
// overwrites the fields a (possibly partial) object names and keeps the others. An unknown key or
// a value of the wrong type is an error naming it, never silently ignored.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "dense/deformation_graph.h"
#include "dense/dense_slam.h"
#include "depth/depth_source.h"
#include "pipeline/hybrid_slam.h"
#include "sparse/sparse_slam.h"

namespace hsdslam::pipeline {

nlohmann::json ToJson(const sparse::SparseSlamOptions& o);
nlohmann::json ToJson(const dense::DenseSlamOptions& o);
nlohmann::json ToJson(const HybridSlamOptions& o);
nlohmann::json ToJson(const depth::DepthSourceOptions& o);

// `where` names the object in error messages (e.g. "sparse"); throws std::invalid_argument.
void MergeJson(const nlohmann::json& j, const std::string& where, sparse::SparseSlamOptions* o);
void MergeJson(const nlohmann::json& j, const std::string& where, dense::DenseSlamOptions* o);
void MergeJson(const nlohmann::json& j, const std::string& where, HybridSlamOptions* o);
void MergeJson(const nlohmann::json& j, const std::string& where, depth::DepthSourceOptions* o);

// `patch` merged into `target`: keys must exist in `target` (recursively), objects merge, any
// other value replaces. Throws std::invalid_argument naming an unknown key.
void MergeKnownKeys(const nlohmann::json& patch, const std::string& where, nlohmann::json* target);

}  // namespace hsdslam::pipeline
