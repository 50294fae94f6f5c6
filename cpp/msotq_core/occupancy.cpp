#include "occupancy.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace msotq {
namespace {

constexpr std::uint8_t kCrossed = 1, kEnd = 2, kAmbiguous = 4;

// Per-cell flags over the box; each flagged cell is collected once.
class CellFlags {
 public:
  explicit CellFlags(const CellBox& box)
      : box_(box), flags_(static_cast<std::size_t>(box.shape[0] * box.shape[1] * box.shape[2]), 0) {}
  void add(std::int64_t kx, std::int64_t ky, std::int64_t kz, std::uint8_t flag) {
    const std::int64_t i = kx - box_.key_lo[0], j = ky - box_.key_lo[1], k = kz - box_.key_lo[2];
    if (i < 0 || j < 0 || k < 0 || i >= box_.shape[0] || j >= box_.shape[1] || k >= box_.shape[2]) return;
    const std::int64_t flat = (i * box_.shape[1] + j) * box_.shape[2] + k;
    std::uint8_t& f = flags_[static_cast<std::size_t>(flat)];
    if (!f) touched_.push_back(flat);
    f |= flag;
  }
  // A key whose coordinate lies near a cell face on some axes: the cell gets `flag` when
  // unambiguous, else it and its neighbours across those faces are ambiguous.
  void add_key(const std::int64_t key[3], const bool near[3], std::uint8_t flag) {
    if (!near[0] && !near[1] && !near[2]) {
      add(key[0], key[1], key[2], flag);
      return;
    }
    for (int dx = -1; dx <= 1; ++dx)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dz = -1; dz <= 1; ++dz) {
          if ((dx && !near[0]) || (dy && !near[1]) || (dz && !near[2])) continue;
          add(key[0] + dx, key[1] + dy, key[2] + dz, kAmbiguous);
        }
  }
  RayCells take() const {
    RayCells out;
    std::vector<std::int64_t> sorted = touched_;
    std::sort(sorted.begin(), sorted.end());
    for (std::int64_t flat : sorted) {
      const std::uint8_t f = flags_[static_cast<std::size_t>(flat)];
      if (f & kAmbiguous) out.query.push_back(flat);
      else if (f & kEnd) out.hit.push_back(flat);
      else out.miss.push_back(flat);
    }
    return out;
  }

 private:
  const CellBox& box_;
  std::vector<std::uint8_t> flags_;
  std::vector<std::int64_t> touched_;
};

std::int64_t key_of(double x, double inv_res) { return static_cast<std::int64_t>(std::floor(x * inv_res)); }

// Is x within tol of a cell face (so float rounding could put it in the neighbour)?
bool near_face(double x, double res, double tol) {
  const double f = x / res - std::floor(x / res);
  return f * res < tol || (1.0 - f) * res < tol;
}

}  // namespace

void validate(const CellBox& box) {
  if (!(box.resolution_m > 0.0) || !std::isfinite(box.resolution_m))
    throw std::invalid_argument("cell box: resolution_m must be finite and > 0");
  for (int a = 0; a < 3; ++a)
    if (box.shape[a] < 1 || box.shape[a] > (1 << 16))
      throw std::invalid_argument("cell box: shape must be in [1, 65536] per axis");
}

