#include "dense/surfel_map.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace hsdslam::dense {

void SurfelMapOptions::Check() const {
  if (!(block_size_m > 0.0f) || !std::isfinite(block_size_m)) {
    throw std::invalid_argument("SurfelMapOptions: block_size_m must be positive, got " +
                                std::to_string(block_size_m));
  }
  if (!(c_stable > 0.0f)) {
    throw std::invalid_argument("SurfelMapOptions: c_stable must be positive");
  }
  if (time_window < 1) {
    throw std::invalid_argument("SurfelMapOptions: time_window must be at least 1 frame");
  }
}

SurfelMap::SurfelMap(SurfelMapOptions options) : options_(options) { options_.Check(); }

uint64_t SurfelMap::BlockKey(const Eigen::Vector3f& p) const {
  // 21 bits per axis with an offset: +-1e6 blocks, far beyond any driving sequence.
  auto cell = [&](float v) {
    const int64_t c = static_cast<int64_t>(std::floor(v / options_.block_size_m)) + (1 << 20);
    return static_cast<uint64_t>(std::clamp<int64_t>(c, 0, (1 << 21) - 1));
  };
  return (cell(p.x()) << 42) | (cell(p.y()) << 21) | cell(p.z());
}

void SurfelMap::Extend(Block& b, const Surfel& s) {
  const Eigen::Vector3f r = Eigen::Vector3f::Constant(s.radius);
  b.lo = b.lo.cwiseMin(s.position - r);
  b.hi = b.hi.cwiseMax(s.position + r);
  b.max_t = std::max(b.max_t, s.t);
  b.min_t = std::min(b.min_t, s.t);
}

SurfelHandle SurfelMap::Add(const Surfel& s) {
  if (!s.position.allFinite() || !s.normal.allFinite() || !std::isfinite(s.radius)) {
    throw std::invalid_argument("SurfelMap::Add: surfel with non-finite position/normal/radius");
  }
  const uint64_t key = BlockKey(s.position);
  auto [it, inserted] = block_of_key_.try_emplace(key, static_cast<uint32_t>(blocks_.size()));
  if (inserted) blocks_.emplace_back();
  const uint32_t b = it->second;
  Block& block = blocks_[b];
  block.surfels.push_back(s);
  Extend(block, s);
  if (!IsStable(s)) blocks_with_unstable_.insert(b);
  ++size_;
  return MakeHandle(b, static_cast<uint32_t>(block.surfels.size() - 1));
}

void SurfelMap::NoteUpdated(SurfelHandle h) {
  Block& b = blocks_[HandleBlock(h)];
  Extend(b, b.surfels[HandleSlot(h)]);
}

void SurfelMap::Remove(std::vector<SurfelHandle> handles) {
  // Descending slots per block make swap-with-last removal safe.
  std::sort(handles.begin(), handles.end(), std::greater<>());
  handles.erase(std::unique(handles.begin(), handles.end()), handles.end());
  for (SurfelHandle h : handles) {
    Block& b = blocks_[HandleBlock(h)];
    const uint32_t slot = HandleSlot(h);
    if (slot >= b.surfels.size()) continue;
    b.surfels[slot] = b.surfels.back();
    b.surfels.pop_back();
    --size_;
  }
}

size_t SurfelMap::RemoveTimedOutUnstable(int now, int timeout) {
  size_t removed = 0;
  for (auto it = blocks_with_unstable_.begin(); it != blocks_with_unstable_.end();) {
    Block& b = blocks_[*it];
    const size_t before = b.surfels.size();
    bool any_unstable = false;
    auto keep_end = std::remove_if(b.surfels.begin(), b.surfels.end(), [&](const Surfel& s) {
      if (IsStable(s)) return false;
      if (now - s.t > timeout) return true;
      any_unstable = true;
      return false;
    });
    b.surfels.erase(keep_end, b.surfels.end());
    removed += before - b.surfels.size();
    it = any_unstable ? std::next(it) : blocks_with_unstable_.erase(it);
  }
  size_ -= removed;
  return removed;
}

