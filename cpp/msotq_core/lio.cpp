#include "lio.hpp"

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

void check_finite(const double* v, int n, const char* what) {
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(v[i])) throw std::invalid_argument(std::string(what) + " must be finite");
}

void check_rotation(const double* R, const char* what) {
  check_finite(R, 9, what);
  double worst = 0.0;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      double dot = 0.0;
      for (int k = 0; k < 3; ++k) dot += R[3 * k + i] * R[3 * k + j];
      worst = std::max(worst, std::fabs(dot - (i == j ? 1.0 : 0.0)));
    }
  const double det = R[0] * (R[4] * R[8] - R[5] * R[7]) - R[1] * (R[3] * R[8] - R[5] * R[6]) +
                     R[2] * (R[3] * R[7] - R[4] * R[6]);
  if (worst > 1e-6 || det < 0)
    throw std::invalid_argument(std::string(what) + " must be a rotation matrix (orthonormal, det +1)");
}

inline void mat_vec(const double* R, const double* v, double* out) {
  for (int i = 0; i < 3; ++i) out[i] = R[3 * i] * v[0] + R[3 * i + 1] * v[1] + R[3 * i + 2] * v[2];
}

inline void mat_t_vec(const double* R, const double* v, double* out) {
  for (int i = 0; i < 3; ++i) out[i] = R[i] * v[0] + R[3 + i] * v[1] + R[6 + i] * v[2];
}

inline void cross(const double* a, const double* b, double* out) {
  out[0] = a[1] * b[2] - a[2] * b[1];
  out[1] = a[2] * b[0] - a[0] * b[2];
  out[2] = a[0] * b[1] - a[1] * b[0];
}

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
  double V[3][3];
  jacobi_eigen_3x3(A, V);
  int least = 0;
  for (int a = 1; a < 3; ++a)
    if (A[a][a] < A[least][least]) least = a;
  double norm = 0.0;
  for (int a = 0; a < 3; ++a) {
    normal[a] = V[a][least];
    norm += normal[a] * normal[a];
  }
  norm = std::sqrt(norm);
  for (int a = 0; a < 3; ++a) normal[a] /= norm;
  *d = -(normal[0] * c[0] + normal[1] * c[1] + normal[2] * c[2]);
  return true;
}

PlaneTerms point_to_plane_terms(const IkdTree& tree, const double* points, std::int64_t n,
                                const double* R_world_body, const double* p_world_body,
                                const double* R_body_lidar, const double* p_body_lidar,
                                bool estimate_extrinsic, const PlaneFitParams& params,
                                bool return_rows) {
  const char* fn = "point_to_plane_terms";
  if (params.n_neighbours < 3)
    throw std::invalid_argument(std::string(fn) + ": n_neighbours must be >= 3 to fit a plane");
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
  std::vector<double> nb_d(un * k), nb_p(un * k * 3);
  tree.knn_batch(world.data(), n, k, nb_d.data(), nb_p.data());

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
    if (!(nb_d[i * k + k - 1] <= params.max_neighbour_sq_dist_m2)) continue;
    const double* nb = &nb_p[i * k * 3];
    double nrm[3], d;
    if (!fit_plane_pca(nb, k, nrm, &d)) continue;
    bool planar = true;
    for (int j = 0; j < k && planar; ++j)
      planar = std::fabs(nrm[0] * nb[3 * j] + nrm[1] * nb[3 * j + 1] + nrm[2] * nb[3 * j + 2] + d) <=
               params.plane_threshold_m;
    if (!planar) continue;
    const double* pw = &world[3 * i];
    const double r = nrm[0] * pw[0] + nrm[1] * pw[1] + nrm[2] * pw[2] + d;
    // ... and a residual small for the point's range: s = 1 - 0.9 |r| / sqrt(|p|) > 0.9.
    const double* p_in = &points[3 * i];
    const double range = std::sqrt(p_in[0] * p_in[0] + p_in[1] * p_in[1] + p_in[2] * p_in[2]);
    const double s = 1.0 - 0.9 * std::fabs(r) / std::sqrt(std::max(range, 1e-12));
    if (!(s > 0.9)) continue;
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
      out.HtRinvz[a] += h[a] * r;
      for (int b = a; b < dim; ++b) out.HtRinvH[a * dim + b] += h[a] * h[b];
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

}  // namespace msotq
