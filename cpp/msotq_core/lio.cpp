#include "lio.hpp"

#include "cholesky.hpp"
#include "mat3.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

namespace msotq {
namespace {

// Cyclic Jacobi on a symmetric 3x3: robust for the nearly degenerate scatters of planar
// neighbourhoods, where closed-form eigenvalue formulas lose the smallest eigenvector.
void jacobi_eigen_3x3(double A[3][3], double V[3][3]) {
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) V[i][j] = i == j ? 1.0 : 0.0;
  for (int sweep = 0; sweep < 50; ++sweep) {
    const double off = A[0][1] * A[0][1] + A[0][2] * A[0][2] + A[1][2] * A[1][2];
    const double diag = A[0][0] * A[0][0] + A[1][1] * A[1][1] + A[2][2] * A[2][2];
    if (off <= 1e-30 * diag || off == 0.0) return;
    for (int p = 0; p < 2; ++p) {
      for (int q = p + 1; q < 3; ++q) {
        if (A[p][q] == 0.0) continue;
        const double theta = (A[q][q] - A[p][p]) / (2.0 * A[p][q]);
        const double t = (theta >= 0 ? 1.0 : -1.0) / (std::fabs(theta) + std::sqrt(theta * theta + 1.0));
        const double c = 1.0 / std::sqrt(t * t + 1.0), s = t * c;
        for (int k = 0; k < 3; ++k) {  // A <- A J
          const double akp = A[k][p], akq = A[k][q];
          A[k][p] = c * akp - s * akq;
          A[k][q] = s * akp + c * akq;
        }
        for (int k = 0; k < 3; ++k) {  // A <- J^T A
          const double apk = A[p][k], aqk = A[q][k];
          A[p][k] = c * apk - s * aqk;
          A[q][k] = s * apk + c * aqk;
        }
        for (int k = 0; k < 3; ++k) {  // V <- V J
          const double vkp = V[k][p], vkq = V[k][q];
          V[k][p] = c * vkp - s * vkq;
          V[k][q] = s * vkp + c * vkq;
        }
      }
    }
  }
}

// The least eigenvector of a symmetric 3x3 (a neighbourhood's scatter): its least eigenvalue in
// closed form (the trigonometric solution of the characteristic cubic), then the eigenvector as
// the longest cross product of two rows of A − λI. Several times cheaper than Jacobi and as
// accurate while the least eigenvalue is separated from the others (a plane, or anything that is
// not a line or a blob); returns false otherwise, for the caller to fall back on Jacobi.
bool least_eigenvector_closed_form(const double A[3][3], double v[3]) {
  const double m = (A[0][0] + A[1][1] + A[2][2]) / 3.0;
  const double p1 = A[0][1] * A[0][1] + A[0][2] * A[0][2] + A[1][2] * A[1][2];
  const double a00 = A[0][0] - m, a11 = A[1][1] - m, a22 = A[2][2] - m;
  const double p2 = a00 * a00 + a11 * a11 + a22 * a22 + 2.0 * p1;
  if (!(p2 > 0.0) || !std::isfinite(p2)) return false;
  const double p = std::sqrt(p2 / 6.0);
  // B = (A − mI) / p; r = det(B) / 2 in [−1, 1].
  const double b00 = a00 / p, b11 = a11 / p, b22 = a22 / p, b01 = A[0][1] / p, b02 = A[0][2] / p, b12 = A[1][2] / p;
  const double r = 0.5 * (b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02));
  const double phi = std::acos(std::clamp(r, -1.0, 1.0)) / 3.0;
  const double lam_max = m + 2.0 * p * std::cos(phi);
  const double lam_min = m + 2.0 * p * std::cos(phi + 2.0943951023931957);  // + 2π/3
  const double lam_mid = 3.0 * m - lam_max - lam_min;
  // Separation of the least eigenvalue, relative to the spread: too small, and the rows of
  // A − λI no longer pin the eigenvector down.
  if (!(lam_mid - lam_min > 1e-6 * (lam_max - lam_min + 1e-300))) return false;
  const double r0[3] = {A[0][0] - lam_min, A[0][1], A[0][2]};
  const double r1[3] = {A[1][0], A[1][1] - lam_min, A[1][2]};
  const double r2[3] = {A[2][0], A[2][1], A[2][2] - lam_min};
  const double* rows[3][2] = {{r0, r1}, {r0, r2}, {r1, r2}};
  double best = 0.0;
  for (const auto& pr : rows) {
    const double* a = pr[0];
    const double* b = pr[1];
    const double c[3] = {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
    const double n2 = c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
    if (n2 > best) {
      best = n2;
      v[0] = c[0];
      v[1] = c[1];
      v[2] = c[2];
    }
  }
  const double scale = (lam_max - lam_min) * (lam_mid - lam_min);
  return best > 1e-20 * scale * scale && std::isfinite(best);
}

constexpr double kInfD = std::numeric_limits<double>::infinity();

}  // namespace

