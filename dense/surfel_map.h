// The surfel map of the dense module (ElasticFusion-style): surfels live in spatial blocks so that
// a frame only visits the blocks inside its view frustum and depth range, not the whole map.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <functional>
#include <limits>
#include <set>
#include <unordered_map>
#include <vector>

#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"

namespace hsdslam::dense {

struct Surfel {
  Eigen::Vector3f position = Eigen::Vector3f::Zero();  // world frame
  Eigen::Vector3f normal = Eigen::Vector3f::UnitZ();   // world frame, unit length
  float radius = 0.0f;                                 // metres
  float confidence = 0.0f;
  // Information of the position along the viewing rays that measured it: sum of alpha / sigma^2
  // over the fused measurements (1/m^2; sigma from the depth source's noise model). It weights
  // the averages, and 1/info is the variance the fusion gates read. 0 = unknown (one measurement).
  float info = 0.0f;
  std::array<uint8_t, 3> color{0, 0, 0};  // RGB
  int32_t t = 0;                          // frame of the last update
  int32_t t0 = 0;                         // frame of creation
};

// Packs (block, slot); valid until the next removal from the map (index maps are per frame).
using SurfelHandle = uint64_t;
inline constexpr SurfelHandle kNoSurfel = std::numeric_limits<SurfelHandle>::max();
inline SurfelHandle MakeHandle(uint32_t block, uint32_t slot) {
  return (static_cast<uint64_t>(block) << 32) | slot;
}
inline uint32_t HandleBlock(SurfelHandle h) { return static_cast<uint32_t>(h >> 32); }
inline uint32_t HandleSlot(SurfelHandle h) { return static_cast<uint32_t>(h & 0xffffffffu); }

struct SurfelMapOptions {
  float block_size_m = 1.0f;  // edge of a spatial block; ~10x the typical view depth / 10
  // Confidence at which a surfel counts as stable (EF: 10; the depth source's default is set by
  // the caller, see DefaultStableConfidence in the apps).
  float c_stable = 10.0f;
  int time_window = 200;  // frames since the last update for a surfel to be active
  void Check() const;
};

// Which surfels a query wants, by the time of their last update.
enum class TimeFilter { kActive, kInactive, kAll };

class SurfelMap {
 public:
  struct Block {
    std::vector<Surfel> surfels;
    // Conservative bounds of every member's disc (grown on update, never shrunk on removal).
    Eigen::Vector3f lo = Eigen::Vector3f::Constant(std::numeric_limits<float>::max());
    Eigen::Vector3f hi = Eigen::Vector3f::Constant(std::numeric_limits<float>::lowest());
    int32_t max_t = std::numeric_limits<int32_t>::min();  // exact upper bound of member t
    int32_t min_t = std::numeric_limits<int32_t>::max();  // lower bound (may be stale-low)
  };

  explicit SurfelMap(SurfelMapOptions options = {});

  const SurfelMapOptions& options() const { return options_; }
  size_t size() const { return size_; }
  size_t NumBlocks() const { return blocks_.size(); }
  const Block& block(uint32_t b) const { return blocks_[b]; }

  bool IsStable(const Surfel& s) const { return s.confidence >= options_.c_stable; }
  bool IsActive(const Surfel& s, int now) const { return now - s.t <= options_.time_window; }

  SurfelHandle Add(const Surfel& s);
  const Surfel& Get(SurfelHandle h) const { return blocks_[HandleBlock(h)].surfels[HandleSlot(h)]; }
  Surfel& Mutable(SurfelHandle h) { return blocks_[HandleBlock(h)].surfels[HandleSlot(h)]; }
  // Must follow any change of a surfel's position, radius, confidence or t (keeps the index right).
  void NoteUpdated(SurfelHandle h);
  // Removes the given surfels (duplicates allowed); invalidates all handles.
  void Remove(std::vector<SurfelHandle> handles);
  // Removes unstable surfels not updated for more than `timeout` frames; returns how many.
  // Visits only blocks that hold unstable surfels.
  size_t RemoveTimedOutUnstable(int now, int timeout);
  // Calls `fn` on a copy of every surfel, then rebuilds the block index (bounds, time bounds,
  // unstable set) from the results; invalidates all handles. Throws std::invalid_argument and
  // leaves the map unchanged when `fn` makes a position, normal or radius non-finite.
  void Transform(const std::function<void(Surfel&)>& fn);

  // Blocks whose bounds may intersect the view frustum of `camera` at T_world_cam within
  // [min_depth, max_depth] and that may hold surfels passing `filter` at time `now`.
  std::vector<uint32_t> BlocksInView(const geometry::PinholeCamera& camera,
                                     const geometry::SE3& T_world_cam, float min_depth,
                                     float max_depth, int now, TimeFilter filter) const;

  size_t CountStable() const;

  // For saving (dense/surfel_map_io.h): the spatial key of every block, in index order.
  std::vector<uint64_t> BlockKeys() const;
  // Rebuilds a saved map exactly (block order, bounds and time bounds kept, so a reloaded map
  // behaves as the saved one). Throws std::invalid_argument on duplicate or out-of-range keys
  // and non-finite surfels.
  static SurfelMap FromBlocks(SurfelMapOptions options, std::vector<Block> blocks,
                              const std::vector<uint64_t>& keys);
  template <typename Fn>
  void ForEach(Fn&& fn) const {
    for (const Block& b : blocks_) {
      for (const Surfel& s : b.surfels) fn(s);
    }
  }

 private:
  uint64_t BlockKey(const Eigen::Vector3f& p) const;
  void Extend(Block& b, const Surfel& s);

  SurfelMapOptions options_;
  std::vector<Block> blocks_;
  std::unordered_map<uint64_t, uint32_t> block_of_key_;
  std::set<uint32_t> blocks_with_unstable_;  // ordered: deterministic cleaning
  size_t size_ = 0;
};

}  // namespace hsdslam::dense