std::vector<uint32_t> SurfelMap::BlocksInView(const geometry::PinholeCamera& camera,
                                              const geometry::SE3& T_world_cam, float min_depth,
                                              float max_depth, int now, TimeFilter filter) const {
  const geometry::SE3 T_cam_world = T_world_cam.Inverse();
  const Eigen::Matrix3f R = T_cam_world.RotationMatrix().cast<float>();
  const Eigen::Vector3f t = T_cam_world.Translation().cast<float>();
  // Side planes of the frustum through the image borders: a point is inside when a.x + b z >= 0.
  const float left = static_cast<float>((-0.5 - camera.cx()) / camera.fx());
  const float right = static_cast<float>((camera.width() - 0.5 - camera.cx()) / camera.fx());
  const float top = static_cast<float>((-0.5 - camera.cy()) / camera.fy());
  const float bottom = static_cast<float>((camera.height() - 0.5 - camera.cy()) / camera.fy());
  std::vector<uint32_t> out;
  for (uint32_t i = 0; i < blocks_.size(); ++i) {
    const Block& b = blocks_[i];
    if (b.surfels.empty()) continue;
    if (filter == TimeFilter::kActive && now - b.max_t > options_.time_window) continue;
    if (filter == TimeFilter::kInactive && now - b.min_t <= options_.time_window) continue;
    // A block is outside when all 8 corners are beyond one of the 6 planes.
    int out_near = 0, out_far = 0, out_l = 0, out_r = 0, out_t = 0, out_b = 0;
    for (int c = 0; c < 8; ++c) {
      const Eigen::Vector3f pw((c & 1) ? b.hi.x() : b.lo.x(), (c & 2) ? b.hi.y() : b.lo.y(),
                               (c & 4) ? b.hi.z() : b.lo.z());
      const Eigen::Vector3f p = R * pw + t;
      out_near += p.z() < min_depth;
      out_far += p.z() > max_depth;
      out_l += p.x() < left * p.z();
      out_r += p.x() > right * p.z();
      out_t += p.y() < top * p.z();
      out_b += p.y() > bottom * p.z();
    }
    if (out_near == 8 || out_far == 8 || out_l == 8 || out_r == 8 || out_t == 8 || out_b == 8) {
      continue;
    }
    out.push_back(i);
  }
  return out;
}

void SurfelMap::Transform(const std::function<void(Surfel&)>& fn) {
  std::vector<Surfel> moved;
  moved.reserve(size_);
  for (const Block& b : blocks_) {
    for (const Surfel& s : b.surfels) {
      Surfel c = s;
      fn(c);
      if (!c.position.allFinite() || !c.normal.allFinite() || !std::isfinite(c.radius)) {
        throw std::invalid_argument(
            "SurfelMap::Transform: the function made a position/normal/radius non-finite");
      }
      moved.push_back(c);
    }
  }
  // Moved surfels may cross block borders, and bounds never shrink: rebuild the whole index.
  blocks_.clear();
  block_of_key_.clear();
  blocks_with_unstable_.clear();
  size_ = 0;
  for (const Surfel& s : moved) Add(s);
}

size_t SurfelMap::CountStable() const {
  size_t n = 0;
  ForEach([&](const Surfel& s) { n += IsStable(s); });
  return n;
}

std::vector<uint64_t> SurfelMap::BlockKeys() const {
  std::vector<uint64_t> keys(blocks_.size());
  for (const auto& [key, b] : block_of_key_) keys[b] = key;
  return keys;
}

SurfelMap SurfelMap::FromBlocks(SurfelMapOptions options, std::vector<Block> blocks,
                                const std::vector<uint64_t>& keys) {
  if (keys.size() != blocks.size()) {
    throw std::invalid_argument("SurfelMap::FromBlocks: one key per block expected");
  }
  SurfelMap map(options);
  for (uint32_t b = 0; b < blocks.size(); ++b) {
    if (keys[b] >= (1ull << 63) || !map.block_of_key_.emplace(keys[b], b).second) {
      throw std::invalid_argument("SurfelMap::FromBlocks: bad or duplicate block key " +
                                  std::to_string(keys[b]));
    }
    for (const Surfel& s : blocks[b].surfels) {
      if (!s.position.allFinite() || !s.normal.allFinite() || !std::isfinite(s.radius)) {
        throw std::invalid_argument("SurfelMap::FromBlocks: non-finite position/normal/radius");
      }
      if (!map.IsStable(s)) map.blocks_with_unstable_.insert(b);
    }
    map.size_ += blocks[b].surfels.size();
  }
  map.blocks_ = std::move(blocks);
  return map;
}

}  // namespace hsdslam::dense
