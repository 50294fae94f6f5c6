"""Analytic walking-like base trajectories and the IMU readings they produce.

Used by tests that need a known motion: the trajectory is ground truth by construction,
and IMU samples are what an ideal IMU at the base would measure, plus configurable noise.
"""

from __future__ import annotations

import numpy as np

from msotq.geometry import R_from_rpy, log_so3, make_T
from msotq.types import ImuBatch

GRAVITY_WORLD = np.array([0.0, 0.0, -9.81])


def base_pose(t: np.ndarray | float) -> np.ndarray:
    """T_world_base at time t: a curving walk at up to 0.5 m/s with a 2 Hz trot bounce and sway."""
    from scipy.integrate import cumulative_trapezoid

    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    grid = np.linspace(0.0, max(float(t.max()), 1e-3), max(int(t.max() * 1000), 2) + 1)
    g_yaw = 0.25 * np.sin(0.2 * grid) + 0.05 * grid
    g_v = 0.5 * (1 - np.exp(-grid))  # starts at rest
    gx = cumulative_trapezoid(g_v * np.cos(g_yaw), grid, initial=0.0)
    gy = cumulative_trapezoid(g_v * np.sin(g_yaw), grid, initial=0.0)
    x, y = np.interp(t, grid, gx), np.interp(t, grid, gy)
    yaw = 0.25 * np.sin(0.2 * t) + 0.05 * t
    z = 0.3 + 0.01 * np.sin(2 * np.pi * 2.0 * t) * (1 - np.exp(-t))
    roll = 0.02 * np.sin(2 * np.pi * 1.0 * t)
    pitch = 0.015 * np.sin(2 * np.pi * 2.0 * t + 0.5)
    return np.stack([make_T(R_from_rpy(r, pt, yw), np.array([xi, yi, zi]))
                     for r, pt, yw, xi, yi, zi in zip(roll, pitch, yaw, x, y, z)])


def trajectory(duration_s: float, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    stamps = np.arange(0.0, duration_s + 1e-9, 1.0 / rate_hz)
    return stamps, base_pose(stamps)


def imu_from_poses(stamps: np.ndarray, poses: np.ndarray, *, gyro_sigma: float = 0.0,
                   accel_sigma: float = 0.0, seed: int = 0) -> ImuBatch:
    """Ideal body-frame gyro and specific force by central differences of the poses."""
    dt = np.diff(stamps).mean()
    R = poses[:, :3, :3]
    p = poses[:, :3, 3]
    vel = np.gradient(p, dt, axis=0)
    acc = np.gradient(vel, dt, axis=0)
    gyro = np.zeros((len(stamps), 3))
    for i in range(len(stamps)):
        j0, j1 = max(i - 1, 0), min(i + 1, len(stamps) - 1)
        gyro[i] = log_so3(R[j0].T @ R[j1]) / ((j1 - j0) * dt)
    accel = np.einsum("nji,nj->ni", R, acc - GRAVITY_WORLD)
    rng = np.random.default_rng(seed)
    gyro = gyro + rng.normal(0.0, gyro_sigma, gyro.shape)
    accel = accel + rng.normal(0.0, accel_sigma, accel.shape)
    return ImuBatch(stamps, gyro, accel)


def drifting_odometry(poses: np.ndarray, sigma_rot_rad: float, sigma_trans_m: float, seed: int) -> np.ndarray:
    """An odometry that integrates noisy relative steps: drift grows like a random walk."""
    from msotq.geometry import exp_so3, inv_se3

    rng = np.random.default_rng(seed)
    out = [poses[0].copy()]
    for a, b in zip(poses[:-1], poses[1:]):
        step = inv_se3(a) @ b
        noise = make_T(exp_so3(rng.normal(0, sigma_rot_rad, 3)), rng.normal(0, sigma_trans_m, 3))
        out.append(out[-1] @ step @ noise)
    return np.stack(out)


def anchored_odometry(poses: np.ndarray, jitter_rot_rad: float, jitter_trans_m: float, slow_trans_m: float,
                      seed: int, corr_steps: float = 50.0) -> np.ndarray:
    """An odometry that registers against its own map (an LIO): its error is bounded, a white
    per-pose jitter on top of a slowly varying offset (AR(1), std `slow_trans_m`, correlation
    `corr_steps` poses), as measured for our LIO on the sim recordings."""
    from msotq.geometry import exp_so3

    rng = np.random.default_rng(seed)
    a = np.exp(-1.0 / corr_steps)
    slow = rng.normal(0, slow_trans_m, 3)
    out = []
    for T in poses:
        slow = a * slow + np.sqrt(1 - a * a) * rng.normal(0, slow_trans_m, 3)
        noise = make_T(exp_so3(rng.normal(0, jitter_rot_rad, 3)), slow + rng.normal(0, jitter_trans_m, 3))
        out.append(T @ noise)
    return np.stack(out)


def aligned_rmse(gt_xyz: np.ndarray, est_xyz: np.ndarray) -> float:
    """Translation RMSE after rigid (Umeyama, no scale) alignment of est onto gt."""
    mu_g, mu_e = gt_xyz.mean(0), est_xyz.mean(0)
    H = (est_xyz - mu_e).T @ (gt_xyz - mu_g)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    aligned = (est_xyz - mu_e) @ R.T + mu_g
    return float(np.sqrt(np.mean(np.sum((aligned - gt_xyz) ** 2, axis=1))))
