"""KISS-ICP (PyPI `kiss-icp`) as the LiDAR-only peer for benchmarks.

Its own defaults (`load_config(None)`: voxel = max_range / 100); per-point times are passed
as they are (KISS-ICP normalises them over the sweep), none for a scan without them. Poses are for the
base frame through the calibration, stamped at the sweep end like ours.
"""

from __future__ import annotations

import time

import numpy as np

from msotq.types import Trajectory


def run_kiss_icp(scans, T_base_lidar: np.ndarray) -> tuple[Trajectory, list[float]]:
    """Register every scan; returns the base trajectory and the per-scan time in ms."""
    from kiss_icp.config import load_config
    from kiss_icp.kiss_icp import KissICP

    kiss = KissICP(load_config(None))
    T_lidar_base = np.linalg.inv(np.asarray(T_base_lidar))
    stamps, poses, times_ms = [], [], []
    for scan in scans:
        ok = np.isfinite(scan.points_m).all(axis=1)
        pts = np.ascontiguousarray(scan.points_m[ok], dtype=np.float64)
        ts = np.ascontiguousarray(scan.time_offset_s[ok], dtype=np.float64)
        if ts.size == 0 or np.ptp(ts) == 0.0:
            ts = np.zeros(0)  # no per-point time: KISS-ICP skips its de-skew (it would divide by the span)
        t0 = time.perf_counter()
        kiss.register_frame(pts, ts)
        times_ms.append((time.perf_counter() - t0) * 1e3)
        stamps.append(scan.end_stamp_s)
        # KISS-ICP's world is its first LiDAR frame; express the base in it.
        poses.append(np.asarray(T_base_lidar) @ kiss.last_pose @ T_lidar_base)
    if not poses:
        return Trajectory(np.zeros(0), np.zeros((0, 4, 4))), times_ms
    return Trajectory(np.array(stamps), np.stack(poses)), times_ms
