#include "voxel.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <vector>

namespace msotq {
namespace {

// An open-addressing table (linear probing) from voxel key to the index of its accumulator.
// std::unordered_map, a heap node per voxel, took 1.28 ms on a sim LiDAR scan (13k points in
// 2.2k voxels at 0.2 m); this takes 0.82 ms. The closed loop downsamples each scan several times.
class VoxelIndex {
 public:
  explicit VoxelIndex(std::size_t expected) {
    std::size_t cap = 64;
    while (cap < 2 * expected) cap <<= 1;
    resize(cap);
  }

  // The accumulator index of key (x, y, z), or `next` after storing it there when new.
  std::size_t find_or_insert(std::int64_t x, std::int64_t y, std::int64_t z, std::size_t next) {
    if (2 * (size_ + 1) > slots_.size()) grow();
    std::size_t i = hash(x, y, z) & mask_;
    while (true) {
      Slot& s = slots_[i];
      if (s.index == kEmpty) {
        s = {x, y, z, next};
        ++size_;
        return next;
      }
      if (s.x == x && s.y == y && s.z == z) return s.index;
      i = (i + 1) & mask_;
    }
  }

 private:
  static constexpr std::size_t kEmpty = ~std::size_t{0};
  struct Slot { std::int64_t x, y, z; std::size_t index; };

  static std::size_t hash(std::int64_t x, std::int64_t y, std::int64_t z) {
    // Mix the three lattice coordinates (splitmix64's finaliser) so that neighbouring
    // voxels spread over the table instead of filling runs of it.
    std::uint64_t h = static_cast<std::uint64_t>(x) * 0x9E3779B97F4A7C15ULL;
    h ^= static_cast<std::uint64_t>(y) + 0x7F4A7C159E3779B9ULL + (h << 6) + (h >> 2);
    h ^= static_cast<std::uint64_t>(z) + 0x94D049BB133111EBULL + (h << 6) + (h >> 2);
    h ^= h >> 30; h *= 0xBF58476D1CE4E5B9ULL;
    h ^= h >> 27; h *= 0x94D049BB133111EBULL;
    h ^= h >> 31;
    return static_cast<std::size_t>(h);
  }

  void resize(std::size_t cap) {
    slots_.assign(cap, Slot{0, 0, 0, kEmpty});
    mask_ = cap - 1;
  }

  void grow() {
    std::vector<Slot> old;
    old.swap(slots_);
    resize(2 * old.size());
    size_ = 0;
    for (const Slot& s : old) {
      if (s.index != kEmpty) find_or_insert(s.x, s.y, s.z, s.index);
    }
  }

  std::vector<Slot> slots_;
  std::size_t mask_ = 0;
  std::size_t size_ = 0;
};

}  // namespace

std::vector<double> voxel_downsample(const double* points, std::int64_t n, double voxel_m) {
  if (!(voxel_m > 0.0) || !std::isfinite(voxel_m)) {
    throw std::invalid_argument("voxel_downsample: voxel_m must be finite and > 0");
  }
  if (n < 0) throw std::invalid_argument("voxel_downsample: negative point count");
  struct Acc { double sx, sy, sz; std::int64_t count; };
  // Start small and grow: a whole map's cloud (millions of points, far fewer voxels) must
  // not reserve a slot per point.
  VoxelIndex index(std::min<std::size_t>(static_cast<std::size_t>(n), 1024));
  std::vector<Acc> acc;
  const double inv = 1.0 / voxel_m;
  for (std::int64_t i = 0; i < n; ++i) {
    const double x = points[3 * i], y = points[3 * i + 1], z = points[3 * i + 2];
    if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(z)) {
      throw std::invalid_argument("voxel_downsample: non-finite point at row " + std::to_string(i));
    }
    const std::size_t k = index.find_or_insert(static_cast<std::int64_t>(std::floor(x * inv)),
                                               static_cast<std::int64_t>(std::floor(y * inv)),
                                               static_cast<std::int64_t>(std::floor(z * inv)), acc.size());
    if (k == acc.size()) acc.push_back({0.0, 0.0, 0.0, 0});
    Acc& a = acc[k];
    a.sx += x; a.sy += y; a.sz += z; ++a.count;
  }
  std::vector<double> out;
  out.reserve(acc.size() * 3);
  for (const Acc& a : acc) {
    const double c = static_cast<double>(a.count);
    out.push_back(a.sx / c); out.push_back(a.sy / c); out.push_back(a.sz / c);
  }
  return out;
}

}  // namespace msotq
