"""The LIO hot path in the C++ core: `preprocess_scan`, `propagate`, `deskew_to_end`, `iekf_update`
(all iterations in one call) and `point_to_plane_terms`, each tested against its NumPy reference.

`point_to_plane_terms`: residuals r = n·p_world + d to PCA planes of the nearest map points (FAST-LIO2's
rejection rules), error state by right perturbation [δθ, δp] (+ [δθ_bl, δp_bl] with `estimate_extrinsic`),
returning Σ HᵀH and Σ Hᵀr over `point_noise_m2`. Raises ValueError on non-finite or non-rotation input.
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
                         return_rows: bool = False, max_correspondence_m: float = 0.0,
                         kernel_scale_m: float = 0.0) -> PlaneTerms:
    """Point-to-plane residuals of the scan against the map, as normal equations (module doc);
    `max_correspondence_m` and `kernel_scale_m` as in `lio_reference.point_to_plane_terms`."""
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
        bool(return_rows), float(max_correspondence_m), float(kernel_scale_m))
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
    """(body-frame points N x 3, absolute times N, non-finite points dropped): every `decimation`-th finite
    point with min <= range <= max in the lidar frame, mapped by p_body = R_body_lidar p + p_body_lidar."""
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
                convergence_threshold: float = 0.001, min_points: int = 20, reuse_radius_m: float = 0.0,
                max_correspondence_m: float = 0.0, kernel_scale_m: float = 0.0) -> dict:
    """FAST-LIO2's iterated update in one call (reference `lio.iterated_update`) over (R0, p0), `extra0` ([] or
    [v, bg, ba, g]) and prior P0: a dict of R, p, extra, P, information (6 x 6), iterations, converged, degenerate, n_valid."""
    if not isinstance(tree, IkdTree):
        raise TypeError(f"iekf_update: tree must be an IkdTree, got {type(tree).__name__}")
    pts = np.ascontiguousarray(points_body, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"iekf_update: points_body must be N x 3, got shape {pts.shape}")
    return _core.iekf_update(tree.core, pts, R0, p0, extra0, P0, int(n_neighbours),
                             float(max_neighbour_sq_dist_m2), float(plane_threshold_m), float(point_noise_m2),
                             int(max_iterations), float(convergence_threshold), int(min_points),
                             float(reuse_radius_m), float(max_correspondence_m), float(kernel_scale_m))


def exp_so3(w: np.ndarray) -> np.ndarray:
    """The core's Rodrigues formula (tests)."""
    return _core.exp_so3(_vec(w))


def log_so3(R: np.ndarray) -> np.ndarray:
    """The core's rotation vector of R, exact near π too (tests)."""
    return _core.log_so3(_vec(R))
