"""Voxel-grid downsampling (C++ core)."""

from __future__ import annotations

import numpy as np

from msotq import _core


def voxel_downsample(points_m: np.ndarray, voxel_m: float) -> np.ndarray:
    """One point per occupied voxel: the centroid of the points that fall in it.
    Raises ValueError on non-finite points or a non-positive voxel size."""
    pts = np.ascontiguousarray(points_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"voxel_downsample: expected N x 3 points, got {pts.shape}")
    return _core.voxel_downsample(pts, float(voxel_m))