RayCells ray_cells(const CellBox& box, const double* points, std::int64_t n_points, const double origin[3],
                   double max_range_m, double tolerance_m) {
  validate(box);
  if (n_points < 0) throw std::invalid_argument("ray_cells: n_points must be >= 0");
  for (int a = 0; a < 3; ++a)
    if (!std::isfinite(origin[a])) throw std::invalid_argument("ray_cells: origin must be finite");
  if (!std::isfinite(max_range_m)) throw std::invalid_argument("ray_cells: max_range_m must be finite");
  if (!(tolerance_m >= 0.0) || !std::isfinite(tolerance_m))
    throw std::invalid_argument("ray_cells: tolerance_m must be finite and >= 0");

  const double res = box.resolution_m, inv_res = 1.0 / res;
  const double tol = tolerance_m;
  CellFlags cells(box);
  std::int64_t key_o[3];
  bool near_o[3];
  for (int a = 0; a < 3; ++a) {
    key_o[a] = key_of(origin[a], inv_res);
    near_o[a] = near_face(origin[a], res, tol);
  }
  bool any_ray = false;
  for (std::int64_t p = 0; p < n_points; ++p) {
    const double* q = points + 3 * p;
    if (!std::isfinite(q[0]) || !std::isfinite(q[1]) || !std::isfinite(q[2])) continue;
    double d[3] = {q[0] - origin[0], q[1] - origin[1], q[2] - origin[2]};
    const double length_full = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    if (!(length_full > 0.0)) continue;
    double length = length_full, end[3] = {q[0], q[1], q[2]};
    const bool cut = max_range_m > 0.0 && length_full > max_range_m;
    if (cut) {
      length = max_range_m;
      for (int a = 0; a < 3; ++a) end[a] = origin[a] + d[a] / length_full * max_range_m;
    }
    std::int64_t key_e[3];
    bool near_e[3];
    for (int a = 0; a < 3; ++a) {
      d[a] /= length_full;
      key_e[a] = key_of(end[a], inv_res);
      near_e[a] = near_face(end[a], res, tol);
    }
    // The end cell: a hit within range; a cut ray's end cell is left alone by OctoMap
    // unless another ray crosses it, so it is only read back.
    if (cut) {
      cells.add_key(key_e, near_e, kAmbiguous);
    } else {
      cells.add_key(key_e, near_e, kEnd);
    }
    if (key_e[0] == key_o[0] && key_e[1] == key_o[1] && key_e[2] == key_o[2]) continue;  // no free cells
    any_ray = true;
    // Amanatides-Woo traversal in double, distance t along the ray, up to the end cell
    // (which is not a free cell: OctoMap's computeRayKeys excludes it).
    std::int64_t key[3] = {key_o[0], key_o[1], key_o[2]};
    int step[3];
    double t_max[3], t_delta[3];
    for (int a = 0; a < 3; ++a) {
      step[a] = d[a] > 0.0 ? 1 : (d[a] < 0.0 ? -1 : 0);
      if (step[a] != 0) {
        const double border = (static_cast<double>(key[a]) + (step[a] > 0 ? 1.0 : 0.0)) * res;
        t_max[a] = (border - origin[a]) / d[a];
        t_delta[a] = res / std::abs(d[a]);
      } else {
        t_max[a] = t_delta[a] = std::numeric_limits<double>::infinity();
      }
    }
    std::int64_t budget = 4;
    for (int a = 0; a < 3; ++a) budget += std::abs(key_e[a] - key_o[a]);
    for (std::int64_t s = 0; s < budget; ++s) {
      int a = 0;
      if (t_max[1] < t_max[a]) a = 1;
      if (t_max[2] < t_max[a]) a = 2;
      if (t_max[a] > length + tol) break;
      // Other axes crossed at nearly the same t: OctoMap may step them in either order,
      // so every cell of that corner is ambiguous.
      bool tie[3] = {false, false, false};
      for (int b = 0; b < 3; ++b) tie[b] = b != a && t_max[b] - t_max[a] <= tol;
      if (tie[0] || tie[1] || tie[2]) {
        for (int mx = 0; mx <= 1; ++mx)
          for (int my = 0; my <= 1; ++my)
            for (int mz = 0; mz <= 1; ++mz) {
              const int m[3] = {mx, my, mz};
              bool ok = true;
              for (int b = 0; b < 3; ++b) ok = ok && (m[b] == 0 || b == a || tie[b]);
              if (ok) cells.add(key[0] + m[0] * step[0], key[1] + m[1] * step[1], key[2] + m[2] * step[2], kAmbiguous);
            }
      }
      const bool near_end = t_max[a] > length - tol;  // OctoMap may stop before or after it
      key[a] += step[a];
      t_max[a] += t_delta[a];
      if (key[0] == key_e[0] && key[1] == key_e[1] && key[2] == key_e[2]) break;
      cells.add(key[0], key[1], key[2], near_end ? kAmbiguous : kCrossed);
    }
  }
  // The origin cell is the first free cell of every ray that leaves it.
  if (any_ray) cells.add_key(key_o, near_o, kCrossed);
  return cells.take();
}

}  // namespace msotq
