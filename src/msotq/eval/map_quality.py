"""Map sharpness without ground truth: how thin the surfaces of a map built from a trajectory are.

Each scan is downsampled on a voxel grid and put into the world by the trajectory being scored;
sampled map points are scored by their distance to the plane of their nearest neighbours, drawn
from every scan. A drifting or jittering trajectory smears surfaces, raising the median residual.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from scipy.spatial import cKDTree

from msotq.errors import InputError
from msotq.geometry import transform_points, voxel_downsample


def map_from_trajectory(scans_lidar: Iterable[np.ndarray], T_world_lidar: Iterable[np.ndarray],
                        voxel_m: float) -> np.ndarray:
    """(N, 3) world points: each scan (lidar frame) downsampled at `voxel_m` and moved by its pose;
    scans are not merged on one grid, which would hide a smear thinner than a voxel."""
    clouds = [transform_points(np.asarray(T), voxel_downsample(np.asarray(p), voxel_m))
              for p, T in zip(scans_lidar, T_world_lidar) if len(p)]
    if not clouds:
        raise InputError("map sharpness: no scan points to build a map from")
    return np.concatenate(clouds)


def plane_residuals_m(map_points: np.ndarray, k: int = 20, max_samples: int = 20000,
                      seed: int = 0) -> np.ndarray:
    """|distance| of sampled map points to the least-squares plane of their k nearest neighbours."""
    pts = np.asarray(map_points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] <= k:
        raise InputError(f"map sharpness: expected an (N, 3) map with N > {k}, got shape {pts.shape}")
    rng = np.random.default_rng(seed)
    idx = rng.choice(pts.shape[0], size=min(max_samples, pts.shape[0]), replace=False)
    _, nn = cKDTree(pts).query(pts[idx], k=k + 1)
    neighbours = pts[nn[:, 1:]]  # (S, k, 3), the query point itself left out
    centred = neighbours - neighbours.mean(axis=1, keepdims=True)
    normals = np.linalg.svd(centred, full_matrices=False)[2][:, -1, :]  # least-variance direction
    return np.abs(np.einsum("ij,ij->i", pts[idx] - neighbours.mean(axis=1), normals))


def map_sharpness_m(scans_lidar: Iterable[np.ndarray], T_world_lidar: Iterable[np.ndarray],
                    voxel_m: float = 0.2, k: int = 20) -> float:
    """The median plane residual (m) of the map the trajectory builds: lower is sharper."""
    return float(np.median(plane_residuals_m(map_from_trajectory(scans_lidar, T_world_lidar, voxel_m), k)))
