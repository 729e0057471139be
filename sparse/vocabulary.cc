#include "sparse/vocabulary.h"

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstring>
#include <fstream>
#include <iterator>
#include <limits>
#include <numeric>
#include <random>
#include <stdexcept>
#include <string>

#include <tbb/parallel_for.h>

#include "io/error.h"
#include "sparse/orb_extractor.h"

namespace hsdslam::sparse {
namespace {

constexpr int kBytes = 32;
constexpr int kBits = 256;
constexpr char kMagic[8] = {'H', 'S', 'D', 'S', 'V', 'O', 'C', '\0'};
constexpr uint32_t kFormatVersion = 1;
constexpr size_t kHeaderBytes = 8 + 4 * 4;
constexpr size_t kNodeBytes = 4 + kBytes + 8;

static_assert(std::endian::native == std::endian::little,
              "the vocabulary file format is written as little-endian memory");

uint64_t SplitMix64(uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

uint64_t Fnv1a(const char* data, size_t n) {
  uint64_t h = 0xcbf29ce484222325ULL;
  for (size_t i = 0; i < n; ++i) {
    h ^= static_cast<uint8_t>(data[i]);
    h *= 0x100000001b3ULL;
  }
  return h;
}

using Descriptor = std::array<uint8_t, kBytes>;

struct Cluster {
  Descriptor centre;
  std::vector<uint32_t> members;
};

// Index of the nearest centre; ties go to the lowest index so that results never depend on order.
int Nearest(const uint8_t* d, const std::vector<Descriptor>& centres) {
  int best = 0;
  int best_dist = std::numeric_limits<int>::max();
  for (int c = 0; c < static_cast<int>(centres.size()); ++c) {
    const int dist = HammingDistance(d, centres[c].data());
    if (dist < best_dist) {
      best_dist = dist;
      best = c;
    }
  }
  return best;
}

// One k-majority clustering of `members` (indices into `data`).
std::vector<Cluster> KMajority(const std::vector<Descriptor>& data,
                               const std::vector<uint32_t>& members, int k, int iterations,
                               uint64_t seed) {
  std::vector<Cluster> clusters;
  const size_t n = members.size();
  if (n <= static_cast<size_t>(k)) {
    // Few members: each distinct descriptor is a cluster of its own.
    for (uint32_t m : members) {
      auto it = std::find_if(clusters.begin(), clusters.end(),
                             [&](const Cluster& c) { return c.centre == data[m]; });
      if (it == clusters.end()) {
        clusters.push_back({data[m], {m}});
      } else {
        it->members.push_back(m);
      }
    }
    return clusters;
  }

  // k-means++ seeding: each new centre drawn with probability proportional to D^2.
  std::mt19937_64 rng(seed);
  std::vector<Descriptor> centres;
  centres.push_back(data[members[rng() % n]]);
  std::vector<uint64_t> d2(n);
  for (size_t i = 0; i < n; ++i) {
    const uint64_t d = HammingDistance(data[members[i]].data(), centres[0].data());
    d2[i] = d * d;
  }
  while (static_cast<int>(centres.size()) < k) {
    const uint64_t total = std::accumulate(d2.begin(), d2.end(), uint64_t{0});
    if (total == 0) break;  // every member coincides with a centre
    uint64_t r = rng() % total;
    size_t pick = 0;
    while (r >= d2[pick]) {
      r -= d2[pick];
      ++pick;
    }
    centres.push_back(data[members[pick]]);
    for (size_t i = 0; i < n; ++i) {
      const uint64_t d = HammingDistance(data[members[i]].data(), centres.back().data());
      d2[i] = std::min(d2[i], d * d);
    }
  }

  const int kc = static_cast<int>(centres.size());
  std::vector<int> assign(n, -1);
  auto assign_all = [&]() {
    bool changed = false;
    for (size_t i = 0; i < n; ++i) {
      const int c = Nearest(data[members[i]].data(), centres);
      if (c != assign[i]) {
        assign[i] = c;
        changed = true;
      }
    }
    return changed;
  };
  assign_all();
  std::vector<int> counts(static_cast<size_t>(kc) * kBits);
  std::vector<int> sizes(kc);
  for (int it = 0; it < iterations; ++it) {
    // Majority vote per bit: a centre bit is 1 when at least ceil(n_c / 2) members have it.
    std::fill(counts.begin(), counts.end(), 0);
    std::fill(sizes.begin(), sizes.end(), 0);
    for (size_t i = 0; i < n; ++i) {
      int* cnt = &counts[static_cast<size_t>(assign[i]) * kBits];
      const uint8_t* d = data[members[i]].data();
      for (int b = 0; b < kBytes; ++b) {
        for (int bit = 0; bit < 8; ++bit) cnt[b * 8 + bit] += (d[b] >> bit) & 1;
      }
      ++sizes[assign[i]];
    }
    for (int c = 0; c < kc; ++c) {
      if (sizes[c] == 0) continue;  // keeps its old centre; dropped below if still empty
      const int* cnt = &counts[static_cast<size_t>(c) * kBits];
      Descriptor centre{};
      for (int b = 0; b < kBytes; ++b) {
        uint8_t byte = 0;
        for (int bit = 0; bit < 8; ++bit) {
          if (2 * cnt[b * 8 + bit] >= sizes[c]) byte |= static_cast<uint8_t>(1u << bit);
        }
        centre[b] = byte;
      }
      centres[c] = centre;
    }
    if (!assign_all()) break;
  }

  clusters.resize(kc);
  for (int c = 0; c < kc; ++c) clusters[c].centre = centres[c];
  for (size_t i = 0; i < n; ++i) clusters[assign[i]].members.push_back(members[i]);
  std::erase_if(clusters, [](const Cluster& c) { return c.members.empty(); });
  return clusters;
}

bool AllIdentical(const std::vector<Descriptor>& data, const std::vector<uint32_t>& members) {
  for (uint32_t m : members) {
    if (data[m] != data[members.front()]) return false;
  }
  return true;
}

void CheckDescriptorMatrix(const cv::Mat& d, const char* what) {
  if (d.empty()) return;
  if (d.type() != CV_8UC1 || d.cols != kBytes) {
    throw std::invalid_argument(std::string(what) +
                                ": descriptors must be N x 32 CV_8UC1 (256-bit ORB)");
  }
}

template <typename T>
void Put(std::string* out, T value) {
  out->append(reinterpret_cast<const char*>(&value), sizeof(T));
}

template <typename T>
T Get(const std::string& in, size_t* pos) {
  T value;
  std::memcpy(&value, in.data() + *pos, sizeof(T));
  *pos += sizeof(T);
  return value;
}

}  // namespace

void VocabularyOptions::Check() const {
  if (branching < 2 || branching > 256) {
    throw std::invalid_argument("VocabularyOptions: branching must be in [2, 256], got " +
                                std::to_string(branching));
  }
  if (depth < 1 || depth > 16) {
    throw std::invalid_argument("VocabularyOptions: depth must be in [1, 16], got " +
                                std::to_string(depth));
  }
  if (std::pow(static_cast<double>(branching), depth) > 1e8) {
    throw std::invalid_argument("VocabularyOptions: branching^depth must not exceed 1e8 words");
  }
  if (kmeans_iterations < 1) {
    throw std::invalid_argument("VocabularyOptions: kmeans_iterations must be >= 1, got " +
                                std::to_string(kmeans_iterations));
  }
}

Vocabulary Vocabulary::Train(const std::vector<cv::Mat>& descriptors_per_image,
                             const VocabularyOptions& o) {
  o.Check();
  std::vector<Descriptor> data;
  for (const cv::Mat& d : descriptors_per_image) {
    CheckDescriptorMatrix(d, "Vocabulary::Train");
    for (int r = 0; r < d.rows; ++r) {
      Descriptor desc;
      std::memcpy(desc.data(), d.ptr<uint8_t>(r), kBytes);
      data.push_back(desc);
    }
  }
  if (data.empty()) throw std::invalid_argument("Vocabulary::Train: no descriptors to train on");
  const auto num_images = std::count_if(descriptors_per_image.begin(), descriptors_per_image.end(),
                                        [](const cv::Mat& d) { return !d.empty(); });
  if (num_images < 2) {
    // idf = log(N / N_i) is 0 for every word when N = 1: all bags of words would be empty.
    throw std::invalid_argument(
        "Vocabulary::Train: need descriptors from at least 2 images to learn idf weights");
  }
  if (data.size() > std::numeric_limits<uint32_t>::max()) {
    throw std::invalid_argument("Vocabulary::Train: too many descriptors");
  }

  Vocabulary voc;
  voc.branching_ = o.branching;
  voc.depth_ = o.depth;
  voc.nodes_.emplace_back();  // root

  // Level by level, so that node ids (and the result) do not depend on the parallel schedule.
  std::vector<uint32_t> frontier = {0};
  std::vector<std::vector<uint32_t>> frontier_members(1);
  frontier_members[0].resize(data.size());
  std::iota(frontier_members[0].begin(), frontier_members[0].end(), 0u);
  for (int level = 0; level < o.depth && !frontier.empty(); ++level) {
    std::vector<std::vector<Cluster>> results(frontier.size());
    auto cluster_one = [&](size_t f) {
      const uint32_t node = frontier[f];
      const auto& members = frontier_members[f];
      // A node whose members all coincide has nothing left to separate: it stays a leaf.
      if (members.size() <= 1 || AllIdentical(data, members)) return;
      results[f] = KMajority(data, members, o.branching, o.kmeans_iterations,
                             SplitMix64(o.seed ^ SplitMix64(node)));
    };
    if (o.parallel) {
      tbb::parallel_for(size_t{0}, frontier.size(), cluster_one);
    } else {
      for (size_t f = 0; f < frontier.size(); ++f) cluster_one(f);
    }
    std::vector<uint32_t> next;
    std::vector<std::vector<uint32_t>> next_members;
    for (size_t f = 0; f < frontier.size(); ++f) {
      for (Cluster& c : results[f]) {
        const auto id = static_cast<uint32_t>(voc.nodes_.size());
        Node child;
        child.parent = frontier[f];
        child.depth = level + 1;
        std::memcpy(child.descriptor, c.centre.data(), kBytes);
        voc.nodes_.push_back(std::move(child));
        voc.nodes_[frontier[f]].children.push_back(id);
        next.push_back(id);
        next_members.push_back(std::move(c.members));
      }
    }
    frontier = std::move(next);
    frontier_members = std::move(next_members);
  }
  voc.IndexWords();

  // idf_i = log(N / N_i), N_i = number of training images in which word i occurs.
  std::vector<uint32_t> doc_count(voc.NumWords(), 0);
  size_t num_docs = 0;
  std::vector<uint32_t> last_doc(voc.NumWords(), std::numeric_limits<uint32_t>::max());
  for (size_t img = 0; img < descriptors_per_image.size(); ++img) {
    const cv::Mat& d = descriptors_per_image[img];
    if (d.empty()) continue;
    ++num_docs;
    for (int r = 0; r < d.rows; ++r) {
      const uint32_t w = voc.WordOf(d.ptr<uint8_t>(r));
      if (last_doc[w] != img) {
        last_doc[w] = static_cast<uint32_t>(img);
        ++doc_count[w];
      }
    }
  }
  for (size_t w = 0; w < voc.NumWords(); ++w) {
    // A word no training image reaches is treated as the rarest possible.
    const double ni = std::max<uint32_t>(doc_count[w], 1);
    voc.nodes_[voc.word_nodes_[w]].weight = std::log(static_cast<double>(num_docs) / ni);
  }
  return voc;
}

void Vocabulary::IndexWords() {
  word_nodes_.clear();
  for (uint32_t i = 0; i < nodes_.size(); ++i) {
    if (nodes_[i].children.empty() && (i != 0 || nodes_.size() == 1)) {
      nodes_[i].word = static_cast<uint32_t>(word_nodes_.size());
      word_nodes_.push_back(i);
    }
  }
}

uint32_t Vocabulary::Descend(const uint8_t* descriptor, int ancestor_depth,
                             uint32_t* ancestor) const {
  uint32_t node = 0;
  uint32_t anc = 0;
  while (!nodes_[node].children.empty()) {
    uint32_t best = nodes_[node].children.front();
    int best_dist = std::numeric_limits<int>::max();
    for (uint32_t c : nodes_[node].children) {
      const int dist = HammingDistance(descriptor, nodes_[c].descriptor);
      if (dist < best_dist) {
        best_dist = dist;
        best = c;
      }
    }
    node = best;
    // The node at ancestor_depth, or the leaf when the branch ends above it.
    if (nodes_[node].depth <= ancestor_depth) anc = node;
  }
  if (ancestor != nullptr) *ancestor = anc;
  return node;
}

uint32_t Vocabulary::WordOf(const uint8_t* descriptor, double* weight) const {
  if (Empty()) throw std::logic_error("Vocabulary::WordOf: empty vocabulary");
  const uint32_t leaf = Descend(descriptor, 0, nullptr);
  if (weight != nullptr) *weight = nodes_[leaf].weight;
  return nodes_[leaf].word;
}

double Vocabulary::WordWeight(uint32_t word) const {
  if (word >= word_nodes_.size()) throw std::out_of_range("Vocabulary::WordWeight: bad word id");
  return nodes_[word_nodes_[word]].weight;
}

void Vocabulary::Transform(const cv::Mat& descriptors, BowVector* bow, FeatureVector* features,
                           int levels_up) const {
  if (bow == nullptr) throw std::invalid_argument("Vocabulary::Transform: null bow");
  bow->clear();
  if (features != nullptr) features->clear();
  if (Empty() || descriptors.empty()) return;
  CheckDescriptorMatrix(descriptors, "Vocabulary::Transform");
  const int ancestor_depth = std::max(0, depth_ - levels_up);
  for (int i = 0; i < descriptors.rows; ++i) {
    uint32_t ancestor = 0;
    const uint32_t leaf = Descend(descriptors.ptr<uint8_t>(i), ancestor_depth, &ancestor);
    const double w = nodes_[leaf].weight;
    // Words present in every training image carry no information (idf 0).
    if (!(w > 0.0)) continue;
    (*bow)[nodes_[leaf].word] += w;
    if (features != nullptr) (*features)[ancestor].push_back(i);
  }
  double sum = 0.0;
  for (const auto& [word, w] : *bow) sum += std::abs(w);
  if (sum > 0.0) {
    for (auto& [word, w] : *bow) w /= sum;
  }
}

double Vocabulary::Score(const BowVector& a, const BowVector& b) {
  // Over common words only: |a|_1 = |b|_1 = 1 makes the rest of |a - b|_1 cancel.
  double s = 0.0;
  auto ia = a.begin();
  auto ib = b.begin();
  while (ia != a.end() && ib != b.end()) {
    if (ia->first < ib->first) {
      ++ia;
    } else if (ib->first < ia->first) {
      ++ib;
    } else {
      s += std::abs(ia->second) + std::abs(ib->second) - std::abs(ia->second - ib->second);
      ++ia;
      ++ib;
    }
  }
  return std::clamp(0.5 * s, 0.0, 1.0);
}

void Vocabulary::Save(const std::filesystem::path& file) const {
  std::string buf;
  buf.reserve(kHeaderBytes + nodes_.size() * kNodeBytes + 8);
  buf.append(kMagic, sizeof(kMagic));
  Put<uint32_t>(&buf, kFormatVersion);
  Put<uint32_t>(&buf, static_cast<uint32_t>(branching_));
  Put<uint32_t>(&buf, static_cast<uint32_t>(depth_));
  Put<uint32_t>(&buf, static_cast<uint32_t>(nodes_.size()));
  for (const Node& n : nodes_) {
    Put<uint32_t>(&buf, n.parent);
    buf.append(reinterpret_cast<const char*>(n.descriptor), kBytes);
    Put<double>(&buf, n.children.empty() ? n.weight : 0.0);
  }
  Put<uint64_t>(&buf, Fnv1a(buf.data(), buf.size()));
  std::ofstream out(file, std::ios::binary | std::ios::trunc);
  if (!out) throw io::IoError(file, "cannot open for writing");
  out.write(buf.data(), static_cast<std::streamsize>(buf.size()));
  out.close();
  if (!out) throw io::IoError(file, "write failed");
}

Vocabulary Vocabulary::Load(const std::filesystem::path& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) throw io::IoError(file, "cannot open vocabulary file");
  const std::string buf((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (in.bad()) throw io::IoError(file, "read failed");
  if (buf.size() < kHeaderBytes + 8 || std::memcmp(buf.data(), kMagic, sizeof(kMagic)) != 0) {
    throw io::IoError(file, "not an hsdslam vocabulary (bad magic or too short)");
  }
  size_t pos = sizeof(kMagic);
  const auto version = Get<uint32_t>(buf, &pos);
  if (version != kFormatVersion) {
    throw io::IoError(file, "unsupported vocabulary format version " + std::to_string(version));
  }
  const auto branching = Get<uint32_t>(buf, &pos);
  const auto depth = Get<uint32_t>(buf, &pos);
  const auto num_nodes = Get<uint32_t>(buf, &pos);
  if (branching < 2 || branching > 256 || depth < 1 || depth > 16 || num_nodes < 1) {
    throw io::IoError(file, "implausible vocabulary header (branching " +
                                std::to_string(branching) + ", depth " + std::to_string(depth) +
                                ", nodes " + std::to_string(num_nodes) + ")");
  }
  const size_t expected = kHeaderBytes + static_cast<size_t>(num_nodes) * kNodeBytes + 8;
  if (buf.size() != expected) {
    throw io::IoError(file, "vocabulary file has " + std::to_string(buf.size()) +
                                " bytes, expected " + std::to_string(expected) +
                                (buf.size() < expected ? " (truncated)" : " (trailing data)"));
  }
  size_t checksum_pos = expected - 8;
  const auto stored = Get<uint64_t>(buf, &checksum_pos);
  if (stored != Fnv1a(buf.data(), expected - 8)) {
    throw io::IoError(file, "vocabulary checksum mismatch (corrupt file)");
  }

  Vocabulary voc;
  voc.branching_ = static_cast<int>(branching);
  voc.depth_ = static_cast<int>(depth);
  voc.nodes_.resize(num_nodes);
  for (uint32_t i = 0; i < num_nodes; ++i) {
    Node& n = voc.nodes_[i];
    n.parent = Get<uint32_t>(buf, &pos);
    std::memcpy(n.descriptor, buf.data() + pos, kBytes);
    pos += kBytes;
    n.weight = Get<double>(buf, &pos);
    // Nodes are stored breadth first: a parent always precedes its children.
    if ((i == 0 && n.parent != 0) || (i > 0 && n.parent >= i)) {
      throw io::IoError(file, "bad parent index at node " + std::to_string(i));
    }
    if (!std::isfinite(n.weight) || n.weight < 0.0) {
      throw io::IoError(file, "bad word weight at node " + std::to_string(i));
    }
    if (i > 0) {
      Node& parent = voc.nodes_[n.parent];
      n.depth = parent.depth + 1;
      parent.children.push_back(i);
      if (n.depth > voc.depth_ || parent.children.size() > branching) {
        throw io::IoError(file, "tree structure inconsistent with the header at node " +
                                    std::to_string(i));
      }
    }
  }
  voc.IndexWords();
  return voc;
}

Vocabulary TrainFromImages(const std::vector<cv::Mat>& grays, const OrbExtractor& extractor,
                           const VocabularyOptions& options) {
  options.Check();
  std::vector<cv::Mat> descriptors(grays.size());
  tbb::parallel_for(size_t{0}, grays.size(), [&](size_t i) {
    std::vector<cv::KeyPoint> kps;
    extractor.Extract(grays[i], &kps, &descriptors[i]);
  });
  return Vocabulary::Train(descriptors, options);
}

}  // namespace hsdslam::sparse
