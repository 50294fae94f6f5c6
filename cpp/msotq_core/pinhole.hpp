// Pinhole casting over a small static triangle scene: one ray per pixel, as a ray caster gives it,
// found by walking each triangle's screen footprint instead of a tree per ray.
#pragma once
#include <cstdint>
#include <vector>

namespace msotq {

struct PinholeHits {
  std::vector<double> range_m;    // H*W; +inf where nothing lies within [near_m, far_m]
  std::vector<std::int64_t> tri;  // H*W; the nearest triangle, -1 for none
  std::vector<float> u, v;        // its barycentric coordinates: hit = (1-u-v) p0 + u p1 + v p2
};

// tris_w: n_tris x 3 x 3 world corners (row-major). R_world_cam: 3x3 row-major, the optical frame
// (x right, y down, z ahead). Pixel (c, r) looks along the unit ray through ((c-cx)/fx, (r-cy)/fy, 1).
// Every face counts, front or back. Throws std::invalid_argument on a bad camera or range.
PinholeHits cast_pinhole(const double* tris_w, std::int64_t n_tris, const double* R_world_cam,
                         const double* origin_w, double fx, double fy, double cx, double cy, int width,
                         int height, double near_m, double far_m);

}  // namespace msotq
