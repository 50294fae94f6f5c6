"""LiDAR-only robustness: KISS-ICP's adaptive threshold, the degeneracy measure, and the robust cost that
picks among registrations from several starts (docs/decisions/slam-lo-restarts.md)."""

from __future__ import annotations

import numpy as np

_SEARCH_POINTS = 1024  # the correlative search's points: its cost is linear in them


def prior_error_m(R_pred_post: np.ndarray, t_pred_post: np.ndarray, lever_m: float) -> float:
    """How far a correction moves a point at `lever_m`: |t| + 2 lever sin(θ/2) (KISS-ICP's model error)."""
    theta = float(np.arccos(np.clip(0.5 * (np.trace(R_pred_post) - 1.0), -1.0, 1.0)))
    return float(np.linalg.norm(t_pred_post)) + 2.0 * float(lever_m) * np.sin(0.5 * theta)


class AdaptiveThreshold:
    """KISS-ICP's adaptive threshold: sigma, the RMS prior error |t| + 2 r_max sin(θ/2) over the scans
    whose error exceeds `min_motion_m` (`initial_m` before any)."""

    def __init__(self, initial_m: float, min_motion_m: float) -> None:
        self.initial_m, self.min_motion_m = float(initial_m), float(min_motion_m)
        self._sse, self._n = 0.0, 0

    def sigma_m(self) -> float:
        return self.initial_m if self._n == 0 else float(np.sqrt(self._sse / self._n))

    def update(self, R_pred_post: np.ndarray, t_pred_post: np.ndarray, max_range_m: float) -> None:
        err = prior_error_m(R_pred_post, t_pred_post, max_range_m)
        if err > self.min_motion_m:
            self._sse += err * err
            self._n += 1


def degeneracy(information: np.ndarray, scale_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Ascending eigen-pairs of the 6 x 6 pose information, rotation scaled by 1/`scale_m` and all by the
    translation trace (so its eigenvalues sum to 1): one plane in view gives two zeros, a corridor one."""
    A = np.asarray(information, dtype=np.float64)
    tr = float(np.trace(A[3:, 3:]))
    if not tr > 0:
        return np.zeros(6), np.eye(6)
    d = np.r_[np.full(3, 1.0 / max(scale_m, 1e-9)), np.ones(3)]
    return np.linalg.eigh((A * np.outer(d, d)) / tr)


def robust_cost(valid: np.ndarray, residual_m: np.ndarray, scale_m: float) -> float:
    """Mean Geman-McClure cost r²/(r² + s²) over all points, an unmatched point costing 1 (its maximum)."""
    ok = np.asarray(valid, dtype=bool)
    n = ok.shape[0]
    if n == 0:
        return 1.0
    r2 = np.square(np.asarray(residual_m, dtype=np.float64)[ok])
    return float((np.sum(r2 / (r2 + scale_m * scale_m)) + (n - r2.shape[0])) / n)


def plane_cost(plane_terms, tree, points_body: np.ndarray, R: np.ndarray, p: np.ndarray, c, gate) -> float:
    """`robust_cost` of the scan at (R, p) against the map, with `plane_terms` (either backend's) at `gate`."""
    t = plane_terms(tree, points_body, R, p, n_neighbours=c.n_neighbours, max_neighbour_sq_dist_m2=c.max_neighbour_sq_dist_m2,
                    plane_threshold_m=c.plane_threshold_m, point_noise_m2=c.point_noise_m2, return_rows=True,
                    max_correspondence_m=gate.max_correspondence_m, kernel_scale_m=gate.kernel_scale_m)
    return robust_cost(t.valid, t.residual_m, gate.kernel_scale_m)


def correlative_search(map_m: np.ndarray, scan_body_m: np.ndarray, R0: np.ndarray, p0: np.ndarray, voxel_m: float,
                       radius_m: float, yaws_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The pose (R, p) near (R0, p0), offset by yaw about z and by a horizontal grid step of `voxel_m` within
    `radius_m`, whose scan points fall into the most voxels the map occupies; and that fraction."""
    v = float(voxel_m)
    n_off = int(np.ceil(radius_m / v))
    reach = float(np.max(np.linalg.norm(scan_body_m, axis=1), initial=0.0)) + v
    half = np.array([reach + (n_off + 1) * v] * 2 + [reach])
    lo = p0 - half
    dims = np.ceil(2 * half / v).astype(np.int64) + 1
    cells = np.floor((map_m - lo) / v).astype(np.int64)
    cells = cells[np.all((cells >= 0) & (cells < dims), axis=1)]
    grid = np.zeros(int(np.prod(dims)), dtype=np.int32)
    grid[np.ravel_multi_index(cells.T, dims)] = 1
    g = np.arange(-n_off, n_off + 1)
    dx, dy = np.meshgrid(g, g, indexing="ij")
    keep = dx * dx + dy * dy <= n_off * n_off
    off_flat = (dx[keep] * dims[1] * dims[2] + dy[keep] * dims[2]).astype(np.int64)
    best = (-1, R0, p0)
    for yaw in yaws_rad:
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R0
        q = np.floor((scan_body_m @ R.T + p0 - lo) / v).astype(np.int64)
        flat = np.ravel_multi_index(q.T, dims)
        hits = grid[flat[None, :] + off_flat[:, None]].sum(axis=1)
        k = int(np.argmax(hits))
        if hits[k] > best[0]:
            best = (int(hits[k]), R, p0 + v * np.array([dx[keep][k], dy[keep][k], 0.0]))
    return best[1], best[2], best[0] / max(scan_body_m.shape[0], 1)


def search_pose(tree, starts_m: np.ndarray, R0: np.ndarray, scan_body_m: np.ndarray, voxel_m: float,
                max_radius_m: float, yaws_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`correlative_search` over a disc that holds every start position (K x 3) plus four voxels, against the
    map points of `tree` around it, with about `_SEARCH_POINTS` of the scan points within `max_radius_m` of the sensor."""
    centre = starts_m.mean(axis=0)
    reach_m = min(float(np.max(np.linalg.norm(starts_m - centre, axis=1))) + 4.0 * voxel_m, max_radius_m)
    box_m = reach_m + max_radius_m
    local = np.asarray(tree.box_search(centre - box_m, centre + box_m)).reshape(-1, 3)
    near = scan_body_m[np.linalg.norm(scan_body_m, axis=1) < max_radius_m]
    near = near[:: max(1, near.shape[0] // _SEARCH_POINTS)]
    R, p, _ = correlative_search(local, near, R0, centre, voxel_m, reach_m, yaws_rad)
    return R, p