bool fit_plane_pca(const double* pts, int k, double normal[3], double* d) {
  if (k < 3) return false;
  double c[3] = {0, 0, 0};
  for (int j = 0; j < k; ++j)
    for (int a = 0; a < 3; ++a) c[a] += pts[3 * j + a];
  for (int a = 0; a < 3; ++a) c[a] /= k;
  double A[3][3] = {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}};
  for (int j = 0; j < k; ++j) {
    const double e[3] = {pts[3 * j] - c[0], pts[3 * j + 1] - c[1], pts[3 * j + 2] - c[2]};
    for (int a = 0; a < 3; ++a)
      for (int b = 0; b < 3; ++b) A[a][b] += e[a] * e[b];
  }
  if (!least_eigenvector_closed_form(A, normal)) {
    double V[3][3];
    jacobi_eigen_3x3(A, V);
    int least = 0;
    for (int a = 1; a < 3; ++a)
      if (A[a][a] < A[least][least]) least = a;
    for (int a = 0; a < 3; ++a) normal[a] = V[a][least];
  }
  double norm = 0.0;
  for (int a = 0; a < 3; ++a) norm += normal[a] * normal[a];
  norm = std::sqrt(norm);
  for (int a = 0; a < 3; ++a) normal[a] /= norm;
  *d = -(normal[0] * c[0] + normal[1] * c[1] + normal[2] * c[2]);
  return true;
}

namespace {

// What the searches found for each point, for the later iterations of the same scan (the map
// does not change in between). Each point keeps the query position of its last search (the
// anchor), the k + 1 nearest neighbours found there and their squared distances. A point that
// has since moved by s keeps the same k neighbours when sqrt(d_k) + s < sqrt(d_k+1) − s (the
// triangle inequality; d_k+1 is the search bound when there was no (k+1)-th), so it is not
// searched again; otherwise it is searched within the farthest of its k + 1 old neighbours (they
// are still in the map). Where the k neighbours are the same, so is the plane. Exact.
struct Correspondences {
  bool valid = false;
  std::vector<double> anchor;        // n*3
  std::vector<double> nb_d, nb_p;    // n*(k+1), n*(k+1)*3, ascending, from the anchor
  std::vector<double> normal, offset;  // n*3, n
  std::vector<std::uint8_t> plane;   // 0: not fitted, 1: planar, 2: not planar
  std::int64_t n_searched = 0;       // queries searched over all iterations (diagnostics)
};

PlaneTerms terms_impl(const IkdTree& tree, const double* points, std::int64_t n,
                      const double* R_world_body, const double* p_world_body,
                      const double* R_body_lidar, const double* p_body_lidar,
                      bool estimate_extrinsic, const PlaneFitParams& params,
                      bool return_rows, Correspondences* cache, double reuse_radius_m = 0.0);

}  // namespace

PlaneTerms point_to_plane_terms(const IkdTree& tree, const double* points, std::int64_t n,
                                const double* R_world_body, const double* p_world_body,
                                const double* R_body_lidar, const double* p_body_lidar,
                                bool estimate_extrinsic, const PlaneFitParams& params,
                                bool return_rows) {
  return terms_impl(tree, points, n, R_world_body, p_world_body, R_body_lidar, p_body_lidar,
                    estimate_extrinsic, params, return_rows, nullptr);
}

