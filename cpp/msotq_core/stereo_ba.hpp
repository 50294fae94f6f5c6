// Local bundle adjustment of a stereo VO window: the same problem as the GTSAM graph of
// msotq.slam.vo_window (stereo and monocular projection factors under a Huber kernel, gyro
// rotation ties between consecutive keyframes, the first pose fixed), solved by
// Levenberg–Marquardt on the Schur complement, with GTSAM's default LM schedule.
//
// Conventions: poses are T_world_cam (row-major 4x4); a camera sees p_c = Rᵀ (X − t) and
// projects it as GTSAM's StereoCamera does, uL = fx x/z + cx, uR = fx (x − b)/z + cx,
// v = fy y/z + cy; an observation of a point behind its camera is switched off as in GTSAM
// (constant residual 2 fx, zero Jacobians). Pose updates are right perturbations
// ξ = [ω, ρ]: R <- R Exp(ω), t <- t + R ρ; points X <- X + δ.
#pragma once
#include <cstdint>
#include <vector>

namespace msotq {

struct StereoBaParams {
  double fx = 0, fy = 0, cx = 0, cy = 0, baseline_m = 0;
  double pixel_sigma_px = 1.0;
  double huber_px = 1.5;  // Huber threshold on the whitened residual's norm, in pixels
  int max_iterations = 5;
};

struct StereoBaResult {
  std::vector<double> poses;   // K x 4 x 4
  std::vector<double> points;  // M x 3
  bool ok = false;  // false: a factorisation failed (singular system); inputs returned
  double initial_cost = 0.0, cost = 0.0;  // Σ Huber ρ(‖e‖) + ½‖r_gyro‖²
  int iterations = 0;                      // accepted LM steps
};

// poses: K x 4 x 4 (K >= 2), points: M x 3; observation i sees point obs_index[2i+1] from
// keyframe obs_index[2i] at obs_px[3i..3i+2] = (uL, uR, v), uR NaN for a left-image-only
// observation. Ties (may be null): for k = 1..K-1, gyro_R_prev_cur[9(k-1)..] is the measured
// R_{k-1,k} and gyro_sigma_rad[k-1] its sigma (NaN or <= 0: no tie). Throws
// std::invalid_argument on bad input.
StereoBaResult stereo_window_ba(const double* poses, std::int64_t n_kf, const double* points,
                                std::int64_t n_points, const std::int64_t* obs_index,
                                const double* obs_px, std::int64_t n_obs,
                                const double* gyro_R_prev_cur, const double* gyro_sigma_rad,
                                const StereoBaParams& params);

}  // namespace msotq
