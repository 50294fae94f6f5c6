"""The LIO hot path in the C++ core: one scan is a handful of calls.

- `preprocess_scan`: finite, decimated, in-range points in the body frame, with their times.
- `propagate`: IMU forward propagation of the state and its 18 x 18 covariance (the algebra of
  `imu_propagation.propagate`, which is its NumPy reference).
- `deskew_to_end`: backward propagation of every point to the sweep end (reference:
  `imu_propagation.deskew_to_end`).
- `iekf_update`: the whole iterated update (kNN, plane fits, residuals, Jacobians, the normal
  equations' solve and the convergence test), all iterations in one call (reference:
  `msotq.slam.lio.iterated_update` over `lio_reference.point_to_plane_terms`).
- `point_to_plane_terms`: one iteration's residuals and normal equations, described next.

One call per iEKF iteration (docs/architecture.md, "LIO"):

    terms = point_to_plane_terms(tree, points_body, R_world_body, p_world_body)

- `points_body` (N x 3): de-skewed points in the body (IMU) frame; or in the lidar frame when
  `R_body_lidar` / `p_body_lidar` are given, which map them to the body frame first.
- `p_world = R_world_body @ p_body + p_world_body`; the `n_neighbours` nearest map points; a
  plane by PCA (unit normal n, offset d: n·x + d = 0). FAST-LIO2's rejection rules: the farthest
  neighbour's squared distance > `max_neighbour_sq_dist_m2`, any neighbour farther than
  `plane_threshold_m` from the plane, or s = 1 − 0.9·|r|/√‖p‖ ≤ 0.9 (‖p‖: the point as given).
- Residual `r_i = n_i·p_world_i + d_i`, the signed distance in metres at the given state.
- Error state by right perturbation, `R ← R·Exp(δθ)`, `p ← p + δp` (with `estimate_extrinsic`
  also `R_body_lidar ← R_body_lidar·Exp(δθ_bl)`, `p_body_lidar ← p_body_lidar + δp_bl`),
  ordered `[δθ, δp]` (6) or `[δθ, δp, δθ_bl, δp_bl]` (12); `H_i = ∂r_i/∂δx`, so
  r(x ⊞ δx) ≈ r + H δx.
- Returns `PlaneTerms`: `HtRinvH = Σ H_iᵀH_i / point_noise_m2`, `HtRinvz = Σ H_iᵀ r_i /
  point_noise_m2`, `n_valid`, `sum_sq_residual_m2`; with `return_rows` the per-point `valid`,
  `residual_m`, `H`, `normal_world` (zero where invalid). The normal's sign is arbitrary; r and
  H flip together, so the sums do not depend on it.
- FAST-LIO2 eq. 18 with z = r: δx = −K r − (I − K H) J⁻¹ (x ⊟ x̂), K = (HᵀR⁻¹H + P⁻¹)⁻¹ HᵀR⁻¹.
- Neighbours are searched afresh on every call; the GIL is released while it runs.

Raises ValueError on non-finite points or poses, a non-rotation matrix, n_neighbours < 3.
"""

from __future__ import annotations

import numpy as np

from msotq import _core
from msotq.slam import imu_propagation as ip
from msotq.slam.ikdtree import IkdTree
from msotq.slam.lio_reference import PlaneTerms  # one result type for both backends


def _f64(a: object | None) -> np.ndarray | None:
    return None if a is None else np.ascontiguousarray(a, dtype=np.float64)


def point_to_plane_terms(tree: IkdTree, points_body: np.ndarray, R_world_body: np.ndarray,
                         p_world_body: np.ndarray, *, R_body_lidar: np.ndarray | None = None,
                         p_body_lidar: np.ndarray | None = None, estimate_extrinsic: bool = False,
                         n_neighbours: int = 5, max_neighbour_sq_dist_m2: float = 5.0,
                         plane_threshold_m: float = 0.1, point_noise_m2: float = 0.001,
                         return_rows: bool = False) -> PlaneTerms:
    """Point-to-plane residuals of the scan against the map, as normal equations (module doc)."""
    if not isinstance(tree, IkdTree):
        raise ValueError(f"point_to_plane_terms: tree must be an IkdTree, got {type(tree).__name__}")
    pts = np.ascontiguousarray(points_body, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"point_to_plane_terms: points_body must be N x 3, got shape {pts.shape}")
    R = np.ascontiguousarray(R_world_body, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"point_to_plane_terms: R_world_body must be 3 x 3, got shape {R.shape}")
    out = _core.point_to_plane_terms(
        tree.core, pts, R, np.ascontiguousarray(p_world_body, dtype=np.float64).reshape(-1),
        _f64(R_body_lidar), _f64(p_body_lidar), bool(estimate_extrinsic), int(n_neighbours),
        float(max_neighbour_sq_dist_m2), float(plane_threshold_m), float(point_noise_m2),
        bool(return_rows))
    return PlaneTerms(out["HtRinvH"], out["HtRinvz"], int(out["n_valid"]),
                      float(out["sum_sq_residual_m2"]), out.get("valid"), out.get("residual_m"),
                      out.get("H"), out.get("normal_world"))


