"""The LiDAR-only odometry on a real scan pair (small_gicp's, subsampled; tests/data/README.md):
from identity, with no IMU and no per-point time, the second pose against `T_target_source`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from msotq.calibration import Calibration
from msotq.config.lio import LioConfig
from msotq.geometry import exp_so3
from msotq.io.ply import read_ply
from msotq.slam.imu_propagation import log_so3
from msotq.slam.lio import LioOdometry
from msotq.slam.lo_global import register_global
from msotq.types import ImuBatch, LidarScan

DATA = Path(__file__).parent / "data" / "small_gicp"


def _scan(stamp_s: float, pts: np.ndarray) -> LidarScan:
    n = pts.shape[0]
    return LidarScan(stamp_s, pts, np.zeros(n, np.float32), np.zeros(n), np.zeros(n, np.uint16), "lidar")


@pytest.mark.parametrize("backend", ["core", "reference"])
def test_pair_from_identity_reaches_the_reference(backend: str) -> None:
    """The source moved 0.5 m and 0.7° from the target. Tolerances: 2 cm (the issue's bar) and 0.2°:
    the reference is GICP's optimum at a 0.1 m voxel, and GICP's own at 0.05-0.5 m lie 0.13-0.33° from it."""
    T_ref = np.loadtxt(DATA / "T_target_source.txt")
    odo = LioOdometry(LioConfig(), Calibration(), mode="lo", backend=backend)
    odo.process(_scan(0.0, read_ply(DATA / "target.ply").points), ImuBatch.empty())
    est = odo.process(_scan(0.1, read_ply(DATA / "source.ply").points), ImuBatch.empty())
    E = np.linalg.inv(T_ref) @ est.T_world_base
    assert np.linalg.norm(E[:3, 3]) < 0.02
    assert np.degrees(np.linalg.norm(log_so3(E[:3, :3]))) < 0.2
    assert odo.stats["deskew"] == "none" and odo.stats["degenerate_scans"] == 0
    assert odo.last_timing_ms["degeneracy_min_eig"] > odo.cfg.degeneracy_min_eigenvalue


def _moved(pts: np.ndarray, x_m: float, y_m: float, yaw_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The points in a frame `T` away (x, y, yaw), and `T`."""
    T = np.eye(4)
    T[:3, :3] = exp_so3(np.array([0.0, 0.0, np.radians(yaw_deg)]))
    T[:3, 3] = [x_m, y_m, 0.0]
    return pts @ T[:3, :3].T + T[:3, 3], T


@pytest.mark.parametrize("x_m, y_m, yaw_deg", [(3.0, 1.0, 40.0), (5.0, 0.0, 120.0), (0.0, 0.0, 180.0)])
def test_global_registration_needs_no_prior(x_m: float, y_m: float, yaw_deg: float) -> None:
    """FPFH + RANSAC places the source, moved metres and up to 180° away, within 1.5 voxels (the RANSAC
    inlier distance, 0.22 m) and 1.5° of the reference: the reach of the point-to-plane refinement after it."""
    T_ref = np.loadtxt(DATA / "T_target_source.txt")
    src, T_move = _moved(read_ply(DATA / "source.ply").points, x_m, y_m, yaw_deg)
    match = register_global(src, read_ply(DATA / "target.ply").points, 0.15)
    assert match is not None
    T_true = T_ref @ np.linalg.inv(T_move)
    assert np.linalg.norm(match.t - T_true[:3, 3]) < 0.22
    assert np.degrees(np.linalg.norm(log_so3(match.R.T @ T_true[:3, :3]))) < 1.5


def _jump_error(global_start: str) -> tuple[float, float]:
    """Two scans at rest, then the source 3.2 m and 40° past the target: the repeated (zero) step is far
    outside the correlative search's ±10° about it. The translation (m) and rotation (deg) errors."""
    tgt = read_ply(DATA / "target.ply").points
    src, T_move = _moved(read_ply(DATA / "source.ply").points, 3.0, 1.0, 40.0)
    odo = LioOdometry(LioConfig(lo_global_start=global_start), Calibration(), mode="lo")
    odo.process(_scan(0.0, tgt), ImuBatch.empty())
    odo.process(_scan(0.1, tgt), ImuBatch.empty())
    est = odo.process(_scan(0.2, src), ImuBatch.empty())
    E = np.linalg.inv(np.loadtxt(DATA / "T_target_source.txt") @ np.linalg.inv(T_move)) @ est.T_world_base
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(np.linalg.norm(log_so3(E[:3, :3]))))


def test_a_jump_past_the_search_window_is_tracked_from_the_global_start() -> None:
    """With the global start the jump is within 10 cm and 2°; without it, more than a metre off. The moved
    frame changes each point's range, so the scan's auto voxel and range cut differ from the pair test's."""
    dist_m, angle_deg = _jump_error("on")
    assert dist_m < 0.10 and angle_deg < 2.0
    assert _jump_error("off")[0] > 1.0
