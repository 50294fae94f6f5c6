"""Pure NumPy/SciPy reference of the LIO hot path with the C++ core's API: a voxel-downsampled map like
`IkdTree` and `point_to_plane_terms` like `lio_kernel`. It is slow but small enough to check by eye;
the core is tested against it, and the filter runs on it (`backend="reference"`) without the core.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


class ReferenceMap:
    """At most one point per voxel of side `resolution_m`, the one nearest the voxel centre
    (on-insert box downsampling, as the ikd-tree does), searched with a scipy k-d tree."""

    def __init__(self, resolution_m: float) -> None:
        self.resolution_m = float(resolution_m)
        self._points = np.zeros((0, 3))
        self._tree: cKDTree | None = None

    def __len__(self) -> int:
        return int(self._points.shape[0])

    def _keep_nearest_centre(self, pts: np.ndarray) -> np.ndarray:
        """One point per voxel: the nearest its centre (ties: the earlier one)."""
        keys = np.floor(pts / self.resolution_m).astype(np.int64)
        dist = np.linalg.norm(pts - (keys + 0.5) * self.resolution_m, axis=1)
        order = np.lexsort((np.arange(len(pts)), dist, keys[:, 2], keys[:, 1], keys[:, 0]))
        k = keys[order]
        first = np.r_[True, np.any(k[1:] != k[:-1], axis=1)]
        return pts[np.sort(order[first])]

    def add_points(self, points_m: np.ndarray, downsample: bool = True) -> int:
        n_before = len(self)
        both = np.vstack([self._points, np.asarray(points_m, dtype=np.float64).reshape(-1, 3)])
        self._points = self._keep_nearest_centre(both) if downsample else both
        self._tree = cKDTree(self._points) if len(self._points) else None
        return len(self) - n_before

    def add_points_to_empty_voxels(self, points_m: np.ndarray) -> int:
        """Insert the points whose voxel is empty, one per voxel (nearest its centre)."""
        pts = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        if not len(pts):
            return 0
        occupied = {tuple(k) for k in np.floor(self._points / self.resolution_m).astype(np.int64).tolist()}
        keys = np.floor(pts / self.resolution_m).astype(np.int64)
        new = np.array([tuple(k) not in occupied for k in keys.tolist()], dtype=bool)
        if not new.any():
            return 0
        fresh = self._keep_nearest_centre(pts[new])
        self._points = np.vstack([self._points, fresh])
        self._tree = cKDTree(self._points)
        return len(fresh)

    def crop_outside(self, center_xyz: np.ndarray, half_size_m: float) -> int:
        """Delete the points outside the axis-aligned cube of half side `half_size_m`."""
        c = np.asarray(center_xyz, dtype=np.float64)
        keep = np.all(np.abs(self._points - c) <= half_size_m, axis=1)
        n_drop = int((~keep).sum())
        if n_drop:
            self._points = self._points[keep]
            self._tree = cKDTree(self._points) if len(self._points) else None
        return n_drop

    def knn(self, queries_m: np.ndarray, k: int = 5) -> tuple[np.ndarray, np.ndarray]:
        """(squared distances (M, k), neighbours (M, k, 3)); inf / NaN where the map has fewer than k."""
        m = queries_m.shape[0]
        if self._tree is None or m == 0:
            return np.full((m, k), np.inf), np.full((m, k, 3), np.nan)
        d, i = self._tree.query(queries_m, k=k)
        d, i = d.reshape(m, k), i.reshape(m, k)
        valid = np.isfinite(d)
        nb = np.where(valid[..., None], self._points[np.where(valid, i, 0)], np.nan)
        return np.where(valid, d * d, np.inf), nb

    def box_search(self, min_xyz: np.ndarray, max_xyz: np.ndarray) -> np.ndarray:
        """The points in the closed box (K x 3)."""
        inside = np.all((self._points >= np.asarray(min_xyz)) & (self._points <= np.asarray(max_xyz)), axis=1)
        return self._points[inside]

    def points(self) -> np.ndarray:
        return self._points.copy()


def fit_planes(neighbours: np.ndarray, sq_dists: np.ndarray, max_sq_dist_m2: float,
               plane_threshold_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plane n·x + d = 0 by PCA of each neighbour set: (valid (N,), unit normals (N, 3), d (N,)), rejected
    as FAST-LIO2 does beyond `max_sq_dist_m2` or with a neighbour over `plane_threshold_m` off the plane."""
    valid = np.isfinite(sq_dists).all(axis=1) & (sq_dists.max(axis=1, initial=0.0) <= max_sq_dist_m2)
    A = np.where(valid[:, None, None], neighbours, 0.0)
    centroid = A.mean(axis=1)
    D = A - centroid[:, None]
    cov = np.einsum("nki,nkj->nij", D, D)
    _, vecs = np.linalg.eigh(cov)
    normal = vecs[:, :, 0]
    d = -np.einsum("ni,ni->n", normal, centroid)
    dist = np.abs(np.einsum("nkj,nj->nk", A, normal) + d[:, None])
    valid &= (dist <= plane_threshold_m).all(axis=1)
    normal[~valid] = 0.0
    d[~valid] = 0.0
    return valid, normal, d


