"""IMU state on the manifold, forward propagation with covariance, and backward de-skew.

The state follows FAST-LIO2 (without the LiDAR-IMU extrinsic, which comes from the
calibration): R = R_world_imu on SO(3), p and v of the IMU in the world, gyro and accel
biases, and gravity g in the world. Gravity is a 3-vector with a norm constraint: its error
state has 3 components and every boxplus re-projects it onto the sphere of radius |g|, so
that only its direction is estimated (a cheaper stand-in for FAST-LIO2's S² chart).

Error state, 18 components (right perturbation for rotation: R_true = R exp(dθ)):
    [dθ 0:3, dp 3:6, dv 6:9, dbg 9:12, dba 12:15, dg 15:18]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msotq.geometry.se3 import exp_so3, hat, log_so3
from msotq.types import ImuBatch

DIM = 18
ROT, POS, VEL, BG, BA, GRAV = (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15), slice(15, 18))


@dataclass(frozen=True)
class NavState:
    R: np.ndarray  # R_world_imu
    p: np.ndarray  # position of the imu in the world, m
    v: np.ndarray  # velocity in the world, m/s
    bg: np.ndarray  # gyro bias, rad/s
    ba: np.ndarray  # accel bias, m/s^2
    g: np.ndarray  # gravity in the world, m/s^2


@dataclass(frozen=True)
class ImuNoise:
    """FAST-LIO2's convention: per-sample variances, entering Q scaled by dt^2."""

    acc_cov: float = 0.1
    gyr_cov: float = 0.1
    bias_acc_cov: float = 1e-4
    bias_gyr_cov: float = 1e-4


@dataclass(frozen=True)
class PropagationTrace:
    """Piecewise-constant motion over the propagated interval, for de-skewing.

    Segment j starts at `t_s[j]` with pose (R[j], p[j]), velocity v[j], and holds the
    bias-corrected angular rate omega_imu[j] (imu frame) and acceleration acc_world[j]
    (world frame, gravity included) until the next segment starts.
    """

    t_s: np.ndarray  # (M,)
    R: np.ndarray  # (M, 3, 3)
    p: np.ndarray  # (M, 3)
    v: np.ndarray  # (M, 3)
    omega_imu: np.ndarray  # (M, 3)
    acc_world: np.ndarray  # (M, 3)


def boxplus(x: NavState, dx: np.ndarray) -> NavState:
    g = x.g + dx[GRAV]
    g = g * (np.linalg.norm(x.g) / max(np.linalg.norm(g), 1e-12))
    return NavState(x.R @ exp_so3(dx[ROT]), x.p + dx[POS], x.v + dx[VEL], x.bg + dx[BG], x.ba + dx[BA], g)


def boxminus(a: NavState, b: NavState) -> np.ndarray:
    """a ⊟ b: the error state that takes b to a."""
    return np.concatenate([log_so3(b.R.T @ a.R), a.p - b.p, a.v - b.v, a.bg - b.bg, a.ba - b.ba, a.g - b.g])