namespace {

PlaneTerms terms_impl(const IkdTree& tree, const double* points, std::int64_t n,
                      const double* R_world_body, const double* p_world_body,
                      const double* R_body_lidar, const double* p_body_lidar,
                      bool estimate_extrinsic, const PlaneFitParams& params,
                      bool return_rows, Correspondences* cache, double reuse_radius_m) {
  const char* fn = "point_to_plane_terms";
  if (params.n_neighbours < 3)
    throw std::invalid_argument(std::string(fn) + ": n_neighbours must be >= 3 to fit a plane");
  if (!(params.max_correspondence_m >= 0) || !std::isfinite(params.max_correspondence_m) ||
      !(params.kernel_scale_m >= 0) || !std::isfinite(params.kernel_scale_m))
    throw std::invalid_argument(std::string(fn) + ": max_correspondence_m and kernel_scale_m must be finite and >= 0");
  if (!(params.max_neighbour_sq_dist_m2 > 0) || !(params.plane_threshold_m > 0) ||
      !(params.point_noise_m2 > 0) || !std::isfinite(params.max_neighbour_sq_dist_m2) ||
      !std::isfinite(params.plane_threshold_m) || !std::isfinite(params.point_noise_m2))
    throw std::invalid_argument(std::string(fn) +
                                ": max_neighbour_sq_dist_m2, plane_threshold_m and point_noise_m2 "
                                "must be finite and > 0");
  if (n < 0) throw std::invalid_argument(std::string(fn) + ": negative point count");
  check_rotation(R_world_body, "point_to_plane_terms: R_world_body");
  check_finite(p_world_body, 3, "point_to_plane_terms: p_world_body");
  const double I3[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, Z3[3] = {0, 0, 0};
  const double* R_bl = R_body_lidar ? R_body_lidar : I3;
  const double* p_bl = p_body_lidar ? p_body_lidar : Z3;
  const bool has_ext = R_body_lidar || p_body_lidar;
  if (R_body_lidar) check_rotation(R_body_lidar, "point_to_plane_terms: R_body_lidar");
  if (p_body_lidar) check_finite(p_body_lidar, 3, "point_to_plane_terms: p_body_lidar");
  for (std::int64_t i = 0; i < n; ++i)
    if (!std::isfinite(points[3 * i]) || !std::isfinite(points[3 * i + 1]) || !std::isfinite(points[3 * i + 2]))
      throw std::invalid_argument(std::string(fn) + ": non-finite point at row " + std::to_string(i));

  const int k = params.n_neighbours;
  const int dim = estimate_extrinsic ? 12 : 6;
  const std::size_t un = static_cast<std::size_t>(n);
  std::vector<double> body(un * 3), world(un * 3);
  for (std::size_t i = 0; i < un; ++i) {
    double* b = &body[3 * i];
    if (has_ext) {
      mat_vec(R_bl, &points[3 * i], b);
      for (int a = 0; a < 3; ++a) b[a] += p_bl[a];
    } else {
      for (int a = 0; a < 3; ++a) b[a] = points[3 * i + a];
    }
    mat_vec(R_world_body, b, &world[3 * i]);
    for (int a = 0; a < 3; ++a) world[3 * i + a] += p_world_body[a];
  }
  // Neighbour sets beyond the distance limit are rejected anyway: bound the search by it.
  const double max_d = params.max_neighbour_sq_dist_m2;
  const bool use_cache = cache != nullptr;
  const int ks = use_cache ? k + 1 : k;  // the (k+1)-th tells later iterations whether to search
  const bool reuse = use_cache && cache->valid && cache->anchor.size() == un * 3;
  if (use_cache && !reuse) {
    cache->anchor = world;
    cache->nb_d.assign(un * ks, 0.0);
    cache->nb_p.assign(un * ks * 3, 0.0);
    cache->normal.assign(un * 3, 0.0);
    cache->offset.assign(un, 0.0);
    cache->plane.assign(un, 0);
    tree.knn_batch(world.data(), n, ks, cache->nb_d.data(), cache->nb_p.data(), max_d);
    cache->valid = true;
    cache->n_searched += n;
  } else if (reuse) {
    std::vector<std::int64_t> redo;
    std::vector<double> redo_q, redo_bound;
    for (std::size_t i = 0; i < un; ++i) {
      const double* w = &world[3 * i];
      const double* q0 = &cache->anchor[3 * i];
      const double sh = std::sqrt((w[0] - q0[0]) * (w[0] - q0[0]) + (w[1] - q0[1]) * (w[1] - q0[1]) +
                                  (w[2] - q0[2]) * (w[2] - q0[2]));
      const double dk = cache->nb_d[i * ks + k - 1], dn = cache->nb_d[i * ks + k];
      const double dn_eff = std::isfinite(dn) ? dn : max_d;
      if (std::isfinite(dk) && (sh < reuse_radius_m || std::sqrt(dk) + sh < std::sqrt(dn_eff) - sh))
        continue;  // the same k neighbours (or, within reuse_radius_m, kept as FAST-LIO2 keeps them)
      double bound = max_d;
      if (std::isfinite(dn)) {
        double worst = 0.0;
        for (int j = 0; j < ks; ++j) {
          const double* q = &cache->nb_p[(i * ks + j) * 3];
          worst = std::max(worst, (q[0] - w[0]) * (q[0] - w[0]) + (q[1] - w[1]) * (q[1] - w[1]) +
                                      (q[2] - w[2]) * (q[2] - w[2]));
        }
        bound = std::min(worst, max_d);
      }
      redo.push_back(static_cast<std::int64_t>(i));
      redo_q.insert(redo_q.end(), w, w + 3);
      redo_bound.push_back(bound);
    }
    const std::size_t nr = redo.size();
    cache->n_searched += static_cast<std::int64_t>(nr);
    std::vector<double> rd(nr * ks), rp(nr * ks * 3);
    tree.knn_batch(redo_q.data(), static_cast<std::int64_t>(nr), ks, rd.data(), rp.data(), max_d, redo_bound.data());
    for (std::size_t r = 0; r < nr; ++r) {
      const std::size_t i = static_cast<std::size_t>(redo[r]);
      const bool same = std::equal(&rp[r * ks * 3], &rp[r * ks * 3] + 3 * k, &cache->nb_p[i * ks * 3]);
      std::copy(&redo_q[3 * r], &redo_q[3 * r] + 3, &cache->anchor[3 * i]);
      std::copy(&rd[r * ks], &rd[r * ks] + ks, &cache->nb_d[i * ks]);
      std::copy(&rp[r * ks * 3], &rp[r * ks * 3] + 3 * ks, &cache->nb_p[i * ks * 3]);
      if (!same) cache->plane[i] = 0;
    }
  }
  // The k neighbours of each point and their squared distances from it (max only matters).
  std::vector<double> own_d, own_p;
  const double* nb_all;
  if (use_cache) {
    nb_all = cache->nb_p.data();
  } else {
    own_d.resize(un * k);
    own_p.resize(un * k * 3);
    tree.knn_batch(world.data(), n, k, own_d.data(), own_p.data(), max_d);
    nb_all = own_p.data();
  }
  auto kth_dist = [&](std::size_t i) {
    if (!use_cache) return own_d[i * k + k - 1];
    if (!std::isfinite(cache->nb_d[i * ks + k - 1])) return kInfD;
    double worst = 0.0;  // from the current position, not the anchor
    const double* w = &world[3 * i];
    for (int j = 0; j < k; ++j) {
      const double* q = &cache->nb_p[(i * ks + j) * 3];
      worst = std::max(worst, (q[0] - w[0]) * (q[0] - w[0]) + (q[1] - w[1]) * (q[1] - w[1]) +
                                  (q[2] - w[2]) * (q[2] - w[2]));
    }
    return worst;
  };

  PlaneTerms out;
  out.dim = dim;
  out.HtRinvH.assign(static_cast<std::size_t>(dim * dim), 0.0);
  out.HtRinvz.assign(static_cast<std::size_t>(dim), 0.0);
  if (return_rows) {
    out.valid.assign(un, 0);
    out.residual_m.assign(un, 0.0);
    out.H.assign(un * dim, 0.0);
    out.normal_world.assign(un * 3, 0.0);
  }
  double h[12];
  for (std::size_t i = 0; i < un; ++i) {
    // FAST-LIO2's rules: all k neighbours near enough, all of them on the plane ...
    if (!(kth_dist(i) <= max_d)) continue;
    const double* nb = &nb_all[i * ks * 3];
    double nrm[3], d;
    if (use_cache && cache->plane[i] != 0) {  // the same neighbours as when it was fitted
      if (cache->plane[i] == 2) continue;
      std::copy(&cache->normal[3 * i], &cache->normal[3 * i] + 3, nrm);
      d = cache->offset[i];
    } else {
      if (!fit_plane_pca(nb, k, nrm, &d)) continue;
      bool planar = true;
      for (int j = 0; j < k && planar; ++j)
        planar = std::fabs(nrm[0] * nb[3 * j] + nrm[1] * nb[3 * j + 1] + nrm[2] * nb[3 * j + 2] + d) <=
                 params.plane_threshold_m;
      if (use_cache) {
        cache->plane[i] = planar ? 1 : 2;
        std::copy(nrm, nrm + 3, &cache->normal[3 * i]);
        cache->offset[i] = d;
      }
      if (!planar) continue;
    }
    const double* pw = &world[3 * i];
    const double r = nrm[0] * pw[0] + nrm[1] * pw[1] + nrm[2] * pw[2] + d;
    const double* p_in = &points[3 * i];
    if (params.max_correspondence_m > 0.0) {
      // ... and, with an adaptive threshold, |r| and the nearest neighbour within it ...
      if (!(std::fabs(r) <= params.max_correspondence_m)) continue;
      double nearest = kInfD;
      for (int j = 0; j < k; ++j) {
        const double* q = &nb[3 * j];
        nearest = std::min(nearest, (q[0] - pw[0]) * (q[0] - pw[0]) + (q[1] - pw[1]) * (q[1] - pw[1]) +
                                        (q[2] - pw[2]) * (q[2] - pw[2]));
      }
      if (!(nearest <= params.max_correspondence_m * params.max_correspondence_m)) continue;
    } else {
      // ... or a residual small for the point's range: s = 1 - 0.9 |r| / sqrt(|p|) > 0.9.
      const double range = std::sqrt(p_in[0] * p_in[0] + p_in[1] * p_in[1] + p_in[2] * p_in[2]);
      const double s = 1.0 - 0.9 * std::fabs(r) / std::sqrt(std::max(range, 1e-12));
      if (!(s > 0.9)) continue;
    }
    double wgt = 1.0;
    if (params.kernel_scale_m > 0.0) {
      const double c2 = params.kernel_scale_m * params.kernel_scale_m;
      wgt = (c2 / (c2 + r * r)) * (c2 / (c2 + r * r));
    }
    // dr/ddθ = (p_body x Rᵀn)ᵀ, dr/ddp = nᵀ, dr/ddθ_bl = (p_lidar x R_blᵀRᵀn)ᵀ, dr/ddp_bl = (Rᵀn)ᵀ.
    double c[3];
    mat_t_vec(R_world_body, nrm, c);
    cross(&body[3 * i], c, h);
    h[3] = nrm[0];
    h[4] = nrm[1];
    h[5] = nrm[2];
    if (estimate_extrinsic) {
      double cl[3];
      mat_t_vec(R_bl, c, cl);
      cross(p_in, cl, h + 6);
      h[9] = c[0];
      h[10] = c[1];
      h[11] = c[2];
    }
    for (int a = 0; a < dim; ++a) {
      out.HtRinvz[a] += wgt * h[a] * r;
      for (int b = a; b < dim; ++b) out.HtRinvH[a * dim + b] += wgt * h[a] * h[b];
    }
    ++out.n_valid;
    out.sum_sq_residual_m2 += r * r;
    if (return_rows) {
      out.valid[i] = 1;
      out.residual_m[i] = r;
      for (int a = 0; a < dim; ++a) out.H[i * dim + a] = h[a];
      for (int a = 0; a < 3; ++a) out.normal_world[3 * i + a] = nrm[a];
    }
  }
  const double w = 1.0 / params.point_noise_m2;
  for (int a = 0; a < dim; ++a) {
    out.HtRinvz[a] *= w;
    for (int b = a; b < dim; ++b) {
      out.HtRinvH[a * dim + b] *= w;
      out.HtRinvH[b * dim + a] = out.HtRinvH[a * dim + b];
    }
  }
  return out;
}

}  // namespace


// ---- so(3) and small dense algebra ----------------------------------------------------------

void exp_so3(const double w[3], double R[9]) {
  const double th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
  const double th = std::sqrt(th2);
  double a, b;  // R = I + a K + b K², K = hat(w)
  if (th < 1e-8) {
    a = 1.0 - th2 / 6.0;
    b = 0.5 - th2 / 24.0;
  } else {
    a = std::sin(th) / th;
    b = (1.0 - std::cos(th)) / th2;
  }
  const double K[9] = {0, -w[2], w[1], w[2], 0, -w[0], -w[1], w[0], 0};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      double kk = 0.0;
      for (int m = 0; m < 3; ++m) kk += K[3 * i + m] * K[3 * m + j];
      R[3 * i + j] = (i == j ? 1.0 : 0.0) + a * K[3 * i + j] + b * kk;
    }
}

