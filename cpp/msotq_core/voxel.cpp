#include "voxel.hpp"

#include <cmath>
#include <stdexcept>
#include <unordered_map>

namespace msotq {
namespace {

struct VoxelKey {
  std::int64_t x, y, z;
  bool operator==(const VoxelKey& o) const { return x == o.x && y == o.y && z == o.z; }
};

struct VoxelKeyHash {
  std::size_t operator()(const VoxelKey& k) const {
    // Teschner et al. spatial hash primes; good spread for integer lattices.
    return static_cast<std::size_t>(k.x * 73856093LL ^ k.y * 19349669LL ^ k.z * 83492791LL);
  }
};

}  // namespace

std::vector<double> voxel_downsample(const double* points, std::int64_t n, double voxel_m) {
  if (!(voxel_m > 0.0) || !std::isfinite(voxel_m)) {
    throw std::invalid_argument("voxel_downsample: voxel_m must be finite and > 0");
  }
  if (n < 0) throw std::invalid_argument("voxel_downsample: negative point count");
  struct Acc { double sx, sy, sz; std::int64_t count; };
  std::unordered_map<VoxelKey, std::size_t, VoxelKeyHash> index;
  index.reserve(static_cast<std::size_t>(n));
  std::vector<Acc> acc;
  const double inv = 1.0 / voxel_m;
  for (std::int64_t i = 0; i < n; ++i) {
    const double x = points[3 * i], y = points[3 * i + 1], z = points[3 * i + 2];
    if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(z)) {
      throw std::invalid_argument("voxel_downsample: non-finite point at row " + std::to_string(i));
    }
    const VoxelKey key{static_cast<std::int64_t>(std::floor(x * inv)),
                       static_cast<std::int64_t>(std::floor(y * inv)),
                       static_cast<std::int64_t>(std::floor(z * inv))};
    auto [it, inserted] = index.try_emplace(key, acc.size());
    if (inserted) acc.push_back({0.0, 0.0, 0.0, 0});
    Acc& a = acc[it->second];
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
