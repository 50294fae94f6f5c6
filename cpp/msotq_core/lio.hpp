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
  // > 0: accept a residual when |r| and the nearest neighbour's distance are within this (an
  // adaptive threshold, as KISS-ICP's) instead of FAST-LIO2's range score; 0: the range score.
  double max_correspondence_m = 0.0;
  // > 0: Geman-McClure weights w = (c² / (c² + r²))² with c this scale, m; 0: unweighted.
  double kernel_scale_m = 0.0;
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


// ---- The rest of a FAST-LIO2 scan step: preprocessing, IMU propagation, backward de-skew and
// the whole iterated update, so that one scan costs a handful of calls from Python.
//
// State (imu_propagation.py): R = R_world_imu, p, v, gyro bias bg, accel bias ba, gravity g.
// Error state, 18 components, right perturbation for R: [dθ, dp, dv, dbg, dba, dg]; every
// boxplus keeps |g| (only its direction is estimated). Matrices are row-major.

struct NavState {
  double R[9];
  double p[3], v[3], bg[3], ba[3], g[3];
};

struct ImuNoise {
  double acc_cov = 0.1, gyr_cov = 0.1, bias_acc_cov = 1e-4, bias_gyr_cov = 1e-4;  // per sample, x dt²
};

// Piecewise-constant motion: segment j starts at t_s[j] with pose (R[j], p[j]), velocity v[j],
// and holds omega_imu[j] (bias-corrected, imu frame) and acc_world[j] (gravity included).
struct PropagationTrace {
  std::vector<double> t_s, R, p, v, omega_imu, acc_world;  // M, 9M, 3M, 3M, 3M, 3M
  std::size_t size() const { return t_s.size(); }
};

struct Propagation {
  NavState x;
  std::vector<double> P;  // 18 x 18
  PropagationTrace trace;
  int n_gaps = 0;
};

// Forward propagation from t0 to t1 over the samples with t0 < stamp <= t1 (stamps
// non-decreasing), midpoint rule per segment, the tail after the last sample holding it;
// covariance F P Fᵀ + Q in steps of about cov_step_s (0: every segment); a segment longer
// than max_gap_s coasts on constant velocity. Same algebra as imu_propagation.propagate.
Propagation imu_propagate(const NavState& x, const double* P, double t0_s, double t1_s,
                          const double* last_gyro, const double* last_acc, const double* stamps_s,
                          const double* gyro, const double* acc, std::int64_t n_imu,
                          const ImuNoise& noise, double max_gap_s, double cov_step_s);

// Backward propagation: each point (imu frame at its own time) into the imu frame at the end
// pose (R_end, p_end) through the trace. Points before the trace use its first segment.
std::vector<double> deskew_to_end(const double* points, const double* times_s, std::int64_t n,
                                  const PropagationTrace& trace, const double* R_end,
                                  const double* p_end);

// Finite points, every `decimation`-th, with min_range <= |p| <= max_range, mapped to the body
// frame (p_body = R_body_lidar p + p_body_lidar), with absolute times stamp + offset.
struct Preprocessed {
  std::vector<double> points, times_s;
  std::int64_t n_nonfinite = 0;
};
Preprocessed preprocess_scan(const double* points, const double* offsets_s, std::int64_t n,
                             double stamp_s, int decimation, double min_range_m, double max_range_m,
                             const double* R_body_lidar, const double* p_body_lidar);

struct IekfParams {
  PlaneFitParams plane;
  int max_iterations = 4;
  double convergence_threshold = 0.001;  // on each pose component of a step, rad / m
  std::int64_t min_points = 20;          // fewer valid residuals: degenerate, no update
  // A point that moved less than this since its last search keeps its neighbours (0: only
  // where they provably stay the nearest, which is exact).
  double reuse_radius_m = 0.0;
};

struct IekfResult {
  double R[9], p[3];
  std::vector<double> extra;  // the rest of the state (v, bg, ba, g for dim 18)
  std::vector<double> P;      // dim x dim
  std::vector<double> info;   // 6 x 6: the pose block of HᵀR⁻¹H at the last linearisation
  int iterations = 0;
  std::int64_t n_valid = 0;
  double sum_sq_residual_m2 = 0.0;
  std::int64_t n_searched = 0;  // kNN queries run over all iterations (the rest reused neighbours)
  bool converged = false, degenerate = false;
};

// FAST-LIO2's iterated update (eq. 18) on a state whose first six error components are the
// body pose [dθ, dp]: dim 6 (pose only, the LiDAR-only mode) or 18 (NavState order, extra =
// [v, bg, ba, g]). Each iteration searches the map afresh; step δ = A⁻¹(−HᵀR⁻¹r − P⁻¹(x ⊟ x̂))
// with A = HᵀR⁻¹H + P⁻¹; converged when every pose component of δ is below the threshold;
// posterior covariance A⁻¹ at the last linearisation (the prior when degenerate).
IekfResult iekf_update(const IkdTree& tree, const double* points_body, std::int64_t n,
                       const double* R0, const double* p0, const double* extra0, int dim,
                       const double* P0, const IekfParams& params);

// Small dense helpers, exposed for the tests: so(3) exp/log (rotation vector).
void exp_so3(const double w[3], double R[9]);
void log_so3(const double R[9], double w[3]);

}  // namespace msotq