void log_so3(const double R[9], double w[3]) {
  const double c = std::clamp(0.5 * (R[0] + R[4] + R[8] - 1.0), -1.0, 1.0);
  const double v[3] = {0.5 * (R[7] - R[5]), 0.5 * (R[2] - R[6]), 0.5 * (R[3] - R[1])};
  if (c > 0.999999) {  // θ/sin θ to second order
    const double f = 1.0 + (1.0 - c) / 3.0;
    for (int a = 0; a < 3; ++a) w[a] = v[a] * f;
    return;
  }
  const double th = std::acos(c);
  if (c > -0.99) {
    const double f = th / std::sin(th);
    for (int a = 0; a < 3; ++a) w[a] = v[a] * f;
    return;
  }
  // Near π: the axis from the symmetric part, R + Rᵀ = 2 cos θ I + 2 (1 − cos θ) u uᵀ; its
  // sign from the skew part.
  int big = 0;
  for (int a = 1; a < 3; ++a)
    if (R[4 * a] > R[4 * big]) big = a;
  double u[3];
  const double s = 1.0 - c;
  u[big] = std::sqrt(std::max((R[4 * big] - c) / s, 0.0));
  for (int a = 0; a < 3; ++a)
    if (a != big) u[a] = 0.5 * (R[3 * a + big] + R[3 * big + a]) / (s * u[big]);
  const double dot = u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
  const double sign = dot < 0 ? -1.0 : 1.0;
  double nrm = std::sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]);
  for (int a = 0; a < 3; ++a) w[a] = sign * th * u[a] / nrm;
}

