#include "pinhole.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace msotq {
namespace {

using V3 = std::array<double, 3>;

inline V3 sub(const V3& a, const V3& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
inline V3 cross(const V3& a, const V3& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
inline double dot(const V3& a, const V3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

// The part of a triangle ahead of the plane z = z_min (0, 3 or 4 corners: Sutherland-Hodgman on one plane).
int clip_ahead(const V3* p, double z_min, V3* out) {
  int n = 0;
  for (int i = 0; i < 3; ++i) {
    const V3& a = p[i];
    const V3& b = p[(i + 1) % 3];
    const bool in_a = a[2] >= z_min, in_b = b[2] >= z_min;
    if (in_a) out[n++] = a;
    if (in_a != in_b) {
      const double s = (z_min - a[2]) / (b[2] - a[2]);
      out[n++] = {a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), z_min};
    }
  }
  return n;
}

}  // namespace

PinholeHits cast_pinhole(const double* tris_w, std::int64_t n_tris, const double* R, const double* origin_w,
                         double fx, double fy, double cx, double cy, int width, int height, double near_m,
                         double far_m) {
  if (width <= 0 || height <= 0 || !(fx > 0) || !(fy > 0)) {
    throw std::invalid_argument("cast_pinhole: expected a positive image size and focal lengths");
  }
  if (!(near_m >= 0) || !(far_m > near_m)) {
    throw std::invalid_argument("cast_pinhole: expected 0 <= near_m < far_m");
  }
  if (n_tris < 0) throw std::invalid_argument("cast_pinhole: expected n_tris >= 0");
  const std::size_t n_pix = static_cast<std::size_t>(width) * static_cast<std::size_t>(height);
  PinholeHits out;
  out.range_m.assign(n_pix, std::numeric_limits<double>::infinity());
  out.tri.assign(n_pix, -1);
  out.u.assign(n_pix, 0.0f);
  out.v.assign(n_pix, 0.0f);
  // Unit pixel rays in the optical frame, as the Python caller builds them.
  std::vector<V3> dirs(n_pix);
  for (int r = 0; r < height; ++r) {
    for (int c = 0; c < width; ++c) {
      const V3 d = {(c - cx) / fx, (r - cy) / fy, 1.0};
      const double n = std::sqrt(dot(d, d));
      dirs[static_cast<std::size_t>(r) * width + c] = {d[0] / n, d[1] / n, d[2] / n};
    }
  }
  // Every hit is at range >= near_m along a ray whose z component is at least 1/|d| of the corners.
  const double corner_x = std::max(std::abs(cx), std::abs(width - 1 - cx)) / fx;
  const double corner_y = std::max(std::abs(cy), std::abs(height - 1 - cy)) / fy;
  const double z_min = std::max(1e-9, near_m / std::sqrt(1.0 + corner_x * corner_x + corner_y * corner_y) * 0.5);
  const V3 o = {origin_w[0], origin_w[1], origin_w[2]};
  for (std::int64_t t = 0; t < n_tris; ++t) {
    V3 p[3];
    for (int k = 0; k < 3; ++k) {  // world -> optical frame: R^T (x - o)
      const double* x = tris_w + 9 * t + 3 * k;
      const V3 w = {x[0] - o[0], x[1] - o[1], x[2] - o[2]};
      p[k] = {R[0] * w[0] + R[3] * w[1] + R[6] * w[2], R[1] * w[0] + R[4] * w[1] + R[7] * w[2],
              R[2] * w[0] + R[5] * w[1] + R[8] * w[2]};
    }
    V3 poly[4];
    const int m = clip_ahead(p, z_min, poly);
    if (m < 3) continue;
    double u0 = 1e300, u1 = -1e300, v0 = 1e300, v1 = -1e300;
    for (int k = 0; k < m; ++k) {
      const double pu = fx * poly[k][0] / poly[k][2] + cx, pv = fy * poly[k][1] / poly[k][2] + cy;
      u0 = std::min(u0, pu), u1 = std::max(u1, pu), v0 = std::min(v0, pv), v1 = std::max(v1, pv);
    }
    // One pixel of margin: the exact ray test below decides. Clamped in double: a corner near z_min
    // projects far outside the image.
    const int c0 = static_cast<int>(std::clamp(std::floor(u0) - 1.0, 0.0, double(width)));
    const int c1 = static_cast<int>(std::clamp(std::ceil(u1) + 1.0, -1.0, width - 1.0));
    const int r0 = static_cast<int>(std::clamp(std::floor(v0) - 1.0, 0.0, double(height)));
    const int r1 = static_cast<int>(std::clamp(std::ceil(v1) + 1.0, -1.0, height - 1.0));
    if (c0 > c1 || r0 > r1) continue;
    // Moller-Trumbore from the origin (0 in this frame): tvec = -p0 for every pixel.
    const V3 e1 = sub(p[1], p[0]), e2 = sub(p[2], p[0]);
    const V3 tvec = {-p[0][0], -p[0][1], -p[0][2]};
    const V3 qvec = cross(tvec, e1);
    for (int r = r0; r <= r1; ++r) {
      for (int c = c0; c <= c1; ++c) {
        const std::size_t i = static_cast<std::size_t>(r) * width + c;
        const V3& d = dirs[i];
        const V3 pvec = cross(d, e2);
        const double det = dot(e1, pvec);
        if (det == 0.0) continue;
        const double inv = 1.0 / det;
        const double bu = dot(tvec, pvec) * inv;
        if (bu < 0.0 || bu > 1.0) continue;
        const double bv = dot(d, qvec) * inv;
        if (bv < 0.0 || bu + bv > 1.0) continue;
        const double range = dot(e2, qvec) * inv;
        if (range < near_m || range > far_m || range >= out.range_m[i]) continue;
        out.range_m[i] = range;
        out.tri[i] = t;
        out.u[i] = static_cast<float>(bu);
        out.v[i] = static_cast<float>(bv);
      }
    }
  }
  return out;
}

}  // namespace msotq