def exp_so3_batch(w: np.ndarray) -> np.ndarray:
    """Rodrigues for (N, 3) rotation vectors -> (N, 3, 3)."""
    theta = np.linalg.norm(w, axis=1)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1.0 - np.cos(safe)) / safe**2)
    K = np.zeros((w.shape[0], 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    return np.eye(3)[None] + a[:, None, None] * K + b[:, None, None] * (K @ K)


def _step(x: NavState, P: np.ndarray, gyro: np.ndarray, acc: np.ndarray, dt: float, noise: ImuNoise,
          coast: bool) -> tuple[NavState, np.ndarray, np.ndarray, np.ndarray]:
    """One Euler step of the kinematics and of P = F P F^T + (dt Fw) Q (dt Fw)^T.

    `coast` (an IMU gap): the accelerometer is not trusted over the gap, so velocity is held
    and only the process noise grows.
    """
    omega = gyro - x.bg
    a_imu = acc - x.ba
    acc_world = np.zeros(3) if coast else x.R @ a_imu + x.g
    R_new = x.R @ exp_so3(omega * dt)
    p_new = x.p + x.v * dt + 0.5 * acc_world * dt * dt
    v_new = x.v + acc_world * dt

    F = np.eye(DIM)
    F[ROT, ROT] = exp_so3(-omega * dt)
    F[ROT, BG] = -np.eye(3) * dt
    F[POS, VEL] = np.eye(3) * dt
    if not coast:
        F[VEL, ROT] = -x.R @ hat(a_imu) * dt
        F[VEL, BA] = -x.R * dt
        F[VEL, GRAV] = np.eye(3) * dt
    Fw = np.zeros((DIM, 12))  # noise order: gyro, acc, bias gyro, bias acc
    Fw[ROT, 0:3] = -np.eye(3)
    Fw[VEL, 3:6] = -x.R
    Fw[BG, 6:9] = np.eye(3)
    Fw[BA, 9:12] = np.eye(3)
    q = np.repeat([noise.gyr_cov, noise.acc_cov, noise.bias_gyr_cov, noise.bias_acc_cov], 3)
    FwdT = Fw * dt
    P_new = F @ P @ F.T + (FwdT * q) @ FwdT.T
    return NavState(R_new, p_new, v_new, x.bg, x.ba, x.g), P_new, omega, acc_world


def propagate(x: NavState, P: np.ndarray, t0_s: float, t1_s: float, last_gyro: np.ndarray,
              last_acc: np.ndarray, imu: ImuBatch, noise: ImuNoise,
              max_gap_s: float = 0.5) -> tuple[NavState, np.ndarray, PropagationTrace, int]:
    """Propagate the state from t0 to t1 over the IMU samples with t0 < stamp <= t1.

    `last_gyro/last_acc` is the last sample at or before t0. Each segment between two
    samples uses their mean (FAST-LIO2's midpoint rule); the tail after the last sample
    holds it. Returns the state at t1, its covariance, the trace, and the number of IMU
    gaps longer than `max_gap_s` met (each coasted on constant velocity).
    """
    m = (imu.stamp_s > t0_s) & (imu.stamp_s <= t1_s)
    stamps = np.concatenate([[t0_s], imu.stamp_s[m], [t1_s]])
    gyros = np.vstack([last_gyro[None], imu.gyro_radps[m]])
    accs = np.vstack([last_acc[None], imu.accel_mps2[m]])
    n_seg = stamps.shape[0] - 1
    t_list, R_list, p_list, v_list, w_list, a_list = [], [], [], [], [], []
    n_gaps = 0
    for j in range(n_seg):
        dt = float(stamps[j + 1] - stamps[j])
        if j + 1 < gyros.shape[0]:
            gyro, acc = 0.5 * (gyros[j] + gyros[j + 1]), 0.5 * (accs[j] + accs[j + 1])
        else:
            gyro, acc = gyros[j], accs[j]
        coast = dt > max_gap_s
        n_gaps += int(coast)
        t_list.append(stamps[j])
        R_list.append(x.R)
        p_list.append(x.p)
        v_list.append(x.v)
        if dt <= 0.0:
            w_list.append(gyro - x.bg)
            a_list.append(np.zeros(3))
            continue
        x, P, omega, acc_world = _step(x, P, gyro, acc, dt, noise, coast)
        w_list.append(omega)
        a_list.append(acc_world)
    trace = PropagationTrace(np.array(t_list), np.array(R_list), np.array(p_list), np.array(v_list),
                             np.array(w_list), np.array(a_list))
    return x, P, trace, n_gaps


def deskew_to_end(points_imu: np.ndarray, times_s: np.ndarray, trace: PropagationTrace,
                  R_end: np.ndarray, p_end: np.ndarray) -> np.ndarray:
    """Express each point, measured in the imu frame at its own time, in the imu frame at
    the end pose (R_end, p_end): backward propagation through the trace.

    Points earlier than the trace are moved with its first segment's motion (extrapolated).
    """
    idx = np.clip(np.searchsorted(trace.t_s, times_s, side="right") - 1, 0, trace.t_s.shape[0] - 1)
    dt = (times_s - trace.t_s[idx])[:, None]
    R_pt = trace.R[idx] @ exp_so3_batch(trace.omega_imu[idx] * dt)
    p_pt = trace.p[idx] + trace.v[idx] * dt + 0.5 * trace.acc_world[idx] * dt * dt
    world = np.einsum("nij,nj->ni", R_pt, points_imu) + p_pt
    return (world - p_end) @ R_end


def deskew_constant_velocity(points: np.ndarray, times_s: np.ndarray, t_end_s: float,
                             omega_body: np.ndarray, v_body: np.ndarray) -> np.ndarray:
    """De-skew to the end time under a constant body twist (LiDAR-only mode).

    The body pose at t relative to the end pose is Exp(-(t_end - t)·[ω, v]) (first order in
    the translation, which is what a 0.1 s sweep needs).
    """
    back = (t_end_s - times_s)[:, None]
    R_rel = exp_so3_batch(-omega_body[None] * back)
    return np.einsum("nij,nj->ni", R_rel, points) - v_body[None] * back


def gravity_aligned_rotation(acc_mean: np.ndarray) -> np.ndarray:
    """R_world_frame: the smallest rotation taking the mean specific force (in that frame) to +z.

    It levels the frame without turning it about the vertical more than the tilt requires.
    """
    z_imu = acc_mean / np.linalg.norm(acc_mean)  # world +z seen in the frame
    axis = np.cross(z_imu, [0.0, 0.0, 1.0])
    s, c = np.linalg.norm(axis), float(np.dot(z_imu, [0.0, 0.0, 1.0]))
    if s < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return exp_so3(axis / s * np.arctan2(s, c))