namespace {

// Inverse of a symmetric positive-definite matrix, symmetrised; throws unless it is one.
std::vector<double> spd_inverse(int n, const double* A, const char* what) {
  std::vector<double> L(A, A + n * n), inv(static_cast<std::size_t>(n * n), 0.0);
  if (!cholesky(n, L.data()))
    throw std::invalid_argument(std::string(what) + " must be symmetric positive definite");
  std::vector<double> col(static_cast<std::size_t>(n));
  for (int j = 0; j < n; ++j) {
    std::fill(col.begin(), col.end(), 0.0);
    col[j] = 1.0;
    chol_solve(n, L.data(), col.data());
    for (int i = 0; i < n; ++i) inv[i * n + j] = col[i];
  }
  for (int i = 0; i < n; ++i)
    for (int j = i + 1; j < n; ++j) inv[i * n + j] = inv[j * n + i] = 0.5 * (inv[i * n + j] + inv[j * n + i]);
  return inv;
}

void check_state(const NavState& x, const char* fn) {
  check_rotation(x.R, (std::string(fn) + ": R").c_str());
  for (const double* v : {x.p, x.v, x.bg, x.ba, x.g}) check_finite(v, 3, (std::string(fn) + ": state").c_str());
}

constexpr int kDim = 18;

}  // namespace

// ---- IMU propagation and de-skew -------------------------------------------------------------