@dataclass(frozen=True)
class PlaneTerms:
    HtRinvH: np.ndarray  # (6, 6) or (12, 12)
    HtRinvz: np.ndarray  # (6,) or (12,)
    n_valid: int
    sum_sq_residual_m2: float
    valid: np.ndarray | None = None  # (N,) with return_rows
    residual_m: np.ndarray | None = None  # (N,)
    H: np.ndarray | None = None  # (N, 6|12)
    normal_world: np.ndarray | None = None  # (N, 3)


def point_to_plane_terms(tree, points_body: np.ndarray, R_world_body: np.ndarray, p_world_body: np.ndarray, *,
                         R_body_lidar: np.ndarray | None = None, p_body_lidar: np.ndarray | None = None,
                         estimate_extrinsic: bool = False, n_neighbours: int = 5,
                         max_neighbour_sq_dist_m2: float = 5.0, plane_threshold_m: float = 0.1,
                         point_noise_m2: float = 0.001, return_rows: bool = False,
                         max_correspondence_m: float = 0.0, kernel_scale_m: float = 0.0) -> PlaneTerms:
    """Point-to-plane residuals r = n·p_world + d and normal equations by right perturbation (dr/ddp = nᵀ); a valid plane and
    s = 1 - 0.9|r|/sqrt(‖p‖) > 0.9, or |r| and nearest neighbour ≤ `max_correspondence_m`; Geman-McClure rows at `kernel_scale_m`."""
    pts = np.asarray(points_body, dtype=np.float64)
    R = np.asarray(R_world_body, dtype=np.float64)
    t = np.asarray(p_world_body, dtype=np.float64)
    has_ext = R_body_lidar is not None or p_body_lidar is not None
    R_bl = np.eye(3) if R_body_lidar is None else np.asarray(R_body_lidar, dtype=np.float64)
    t_bl = np.zeros(3) if p_body_lidar is None else np.asarray(p_body_lidar, dtype=np.float64)
    p_body = pts @ R_bl.T + t_bl if has_ext else pts
    world = p_body @ R.T + t
    sq, nb = tree.knn(world, n_neighbours)
    ok, normal, d = fit_planes(nb, sq, max_neighbour_sq_dist_m2, plane_threshold_m)
    r = np.einsum("ni,ni->n", world, normal) + d
    if max_correspondence_m > 0:
        ok &= (np.abs(r) <= max_correspondence_m) & (sq.min(axis=1, initial=np.inf) <= max_correspondence_m**2)
    else:
        score = 1.0 - 0.9 * np.abs(r) / np.sqrt(np.maximum(np.linalg.norm(pts, axis=1), 1e-12))
        ok &= score > 0.9
    c = normal @ R  # row i: Rᵀ n_i
    cols = [np.cross(p_body, c), normal]
    if estimate_extrinsic:
        cols += [np.cross(pts, c @ R_bl), c]
    H = np.hstack(cols)
    H[~ok] = 0.0
    r = np.where(ok, r, 0.0)
    w = np.ones_like(r) if kernel_scale_m <= 0 else (kernel_scale_m**2 / (kernel_scale_m**2 + r * r)) ** 2
    Hw = H * w[:, None]
    terms = PlaneTerms(Hw.T @ H / point_noise_m2, Hw.T @ r / point_noise_m2, int(ok.sum()), float(r @ r))
    if not return_rows:
        return terms
    normal = np.where(ok[:, None], normal, 0.0)
    return PlaneTerms(terms.HtRinvH, terms.HtRinvz, terms.n_valid, terms.sum_sq_residual_m2, ok, r, H, normal)
