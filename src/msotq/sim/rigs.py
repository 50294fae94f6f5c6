"""Sensor rigs for the simulator's mounts (`sim.mounts` overrides) that mimic public datasets' rigs."""

from __future__ import annotations

import numpy as np

from msotq.calibration import R_BASE_OPTICAL
from msotq.geometry.se3 import rpy_from_R

# EuRoC MAV cam0's published T_BS: cam0 in the body (= IMU) frame, whose x is up, y right, z forward.
EUROC_T_BS_CAM0 = np.array([
    [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
    [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
    [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
    [0.0, 0.0, 0.0, 1.0]])


def euroc_like_mounts(camera_xyz_m: tuple[float, float, float] = (0.20, 0.0, 0.04)) -> dict:
    """`sim.mounts` overrides: the camera looking forward at `camera_xyz_m`, the IMU placed so that
    T_imu_cam is EuRoC's cam0 T_BS (the IMU 7 cm away, its axes x up, y right, z forward)."""
    U, _, Vt = np.linalg.svd(EUROC_T_BS_CAM0[:3, :3])  # the published rotation, orthonormalised
    R_imu_cam = U @ Vt
    R_base_imu = R_BASE_OPTICAL @ R_imu_cam.T
    p_base_imu = np.asarray(camera_xyz_m, dtype=float) - R_base_imu @ EUROC_T_BS_CAM0[:3, 3]
    return {"camera_xyz_m": tuple(camera_xyz_m), "camera_rpy_deg": (0.0, 0.0, 0.0), "imu_from_urdf": False,
            "imu_xyz_m": tuple(p_base_imu.tolist()), "imu_rpy_deg": tuple(np.degrees(rpy_from_R(R_base_imu)).tolist())}