Propagation imu_propagate(const NavState& x, const double* P, double t0_s, double t1_s,
                          const double* last_gyro, const double* last_acc, const double* stamps_s,
                          const double* gyro, const double* acc, std::int64_t n_imu,
                          const ImuNoise& noise, double max_gap_s, double cov_step_s) {
  const char* fn = "imu_propagate";
  check_state(x, fn);
  check_finite(P, kDim * kDim, "imu_propagate: P");
  check_finite(last_gyro, 3, "imu_propagate: last_gyro");
  check_finite(last_acc, 3, "imu_propagate: last_acc");
  if (!std::isfinite(t0_s) || !std::isfinite(t1_s) || t1_s < t0_s)
    throw std::invalid_argument("imu_propagate: need finite times with t1 >= t0");
  if (!(max_gap_s > 0) || !(cov_step_s >= 0))
    throw std::invalid_argument("imu_propagate: max_gap_s must be > 0 and cov_step_s >= 0");
  if (n_imu < 0) throw std::invalid_argument("imu_propagate: negative sample count");
  for (std::int64_t i = 0; i < n_imu; ++i) {
    if (!std::isfinite(stamps_s[i])) throw std::invalid_argument("imu_propagate: non-finite IMU stamp at row " + std::to_string(i));
    if (i > 0 && stamps_s[i] < stamps_s[i - 1])
      throw std::invalid_argument("imu_propagate: IMU stamps go backwards at row " + std::to_string(i));
  }
  check_finite(gyro, static_cast<int>(3 * n_imu), "imu_propagate: gyro");
  check_finite(acc, static_cast<int>(3 * n_imu), "imu_propagate: accel");

  // Knots t0, the samples in (t0, t1], t1; sample values at each knot but the last.
  std::vector<double> stamps{t0_s}, g_s(last_gyro, last_gyro + 3), a_s(last_acc, last_acc + 3);
  for (std::int64_t i = 0; i < n_imu; ++i) {
    if (stamps_s[i] <= t0_s || stamps_s[i] > t1_s) continue;
    stamps.push_back(stamps_s[i]);
    g_s.insert(g_s.end(), gyro + 3 * i, gyro + 3 * i + 3);
    a_s.insert(a_s.end(), acc + 3 * i, acc + 3 * i + 3);
  }
  stamps.push_back(t1_s);
  const std::size_t n_seg = stamps.size() - 1;  // = number of samples used + 1
  Propagation out;
  PropagationTrace& tr = out.trace;
  tr.t_s.assign(stamps.begin(), stamps.end() - 1);
  tr.R.resize(9 * (n_seg + 1));
  tr.p.resize(3 * (n_seg + 1));
  tr.v.resize(3 * (n_seg + 1));
  tr.omega_imu.resize(3 * n_seg);
  tr.acc_world.resize(3 * n_seg);
  std::vector<double> dts(n_seg), a_imu(3 * n_seg);
  std::vector<std::uint8_t> coast(n_seg);
  std::copy(x.R, x.R + 9, tr.R.begin());
  std::copy(x.p, x.p + 3, tr.p.begin());
  std::copy(x.v, x.v + 3, tr.v.begin());
  for (std::size_t j = 0; j < n_seg; ++j) {
    const double dt = stamps[j + 1] - stamps[j];
    dts[j] = dt;
    coast[j] = dt > max_gap_s;
    const bool last = j + 1 == n_seg;  // the tail holds the last sample
    double w[3];
    for (int a = 0; a < 3; ++a) {
      const double gm = last ? g_s[3 * j + a] : 0.5 * (g_s[3 * j + a] + g_s[3 * j + 3 + a]);
      const double am = last ? a_s[3 * j + a] : 0.5 * (a_s[3 * j + a] + a_s[3 * j + 3 + a]);
      tr.omega_imu[3 * j + a] = gm - x.bg[a];
      a_imu[3 * j + a] = am - x.ba[a];
      w[a] = tr.omega_imu[3 * j + a] * dt;
    }
    const double* Rj = &tr.R[9 * j];
    double dR[9];
    exp_so3(w, dR);
    mat_mul3(Rj, dR, &tr.R[9 * (j + 1)]);
    double* aw = &tr.acc_world[3 * j];
    mat_vec(Rj, &a_imu[3 * j], aw);
    for (int a = 0; a < 3; ++a) aw[a] = coast[j] ? 0.0 : aw[a] + x.g[a];
    for (int a = 0; a < 3; ++a) {
      tr.v[3 * (j + 1) + a] = tr.v[3 * j + a] + aw[a] * dt;
      tr.p[3 * (j + 1) + a] = tr.p[3 * j + a] + tr.v[3 * j + a] * dt + 0.5 * aw[a] * dt * dt;
    }
  }
  out.n_gaps = static_cast<int>(std::count(coast.begin(), coast.end(), 1));

  // Covariance in steps of about cov_step_s (a gap is a step of its own): F from the step's
  // mean acceleration, its exact rotation and its middle pose; Q sums the per-segment q dt².
  std::vector<double> Pm(P, P + kDim * kDim), F(kDim * kDim), FP(kDim * kDim);
  auto step_id = [&](std::size_t j) -> std::int64_t {
    if (coast[j]) return -1 - static_cast<std::int64_t>(j);
    if (cov_step_s <= 0) return static_cast<std::int64_t>(j);
    return static_cast<std::int64_t>(std::floor((stamps[j] - t0_s) / cov_step_s));
  };
  for (std::size_t a0 = 0; a0 < n_seg;) {
    std::size_t b0 = a0 + 1;
    const std::int64_t id = step_id(a0);
    while (b0 < n_seg && step_id(b0) == id) ++b0;
    double dt = 0.0, sum_dt2 = 0.0;
    for (std::size_t j = a0; j < b0; ++j) {
      dt += dts[j];
      sum_dt2 += dts[j] * dts[j];
    }
    if (dt > 0.0) {
      std::fill(F.begin(), F.end(), 0.0);
      for (int i = 0; i < kDim; ++i) F[i * kDim + i] = 1.0;
      double Rrel[9];  // F[ROT, ROT] = (R_aᵀ R_b)ᵀ
      mat_t_mul3(&tr.R[9 * a0], &tr.R[9 * b0], Rrel);
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) F[i * kDim + j] = Rrel[3 * j + i];
      for (int i = 0; i < 3; ++i) {
        F[i * kDim + 9 + i] = -dt;        // ROT, BG
        F[(3 + i) * kDim + 6 + i] = dt;   // POS, VEL
      }
      if (!coast[a0]) {
        double am[3] = {0, 0, 0};
        for (std::size_t j = a0; j < b0; ++j)
          for (int a = 0; a < 3; ++a) am[a] += a_imu[3 * j + a] * (dts[j] / dt);
        const double* Rm = &tr.R[9 * ((a0 + b0) / 2)];
        const double H[9] = {0, -am[2], am[1], am[2], 0, -am[0], -am[1], am[0], 0};
        double RH[9];
        mat_mul3(Rm, H, RH);
        for (int i = 0; i < 3; ++i) {
          for (int j = 0; j < 3; ++j) {
            F[(6 + i) * kDim + j] = -RH[3 * i + j] * dt;        // VEL, ROT
            F[(6 + i) * kDim + 12 + j] = -Rm[3 * i + j] * dt;   // VEL, BA
          }
          F[(6 + i) * kDim + 15 + i] = dt;  // VEL, GRAV
        }
      }
      // P <- F P Fᵀ, with F's sparsity: skip the zeros.
      for (int i = 0; i < kDim; ++i)
        for (int j = 0; j < kDim; ++j) {
          double s = 0.0;
          for (int k = 0; k < kDim; ++k) {
            const double f = F[i * kDim + k];
            if (f != 0.0) s += f * Pm[k * kDim + j];
          }
          FP[i * kDim + j] = s;
        }
      for (int i = 0; i < kDim; ++i)
        for (int j = i; j < kDim; ++j) {
          double s = 0.0;
          for (int k = 0; k < kDim; ++k) {
            const double f = F[j * kDim + k];
            if (f != 0.0) s += FP[i * kDim + k] * f;
          }
          Pm[i * kDim + j] = s;
          Pm[j * kDim + i] = s;
        }
      const double q[4] = {noise.gyr_cov, noise.acc_cov, noise.bias_gyr_cov, noise.bias_acc_cov};
      const int block[4] = {0, 6, 9, 12};  // ROT, VEL, BG, BA
      for (int b = 0; b < 4; ++b)
        for (int i = 0; i < 3; ++i) Pm[(block[b] + i) * kDim + block[b] + i] += q[b] * sum_dt2;
    }
    a0 = b0;
  }
  NavState& xn = out.x;
  xn = x;
  std::copy(&tr.R[9 * n_seg], &tr.R[9 * n_seg] + 9, xn.R);
  std::copy(&tr.p[3 * n_seg], &tr.p[3 * n_seg] + 3, xn.p);
  std::copy(&tr.v[3 * n_seg], &tr.v[3 * n_seg] + 3, xn.v);
  tr.R.resize(9 * n_seg);
  tr.p.resize(3 * n_seg);
  tr.v.resize(3 * n_seg);
  out.P = std::move(Pm);
  return out;
}

