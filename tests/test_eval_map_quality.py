"""Map sharpness: the map a true trajectory builds has thin surfaces; a drifting one smears them."""

from __future__ import annotations

import numpy as np
import pytest

from msotq.errors import InputError
from msotq.eval.map_quality import map_sharpness_m, plane_residuals_m
from msotq.geometry import make_T, transform_points


def _room_scan(rng: np.random.Generator, n: int = 6000) -> np.ndarray:
    """Points on the floor and four walls of a 10 m × 10 m room, 1 mm noise, world frame."""
    u = rng.uniform(-5, 5, n)
    h = rng.uniform(0, 3, n)
    side = rng.integers(0, 5, n)
    pts = np.where(side[:, None] == 0, np.c_[u, rng.uniform(-5, 5, n), np.zeros(n)],
          np.where(side[:, None] == 1, np.c_[np.full(n, 5.0), u, h],
          np.where(side[:, None] == 2, np.c_[np.full(n, -5.0), u, h],
          np.where(side[:, None] == 3, np.c_[u, np.full(n, 5.0), h], np.c_[u, np.full(n, -5.0), h]))))
    return pts + rng.normal(0, 0.001, pts.shape)


def test_true_poses_make_a_sharper_map_than_drifting_ones() -> None:
    rng = np.random.default_rng(3)
    poses = [make_T(np.eye(3), np.array([0.3 * i, 0.1 * i, 0.0])) for i in range(8)]
    scans = [transform_points(np.linalg.inv(T), _room_scan(rng)) for T in poses]  # each in its lidar frame
    drift = [make_T(np.eye(3), T[:3, 3] + np.full(3, 0.02 * i)) for i, T in enumerate(poses)]
    sharp = map_sharpness_m(scans, poses, voxel_m=0.1)
    smeared = map_sharpness_m(scans, drift, voxel_m=0.1)
    # Planes sampled with 1 mm noise: the residual stays within a few mm; 2 cm a scan of drift
    # along every axis spreads each surface over 14 cm, several times that.
    assert sharp < 0.005
    assert smeared > 3 * sharp


def test_a_plane_has_near_zero_residual_and_bad_input_is_named() -> None:
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-1, 1, (500, 2)), np.zeros(500)]
    assert np.median(plane_residuals_m(plane, k=10)) < 1e-9
    with pytest.raises(InputError, match="expected an \\(N, 3\\) map"):
        plane_residuals_m(np.zeros((5, 3)), k=10)
    with pytest.raises(InputError, match="no scan points"):
        map_sharpness_m([], [])