def fit_plane(points_m: np.ndarray) -> tuple[np.ndarray, float]:
    """The kernel's plane fit on its own: (unit normal n, d) with n·x + d = 0, by PCA."""
    pts = np.ascontiguousarray(points_m, dtype=np.float64)
    return _core.fit_plane_pca(pts)


def _vec(a: object) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).reshape(-1)


def preprocess_scan(points_m: np.ndarray, time_offset_s: np.ndarray, stamp_s: float, decimation: int,
                    min_range_m: float, max_range_m: float, R_body_lidar: np.ndarray,
                    p_body_lidar: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """(points in the body frame N x 3, absolute times N, number of non-finite points dropped):
    finite points (and times), every `decimation`-th of them, with min <= range <= max (lidar
    frame), mapped by p_body = R_body_lidar p + p_body_lidar."""
    pts = np.ascontiguousarray(points_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"preprocess_scan: points_m must be N x 3, got shape {pts.shape}")
    return _core.lio_preprocess(pts, time_offset_s, float(stamp_s), int(decimation), float(min_range_m),
                                float(max_range_m), R_body_lidar, p_body_lidar)


def propagate(x: ip.NavState, P: np.ndarray, t0_s: float, t1_s: float, last_gyro: np.ndarray,
              last_acc: np.ndarray, imu, noise: ip.ImuNoise, max_gap_s: float = 0.5,
              cov_step_s: float = 0.02) -> tuple[ip.NavState, np.ndarray, ip.PropagationTrace, int]:
    """`imu_propagation.propagate` in the C++ core: same arguments, same results."""
    # The core converts (and checks the sizes of) the arrays itself: no copies here.
    out = _core.imu_propagate(x.R, x.p, x.v, x.bg, x.ba, x.g, P, float(t0_s), float(t1_s), last_gyro, last_acc,
                              imu.stamp_s, imu.gyro_radps, imu.accel_mps2, float(noise.acc_cov),
                              float(noise.gyr_cov), float(noise.bias_acc_cov), float(noise.bias_gyr_cov),
                              float(max_gap_s), float(cov_step_s))
    x_new = ip.NavState(out["R"], out["p"], out["v"], out["bg"], out["ba"], out["g"])
    return x_new, out["P"], ip.PropagationTrace(*out["trace"]), int(out["n_gaps"])


def deskew_to_end(points_imu: np.ndarray, times_s: np.ndarray, trace: ip.PropagationTrace,
                  R_end: np.ndarray, p_end: np.ndarray) -> np.ndarray:
    """`imu_propagation.deskew_to_end` in the C++ core."""
    pts = np.ascontiguousarray(points_imu, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"deskew_to_end: points must be N x 3, got shape {pts.shape}")
    return _core.deskew_to_end(pts, times_s, trace.t_s, trace.R, trace.p, trace.v, trace.omega_imu,
                               trace.acc_world, R_end, p_end)


def iekf_update(tree: IkdTree, points_body: np.ndarray, R0: np.ndarray, p0: np.ndarray, extra0: np.ndarray,
                P0: np.ndarray, *, n_neighbours: int = 5, max_neighbour_sq_dist_m2: float = 5.0,
                plane_threshold_m: float = 0.1, point_noise_m2: float = 0.001, max_iterations: int = 4,
                convergence_threshold: float = 0.001, min_points: int = 20, reuse_radius_m: float = 0.0) -> dict:
    """FAST-LIO2's iterated update, every iteration in one call (lio.hpp; the NumPy reference is
    `msotq.slam.lio.iterated_update`).

    The state is the body pose (R0, p0) plus `extra0`: empty (the 6-dof LiDAR-only state) or
    [v, bg, ba, g] (12, `imu_propagation.NavState`, whose gravity keeps its norm). P0 is the
    prior covariance (6 x 6 or 18 x 18, error state [dθ, dp, ...] by right perturbation).
    Returns a dict: R, p, extra, P (posterior), iterations, n_valid, sum_sq_residual_m2,
    converged, degenerate (fewer than `min_points` residuals: no update, P = P0), n_searched
    (kNN queries over all iterations).

    Later iterations search a point again only where its neighbours may have changed (exact:
    the triangle inequality with the (k+1)-th neighbour), or, with `reuse_radius_m` > 0, where
    it moved more than that since its last search (FAST-LIO2 also keeps the neighbours of
    iterations that have not converged).
    """
    if not isinstance(tree, IkdTree):
        raise TypeError(f"iekf_update: tree must be an IkdTree, got {type(tree).__name__}")
    pts = np.ascontiguousarray(points_body, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"iekf_update: points_body must be N x 3, got shape {pts.shape}")
    return _core.iekf_update(tree.core, pts, R0, p0, extra0, P0, int(n_neighbours),
                             float(max_neighbour_sq_dist_m2), float(plane_threshold_m), float(point_noise_m2),
                             int(max_iterations), float(convergence_threshold), int(min_points),
                             float(reuse_radius_m))


def exp_so3(w: np.ndarray) -> np.ndarray:
    """The core's Rodrigues formula (tests)."""
    return _core.exp_so3(_vec(w))


def log_so3(R: np.ndarray) -> np.ndarray:
    """The core's rotation vector of R, exact near π too (tests)."""
    return _core.log_so3(_vec(R))