std::vector<double> deskew_to_end(const double* points, const double* times_s, std::int64_t n,
                                  const PropagationTrace& tr, const double* R_end,
                                  const double* p_end) {
  const std::size_t m = tr.size();
  if (m == 0) throw std::invalid_argument("deskew_to_end: empty trace");
  if (tr.R.size() != 9 * m || tr.p.size() != 3 * m || tr.v.size() != 3 * m || tr.omega_imu.size() != 3 * m ||
      tr.acc_world.size() != 3 * m)
    throw std::invalid_argument("deskew_to_end: trace arrays of inconsistent lengths");
  for (std::size_t j = 1; j < m; ++j)
    if (!(tr.t_s[j] >= tr.t_s[j - 1])) throw std::invalid_argument("deskew_to_end: trace times must be non-decreasing");
  check_rotation(R_end, "deskew_to_end: R_end");
  check_finite(p_end, 3, "deskew_to_end: p_end");
  std::vector<double> out(static_cast<std::size_t>(3 * n));
  for (std::int64_t i = 0; i < n; ++i) {
    const double* q = &points[3 * i];
    const double t = times_s[i];
    if (!std::isfinite(q[0]) || !std::isfinite(q[1]) || !std::isfinite(q[2]) || !std::isfinite(t))
      throw std::invalid_argument("deskew_to_end: non-finite point or time at row " + std::to_string(i));
    // The segment holding t: the last one starting at or before it (the first for earlier t).
    const auto it = std::upper_bound(tr.t_s.begin(), tr.t_s.end(), t);
    const std::size_t j = it == tr.t_s.begin() ? 0 : static_cast<std::size_t>(it - tr.t_s.begin()) - 1;
    const double dt = t - tr.t_s[j];
    double w[3], dR[9], Rp[9], world[3];
    for (int a = 0; a < 3; ++a) w[a] = tr.omega_imu[3 * j + a] * dt;
    exp_so3(w, dR);
    mat_mul3(&tr.R[9 * j], dR, Rp);
    mat_vec(Rp, q, world);
    for (int a = 0; a < 3; ++a)
      world[a] += tr.p[3 * j + a] + tr.v[3 * j + a] * dt + 0.5 * tr.acc_world[3 * j + a] * dt * dt - p_end[a];
    mat_t_vec(R_end, world, &out[3 * i]);
  }
  return out;
}

Preprocessed preprocess_scan(const double* points, const double* offsets_s, std::int64_t n,
                             double stamp_s, int decimation, double min_range_m, double max_range_m,
                             const double* R_body_lidar, const double* p_body_lidar) {
  if (decimation < 1) throw std::invalid_argument("preprocess_scan: decimation must be >= 1");
  if (!(min_range_m >= 0) || !(max_range_m >= min_range_m) || !std::isfinite(max_range_m))
    throw std::invalid_argument("preprocess_scan: need 0 <= min_range_m <= max_range_m, finite");
  if (!std::isfinite(stamp_s)) throw std::invalid_argument("preprocess_scan: stamp must be finite");
  check_rotation(R_body_lidar, "preprocess_scan: R_body_lidar");
  check_finite(p_body_lidar, 3, "preprocess_scan: p_body_lidar");
  Preprocessed out;
  out.points.reserve(static_cast<std::size_t>(3 * (n / decimation + 1)));
  out.times_s.reserve(static_cast<std::size_t>(n / decimation + 1));
  const double r2_lo = min_range_m * min_range_m, r2_hi = max_range_m * max_range_m;
  std::int64_t n_finite = 0;
  for (std::int64_t i = 0; i < n; ++i) {
    const double* q = &points[3 * i];
    if (!std::isfinite(q[0]) || !std::isfinite(q[1]) || !std::isfinite(q[2]) || !std::isfinite(offsets_s[i])) {
      ++out.n_nonfinite;
      continue;
    }
    // Decimation counts finite points only, as the NumPy path (idx[::decimation]) does.
    if (n_finite++ % decimation != 0) continue;
    const double r2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2];
    if (r2 < r2_lo || r2 > r2_hi) continue;
    double b[3];
    mat_vec(R_body_lidar, q, b);
    for (int a = 0; a < 3; ++a) out.points.push_back(b[a] + p_body_lidar[a]);
    out.times_s.push_back(stamp_s + offsets_s[i]);
  }
  return out;
}

