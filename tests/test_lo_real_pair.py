"""The LiDAR-only odometry on a real scan pair (small_gicp's, subsampled; tests/data/README.md):
from identity, with no IMU and no per-point time, the second pose against `T_target_source`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from msotq.calibration import Calibration
from msotq.config.lio import LioConfig
from msotq.io.ply import read_ply
from msotq.slam.imu_propagation import log_so3
from msotq.slam.lio import LioOdometry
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
