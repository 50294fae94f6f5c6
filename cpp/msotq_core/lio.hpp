// The LIO hot path: point-to-plane residuals against the ikd-tree map and their normal
// equations for the iterated error-state Kalman update of FAST-LIO2 (Xu et al. 2022, eq. 18).
//
// Conventions (docs/architecture.md, "LIO"): points come de-skewed in the body (IMU) frame, or
// in the lidar frame when an extrinsic is given; error state by right perturbation
// R <- R Exp(dθ), p <- p + dp (and R_bl <- R_bl Exp(dθ_bl), p_bl <- p_bl + dp_bl), ordered
// [dθ, dp] or [dθ, dp, dθ_bl, dp_bl]; residual r = n·p_world + d, H = dr/dx.
#pragma once
#include <cstdint>
#include <vector>

#include "ikdtree.hpp"

namespace msotq {

struct PlaneFitParams {
  int n_neighbours = 5;
  double max_neighbour_sq_dist_m2 = 5.0;  // reject when the farthest neighbour is beyond
  double plane_threshold_m = 0.1;         // reject when any neighbour is farther from the plane
  double point_noise_m2 = 0.001;          // variance of one residual (R)
};

struct PlaneTerms {
  int dim = 6;
  std::vector<double> HtRinvH;  // dim x dim, row-major
  std::vector<double> HtRinvz;  // dim
  std::int64_t n_valid = 0;
  double sum_sq_residual_m2 = 0.0;
  // Per point, filled only when asked for (zero where invalid).
  std::vector<std::uint8_t> valid;
  std::vector<double> residual_m;
  std::vector<double> H;             // n x dim
  std::vector<double> normal_world;  // n x 3
};

// Plane n·x + d = 0 through k points by PCA: n the least eigenvector of their scatter,
// d = -n·centroid. Returns false when fewer than 3 points are given.
bool fit_plane_pca(const double* pts, int k, double normal[3], double* d);

// R_world_body, R_body_lidar: row-major 3x3. R_body_lidar/p_body_lidar may be null (identity,
// zero): then the points are in the body frame.
PlaneTerms point_to_plane_terms(const IkdTree& tree, const double* points, std::int64_t n,
                                const double* R_world_body, const double* p_world_body,
                                const double* R_body_lidar, const double* p_body_lidar,
                                bool estimate_extrinsic, const PlaneFitParams& params,
                                bool return_rows);

}  // namespace msotq