// ---- The iterated update ---------------------------------------------------------------------

IekfResult iekf_update(const IkdTree& tree, const double* points_body, std::int64_t n,
                       const double* R0, const double* p0, const double* extra0, int dim,
                       const double* P0, const IekfParams& params) {
  const char* fn = "iekf_update";
  if (dim != 6 && dim != kDim) throw std::invalid_argument("iekf_update: dim must be 6 or 18");
  if (params.max_iterations < 1) throw std::invalid_argument("iekf_update: max_iterations must be >= 1");
  if (!(params.convergence_threshold > 0))
    throw std::invalid_argument("iekf_update: convergence_threshold must be > 0");
  if (!(params.reuse_radius_m >= 0) || !std::isfinite(params.reuse_radius_m))
    throw std::invalid_argument("iekf_update: reuse_radius_m must be finite and >= 0");
  check_rotation(R0, "iekf_update: R0");
  check_finite(p0, 3, "iekf_update: p0");
  const int n_extra = dim - 6;
  if (n_extra) check_finite(extra0, n_extra, "iekf_update: state");
  check_finite(P0, dim * dim, "iekf_update: P0");
  const std::vector<double> P0_inv = spd_inverse(dim, P0, "iekf_update: P0");
  // Gravity (dim 18: the last three) keeps its norm under boxplus.
  const double g_norm = n_extra ? std::sqrt(extra0[9] * extra0[9] + extra0[10] * extra0[10] + extra0[11] * extra0[11]) : 0.0;

  IekfResult res;
  std::copy(R0, R0 + 9, res.R);
  std::copy(p0, p0 + 3, res.p);
  res.extra.assign(extra0, extra0 + n_extra);
  res.info.assign(36, 0.0);
  std::vector<double> A(P0_inv), L(dim * dim), dx(dim), b(dim);
  Correspondences cache;
  for (int it = 0; it < params.max_iterations; ++it) {
    const PlaneTerms t = terms_impl(tree, points_body, n, res.R, res.p, nullptr, nullptr, false, params.plane,
                                    false, &cache, params.reuse_radius_m);
    res.iterations = it + 1;
    res.n_valid = t.n_valid;
    res.sum_sq_residual_m2 = t.sum_sq_residual_m2;
    res.info = t.HtRinvH;
    if (t.n_valid < params.min_points) {
      res.degenerate = true;
      break;
    }
    A = P0_inv;
    for (int i = 0; i < 6; ++i)
      for (int j = 0; j < 6; ++j) A[i * dim + j] += t.HtRinvH[i * 6 + j];
    // x ⊟ x̂: [log(R̂ᵀR), p − p̂, rest − rest̂].
    double Rrel[9];
    mat_t_mul3(R0, res.R, Rrel);
    log_so3(Rrel, dx.data());
    for (int a = 0; a < 3; ++a) dx[3 + a] = res.p[a] - p0[a];
    for (int a = 0; a < n_extra; ++a) dx[6 + a] = res.extra[a] - extra0[a];
    for (int i = 0; i < dim; ++i) {
      double s = 0.0;
      for (int j = 0; j < dim; ++j) s -= P0_inv[i * dim + j] * dx[j];
      b[i] = s - (i < 6 ? t.HtRinvz[i] : 0.0);
    }
    L = A;
    if (!cholesky(dim, L.data())) throw std::invalid_argument("iekf_update: the information matrix is not positive definite");
    chol_solve(dim, L.data(), b.data());
    const double* delta = b.data();
    // x <- x ⊞ δ.
    double dR[9], Rn[9];
    exp_so3(delta, dR);
    mat_mul3(res.R, dR, Rn);
    std::copy(Rn, Rn + 9, res.R);
    for (int a = 0; a < 3; ++a) res.p[a] += delta[3 + a];
    for (int a = 0; a < n_extra; ++a) res.extra[a] += delta[6 + a];
    if (n_extra) {
      double* g = &res.extra[9];
      const double nrm = std::sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2]);
      for (int a = 0; a < 3; ++a) g[a] *= g_norm / std::max(nrm, 1e-12);
    }
    bool small = true;
    for (int a = 0; a < 6; ++a) small = small && std::fabs(delta[a]) < params.convergence_threshold;
    if (small) {
      res.converged = true;
      break;
    }
  }
  res.n_searched = cache.n_searched;
  res.P = res.degenerate ? std::vector<double>(P0, P0 + dim * dim) : spd_inverse(dim, A.data(), "iekf_update: A");
  if (res.degenerate)
    for (int i = 0; i < dim; ++i)
      for (int j = i + 1; j < dim; ++j)
        res.P[i * dim + j] = res.P[j * dim + i] = 0.5 * (res.P[i * dim + j] + res.P[j * dim + i]);
  (void)fn;
  return res;
}

}  // namespace msotq
