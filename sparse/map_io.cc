#include "sparse/map_io.h"

#include <cmath>
#include <string>

#include "io/binary_archive.h"

namespace hsdslam::sparse {

namespace {

constexpr io::Magic kMagic{'H', 'S', 'D', 'S', 'P', 'R', 'S', '1'};
constexpr uint64_t kNone = UINT64_MAX;
constexpr size_t kKeyPointBytes = 2 * 28 + 8 + 32 + 8;  // keys, keys_un, depth/u_right, desc, point
constexpr size_t kKeyFrameMinBytes = 8 * 3 + 7 * 8 + 8 + 1 + 8 * 4 + 1;
constexpr size_t kPointMinBytes = 8 + 24 + 8 + 4 + 24 + 16 + 1 + 16 + 8;

uint64_t VocabularyFingerprint(const Vocabulary& v) {
  io::ByteWriter w;
  w.Put<uint64_t>(v.NumWords());
  w.Put<uint64_t>(v.NumNodes());
  w.Put<int32_t>(v.Branching());
  w.Put<int32_t>(v.Depth());
  for (uint32_t word = 0; word < v.NumWords(); ++word) w.Put<double>(v.WordWeight(word));
  return io::Fnv1a64(w.bytes().data(), w.bytes().size());
}

uint64_t CalibrationFingerprint(const Calibration& c) {
  io::ByteWriter w;
  w.Put<int32_t>(c.camera.width());
  w.Put<int32_t>(c.camera.height());
  for (double d : {c.fx, c.fy, c.cx, c.cy, c.bf, c.th_depth, c.scale_factor}) w.Put<double>(d);
  w.Put<int32_t>(c.num_levels);
  return io::Fnv1a64(w.bytes().data(), w.bytes().size());
}

void PutKeyPoint(io::ByteWriter& w, const cv::KeyPoint& k) {
  for (float f : {k.pt.x, k.pt.y, k.size, k.angle, k.response}) w.Put<float>(f);
  w.Put<int32_t>(k.octave);
  w.Put<int32_t>(k.class_id);
}

cv::KeyPoint GetKeyPoint(io::ByteReader& r, int num_levels) {
  cv::KeyPoint k;
  k.pt.x = r.Get<float>();
  k.pt.y = r.Get<float>();
  k.size = r.Get<float>();
  k.angle = r.Get<float>();
  k.response = r.Get<float>();
  k.octave = r.Get<int32_t>();
  k.class_id = r.Get<int32_t>();
  if (k.octave < 0 || k.octave >= num_levels || !std::isfinite(k.pt.x) || !std::isfinite(k.pt.y)) {
    r.Fail("keypoint with a bad octave or position");
  }
  return k;
}

template <int N>
void PutVec(io::ByteWriter& w, const Eigen::Matrix<double, N, 1>& v) {
  for (int i = 0; i < N; ++i) w.Put<double>(v[i]);
}

template <int N>
Eigen::Matrix<double, N, 1> GetVec(io::ByteReader& r) {
  Eigen::Matrix<double, N, 1> v;
  for (int i = 0; i < N; ++i) v[i] = r.Get<double>();
  if (!v.allFinite()) r.Fail("non-finite vector");
  return v;
}

}  // namespace

// Reads and writes the private state of keyframes, points and the map (friend of all three).
struct MapCodec {
  static void PutFeatures(io::ByteWriter& w, const KeyFrame& kf);
  static std::shared_ptr<Features> GetFeatures(io::ByteReader& r,
                                               std::shared_ptr<const Calibration> calib);
  static void PutKeyFrame(io::ByteWriter& w, const Map& map, const KeyFrame& kf);
  static std::shared_ptr<KeyFrame> GetKeyFrame(io::ByteReader& r,
                                               std::shared_ptr<const Calibration> calib,
                                               std::vector<uint64_t>* point_ids,
                                               std::vector<uint64_t>* children, uint64_t* parent);
  static void PutPoint(io::ByteWriter& w, const MapPoint& mp);
  static std::shared_ptr<MapPoint> GetPoint(io::ByteReader& r);
  static void Encode(io::ByteWriter& w, const Map& map);
  static void Decode(io::ByteReader& r, std::shared_ptr<const Calibration> calib, Map* map);
  static void Link(io::ByteReader& r, Map* map, const std::vector<std::vector<uint64_t>>& points,
                   const std::vector<std::vector<uint64_t>>& children,
                   const std::vector<uint64_t>& parents);
};

void MapCodec::PutFeatures(io::ByteWriter& w, const KeyFrame& kf) {
  const Features& f = kf.features();
  w.Put<uint64_t>(f.N());
  for (size_t i = 0; i < f.N(); ++i) {
    PutKeyPoint(w, f.keys[i]);
    PutKeyPoint(w, f.keys_un[i]);
    w.Put<float>(f.depth[i]);
    w.Put<float>(f.u_right[i]);
    w.PutBytes(f.Descriptor(i), 32);
  }
  w.Put<uint8_t>(f.has_bow ? 1 : 0);
  w.Put<uint64_t>(f.bow.size());
  for (const auto& [word, weight] : f.bow) {
    w.Put<uint32_t>(word);
    w.Put<double>(weight);
  }
  w.Put<uint64_t>(f.feature_vector.size());
  for (const auto& [node, idx] : f.feature_vector) {
    w.Put<uint32_t>(node);
    w.Put<uint64_t>(idx.size());
    for (int i : idx) w.Put<int32_t>(i);
  }
}

std::shared_ptr<Features> MapCodec::GetFeatures(io::ByteReader& r,
                                                std::shared_ptr<const Calibration> calib) {
  auto f = std::make_shared<Features>();
  f->calib = std::move(calib);
  const uint64_t n = r.GetCount(kKeyPointBytes, "keypoint", 1u << 24);
  f->descriptors = cv::Mat(static_cast<int>(n), 32, CV_8UC1);
  for (uint64_t i = 0; i < n; ++i) {
    f->keys.push_back(GetKeyPoint(r, f->calib->num_levels));
    f->keys_un.push_back(GetKeyPoint(r, f->calib->num_levels));
    f->depth.push_back(r.Get<float>());
    f->u_right.push_back(r.Get<float>());
    r.GetBytes(f->descriptors.ptr<uint8_t>(static_cast<int>(i)), 32);
  }
  f->has_bow = r.Get<uint8_t>() != 0;
  const uint64_t words = r.GetCount(12, "word");
  for (uint64_t i = 0; i < words; ++i) {
    const auto word = r.Get<uint32_t>();
    f->bow[word] = r.Get<double>();
  }
  const uint64_t nodes = r.GetCount(12, "node");
  for (uint64_t i = 0; i < nodes; ++i) {
    std::vector<int>& idx = f->feature_vector[r.Get<uint32_t>()];
    const uint64_t m = r.GetCount(4, "feature index");
    for (uint64_t j = 0; j < m; ++j) {
      idx.push_back(r.Get<int32_t>());
      if (idx.back() < 0 || static_cast<uint64_t>(idx.back()) >= n) r.Fail("bad feature index");
    }
  }
  f->AssignToGrid();
  return f;
}

void MapCodec::PutKeyFrame(io::ByteWriter& w, const Map& map, const KeyFrame& kf) {
  w.Put<uint64_t>(kf.id_);
  w.Put<uint64_t>(kf.frame_index_);
  w.Put<double>(kf.timestamp_);
  PutPose(w, kf.T_cam_world_);
  PutFeatures(w, kf);
  for (const auto& mp : kf.map_points_) {
    // Only points still in the map: a culled point may linger in a slot until the next update.
    const bool kept = mp && !mp->bad() && map.map_points_.count(mp->id()) != 0;
    w.Put<uint64_t>(kept ? mp->id() : kNone);
  }
  w.Put<uint64_t>(kf.weights_.size());
  for (const auto& [id, weight] : kf.weights_) {
    w.Put<uint64_t>(id);
    w.Put<int32_t>(weight);
  }
  const auto parent = kf.parent_.lock();
  w.Put<uint64_t>(parent ? parent->id() : kNone);
  const std::vector<std::shared_ptr<KeyFrame>> children = kf.children();
  w.Put<uint64_t>(children.size());
  for (const auto& c : children) w.Put<uint64_t>(c->id());
  w.Put<uint8_t>(kf.first_connection_ ? 1 : 0);
}

std::shared_ptr<KeyFrame> MapCodec::GetKeyFrame(io::ByteReader& r,
                                                std::shared_ptr<const Calibration> calib,
                                                std::vector<uint64_t>* point_ids,
                                                std::vector<uint64_t>* children, uint64_t* parent) {
  const auto id = r.Get<uint64_t>();
  Frame frame;
  frame.index = r.Get<uint64_t>();
  frame.timestamp = r.Get<double>();
  const geometry::SE3 T_cam_world = GetPose(r);
  frame = Frame(GetFeatures(r, std::move(calib)), frame.index, frame.timestamp);
  auto kf = std::make_shared<KeyFrame>(id, frame);
  kf->T_cam_world_ = T_cam_world;
  kf->T_world_cam_ = T_cam_world.Inverse();
  kf->map_points_.assign(kf->N(), nullptr);
  point_ids->resize(kf->N());
  for (uint64_t& p : *point_ids) p = r.Get<uint64_t>();
  const uint64_t edges = r.GetCount(12, "covisibility edge");
  for (uint64_t i = 0; i < edges; ++i) {
    const auto other = r.Get<uint64_t>();
    kf->weights_[other] = r.Get<int32_t>();
  }
  *parent = r.Get<uint64_t>();
  children->resize(r.GetCount(8, "child"));
  for (uint64_t& c : *children) c = r.Get<uint64_t>();
  kf->first_connection_ = r.Get<uint8_t>() != 0;
  return kf;
}

void MapCodec::PutPoint(io::ByteWriter& w, const MapPoint& mp) {
  w.Put<uint64_t>(mp.id_);
  PutVec<3>(w, mp.position_);
  w.Put<uint64_t>(mp.observations_.size());
  for (const auto& [kf_id, idx] : mp.observations_) {
    w.Put<uint64_t>(kf_id);
    w.Put<int32_t>(idx);
  }
  w.Put<int32_t>(mp.num_obs_);
  PutVec<3>(w, mp.normal_);
  w.Put<double>(mp.min_distance_);
  w.Put<double>(mp.max_distance_);
  const bool has_desc = mp.descriptor_.total() == 32;
  w.Put<uint8_t>(has_desc ? 1 : 0);
  if (has_desc) w.PutBytes(mp.descriptor_.ptr<uint8_t>(), 32);
  w.Put<uint64_t>(mp.reference_kf_id_);
  w.Put<uint64_t>(mp.first_kf_id_);
  w.Put<int32_t>(mp.visible_);
  w.Put<int32_t>(mp.found_);
}

std::shared_ptr<MapPoint> MapCodec::GetPoint(io::ByteReader& r) {
  const auto id = r.Get<uint64_t>();
  const Eigen::Vector3d position = GetVec<3>(r);
  auto mp = std::make_shared<MapPoint>(id, position, 0);
  const uint64_t n = r.GetCount(12, "observation");
  for (uint64_t i = 0; i < n; ++i) {
    const auto kf_id = r.Get<uint64_t>();
    mp->observations_[kf_id] = r.Get<int32_t>();
  }
  mp->num_obs_ = r.Get<int32_t>();
  mp->normal_ = GetVec<3>(r);
  mp->min_distance_ = r.Get<double>();
  mp->max_distance_ = r.Get<double>();
  if (r.Get<uint8_t>() != 0) {
    mp->descriptor_ = cv::Mat(1, 32, CV_8UC1);
    r.GetBytes(mp->descriptor_.ptr<uint8_t>(), 32);
  }
  mp->reference_kf_id_ = r.Get<uint64_t>();
  mp->first_kf_id_ = r.Get<uint64_t>();
  mp->visible_ = r.Get<int32_t>();
  mp->found_ = r.Get<int32_t>();
  return mp;
}

void MapCodec::Encode(io::ByteWriter& w, const Map& map) {
  w.Put<uint64_t>(map.next_kf_id_);
  w.Put<uint64_t>(map.next_mp_id_);
  w.Put<uint64_t>(map.initial_kf_id_.value_or(kNone));
  w.Put<uint64_t>(map.keyframes_.size());
  for (const auto& [id, kf] : map.keyframes_) PutKeyFrame(w, map, *kf);
  w.Put<uint64_t>(map.map_points_.size());
  for (const auto& [id, mp] : map.map_points_) PutPoint(w, *mp);
  // Sorted: the erased keyframes live in an unordered map.
  const std::map<uint64_t, ErasedKeyFrame> erased(map.erased_keyframes_.begin(),
                                                  map.erased_keyframes_.end());
  w.Put<uint64_t>(erased.size());
  for (const auto& [id, e] : erased) {
    w.Put<uint64_t>(id);
    w.Put<uint64_t>(e.parent_id);
    PutPose(w, e.T_cam_parent);
  }
}

void MapCodec::Decode(io::ByteReader& r, std::shared_ptr<const Calibration> calib, Map* map) {
  map->next_kf_id_ = r.Get<uint64_t>();
  map->next_mp_id_ = r.Get<uint64_t>();
  const auto initial = r.Get<uint64_t>();
  if (initial != kNone) map->initial_kf_id_ = initial;
  const uint64_t num_kf = r.GetCount(kKeyFrameMinBytes, "keyframe");
  std::vector<std::vector<uint64_t>> points(num_kf), children(num_kf);
  std::vector<uint64_t> parents(num_kf);
  for (uint64_t i = 0; i < num_kf; ++i) {
    auto kf = GetKeyFrame(r, calib, &points[i], &children[i], &parents[i]);
    if (kf->id() >= map->next_kf_id_ || !map->keyframes_.emplace(kf->id(), kf).second) {
      r.Fail("duplicate or out-of-range keyframe id " + std::to_string(kf->id()));
    }
  }
  const uint64_t num_mp = r.GetCount(kPointMinBytes, "map point");
  for (uint64_t i = 0; i < num_mp; ++i) {
    auto mp = GetPoint(r);
    if (mp->id() >= map->next_mp_id_ || !map->map_points_.emplace(mp->id(), mp).second) {
      r.Fail("duplicate or out-of-range map point id " + std::to_string(mp->id()));
    }
  }
  const uint64_t num_erased = r.GetCount(16 + 56, "erased keyframe");
  for (uint64_t i = 0; i < num_erased; ++i) {
    const auto id = r.Get<uint64_t>();
    ErasedKeyFrame e;
    e.parent_id = r.Get<uint64_t>();
    e.T_cam_parent = GetPose(r);
    map->erased_keyframes_[id] = e;
  }
  r.ExpectEnd();
  Link(r, map, points, children, parents);
}

// Resolves ids into pointers and checks that both sides of every link agree, so that the rest
// of the system never meets a dangling id or an index past a keyframe's keypoints.
void MapCodec::Link(io::ByteReader& r, Map* map, const std::vector<std::vector<uint64_t>>& points,
                    const std::vector<std::vector<uint64_t>>& children,
                    const std::vector<uint64_t>& parents) {
  if (map->initial_kf_id_ && map->keyframes_.count(*map->initial_kf_id_) == 0 &&
      !map->keyframes_.empty()) {
    r.Fail("the initial keyframe is missing");
  }
  size_t i = 0;
  for (auto& [id, kf] : map->keyframes_) {
    for (size_t k = 0; k < points[i].size(); ++k) {
      if (points[i][k] == kNone) continue;
      auto it = map->map_points_.find(points[i][k]);
      if (it == map->map_points_.end() || it->second->IndexIn(id) != static_cast<int>(k)) {
        r.Fail("keyframe " + std::to_string(id) + " names a point that does not observe it");
      }
      kf->map_points_[k] = it->second;
    }
    for (const auto& [other, w] : kf->weights_) {
      auto o = map->GetKeyFrame(other);
      if (!o || other == id) r.Fail("covisibility edge to a missing keyframe");
      kf->ordered_.emplace_back(w, o);
    }
    map->SortConnections(*kf);
    if (parents[i] != kNone) {
      kf->parent_ = map->GetKeyFrame(parents[i]);
      if (kf->parent_.expired()) r.Fail("spanning-tree parent missing");
    }
    for (uint64_t c : children[i]) {
      auto child = map->GetKeyFrame(c);
      if (!child) r.Fail("spanning-tree child missing");
      kf->children_[c] = child;
    }
    ++i;
  }
  for (const auto& [id, mp] : map->map_points_) {
    for (const auto& [kf_id, idx] : mp->observations_) {
      auto kf = map->GetKeyFrame(kf_id);
      if (!kf || idx < 0 || static_cast<size_t>(idx) >= kf->N() || kf->map_point(idx) != mp) {
        r.Fail("map point " + std::to_string(id) + " has an observation its keyframe lacks");
      }
    }
    if (!map->GetKeyFrame(mp->reference_kf_id_)) {
      r.Fail("map point " + std::to_string(id) + " without its reference keyframe");
    }
  }
}

std::vector<uint8_t> EncodeSparseMap(const Map& map, const Calibration& calib,
                                     const Vocabulary& vocabulary) {
  io::ByteWriter w;
  w.Put<uint64_t>(CalibrationFingerprint(calib));
  w.Put<uint64_t>(VocabularyFingerprint(vocabulary));
  MapCodec::Encode(w, map);
  return w.Take();
}

void DecodeSparseMap(const std::vector<uint8_t>& payload, const std::filesystem::path& file,
                     std::shared_ptr<const Calibration> calib, const Vocabulary& vocabulary,
                     Map* map, KeyFrameDatabase* database) {
  io::ByteReader r(payload, file);
  if (r.Get<uint64_t>() != CalibrationFingerprint(*calib)) {
    r.Fail("saved with another camera or ORB pyramid than this run's");
  }
  if (r.Get<uint64_t>() != VocabularyFingerprint(vocabulary)) {
    r.Fail("saved with another vocabulary than this run's");
  }
  try {
    MapCodec::Decode(r, std::move(calib), map);
  } catch (...) {
    map->Clear();
    throw;
  }
  database->Clear();
  for (const auto& kf : map->KeyFrames()) database->Add(kf->id(), kf->features().bow);
}

void SaveSparseMap(const std::filesystem::path& file, const Map& map, const Calibration& calib,
                   const Vocabulary& vocabulary) {
  io::WriteArchive(file, kMagic, kSparseMapVersion, EncodeSparseMap(map, calib, vocabulary));
}

void LoadSparseMap(const std::filesystem::path& file, std::shared_ptr<const Calibration> calib,
                   const Vocabulary& vocabulary, Map* map, KeyFrameDatabase* database) {
  DecodeSparseMap(io::ReadArchive(file, kMagic, kSparseMapVersion), file, std::move(calib),
                  vocabulary, map, database);
}

}  // namespace hsdslam::sparse
