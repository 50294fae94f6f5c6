"""Incremental k-d tree map (ikd-Tree, as in FAST-LIO2), C++ core.

At most one point per voxel of `resolution_m` (nearest its centre), lazy deletes and scapegoat
rebuilds (`alpha_bal`, `alpha_del`). Every method raises ValueError on bad input (non-finite
points, k < 1, min > max). Queries may run from several threads; order mutations yourself.
"""

from __future__ import annotations

import numpy as np

from msotq import _core


def _points(a: np.ndarray, what: str) -> np.ndarray:
    pts = np.ascontiguousarray(a, dtype=np.float64)
    if pts.ndim == 1 and pts.size == 0:
        pts = pts.reshape(0, 3)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"IkdTree.{what}: expected an N x 3 array, got shape {pts.shape}")
    return pts


def _vec3(a: object, what: str) -> np.ndarray:
    v = np.ascontiguousarray(a, dtype=np.float64).reshape(-1)
    if v.shape != (3,):
        raise ValueError(f"IkdTree.{what}: expected 3 coordinates, got shape {v.shape}")
    return v


class IkdTree:
    """The LIO map: insert with downsampling, box delete, kNN and radius search."""

    def __init__(self, resolution_m: float, alpha_bal: float = 0.6, alpha_del: float = 0.5) -> None:
        self._tree = _core.IkdTree(float(resolution_m), float(alpha_bal), float(alpha_del))

    @property
    def core(self) -> object:
        """The C++ tree, for the other façades of the core (`msotq.slam.lio_kernel`) only."""
        return self._tree

    @property
    def resolution_m(self) -> float:
        return float(self._tree.resolution_m)

    def add_points(self, points_m: np.ndarray, downsample: bool = True) -> int:
        """Insert N x 3 world points; returns how many are now in the map. With `downsample`, a new point
        replaces its voxel's map point only if nearer the voxel centre."""
        return int(self._tree.add_points(_points(points_m, "add_points"), bool(downsample)))

    def add_points_to_empty_voxels(self, points_m: np.ndarray) -> int:
        """Insert the N x 3 world points whose voxel is still empty, one per voxel (nearest its centre), as
        FAST-LIO2's map update does; one hash lookup each, far cheaper than `add_points`. Returns the count."""
        return int(self._tree.add_points_to_empty_voxels(_points(points_m, "add_points_to_empty_voxels")))

    def delete_box(self, min_xyz: object, max_xyz: object) -> int:
        """Delete the points in the closed box; returns how many were deleted."""
        return int(self._tree.delete_box(_vec3(min_xyz, "delete_box"), _vec3(max_xyz, "delete_box")))

    def crop_outside(self, center_xyz: object, half_size_m: float) -> int:
        """Delete every point outside the cube of half side `half_size_m` around `center_xyz`, which keeps
        memory bounded as the robot travels; returns how many were deleted."""
        c = _vec3(center_xyz, "crop_outside")
        h = float(half_size_m)
        if not (np.isfinite(h) and h > 0):
            raise ValueError(f"IkdTree.crop_outside: half_size_m must be finite and > 0, got {h}")
        return int(self._tree.delete_outside_box(c - h, c + h))

    def knn(self, queries_m: np.ndarray, k: int = 5, max_dist_sq: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """k nearest map points per query: (dist_sq M x k, points M x k x 3), ascending, without the GIL;
        entries missing within `max_dist_sq` (inclusive) are inf and NaN."""
        q = _points(queries_m, "knn")
        if int(k) < 1:
            raise ValueError(f"IkdTree.knn: k must be >= 1, got {k}")
        return self._tree.knn(q, int(k), float(max_dist_sq))

    def radius_search(self, q_xyz: object, radius_m: float) -> np.ndarray:
        """Map points within `radius_m` of `q_xyz` (K x 3), nearest first."""
        _, pts = self._tree.radius_search(_vec3(q_xyz, "radius_search"), float(radius_m))
        return pts

    def box_search(self, min_xyz: object, max_xyz: object) -> np.ndarray:
        """Map points in the closed box (K x 3)."""
        return self._tree.box_search(_vec3(min_xyz, "box_search"), _vec3(max_xyz, "box_search"))

    def points(self) -> np.ndarray:
        """Every valid map point (N x 3), e.g. to save the map."""
        return self._tree.points()

    def __len__(self) -> int:
        return int(self._tree.valid_size())

    @property
    def n_nodes(self) -> int:
        """Nodes in the tree, lazily deleted ones included (memory, not map size)."""
        return int(self._tree.size())

    def depth(self) -> int:
        """Nodes on the longest root-to-leaf path (tests and benchmarks)."""
        return int(self._tree.depth())

    @property
    def rebuild_count(self) -> int:
        return int(self._tree.rebuild_count())
