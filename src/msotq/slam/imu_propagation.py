"""IMU state on the manifold, forward propagation with covariance, and backward de-skew.

The state follows FAST-LIO2 without the extrinsic: R = R_world_imu, p, v, gyro and accel biases,
and gravity g re-projected onto |g| at every boxplus (a cheap stand-in for the S² chart). Error
state, 18 (R_true = R exp(dθ)): [dθ 0:3, dp 3:6, dv 6:9, dbg 9:12, dba 12:15, dg 15:18].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msotq.geometry.se3 import exp_so3, hat
from msotq.geometry.se3 import log_so3 as log_so3_exact  # exact near pi, slower elsewhere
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
    """Piecewise-constant motion for de-skewing: segment j starts at `t_s[j]` with pose (R[j], p[j]),
    v[j], and holds omega_imu[j] (imu frame) and acc_world[j] (world, gravity included)."""

    t_s: np.ndarray  # (M,)
    R: np.ndarray  # (M, 3, 3)
    p: np.ndarray  # (M, 3)
    v: np.ndarray  # (M, 3)
    omega_imu: np.ndarray  # (M, 3)
    acc_world: np.ndarray  # (M, 3)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector of R (SciPy's is exact too but costs ~10x more per call, which shows
    at several calls per iteration). Near π it falls back to the eigenvector of R."""
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    w = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if c > 0.999999:
        return w * (1.0 + (1.0 - c) / 3.0)  # theta/sin(theta) to second order
    if c < -0.99:
        return log_so3_exact(R)
    theta = np.arccos(min(1.0, max(-1.0, c)))
    return w * (theta / np.sin(theta))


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


def propagate(x: NavState, P: np.ndarray, t0_s: float, t1_s: float, last_gyro: np.ndarray,
              last_acc: np.ndarray, imu: ImuBatch, noise: ImuNoise,
              max_gap_s: float = 0.5, cov_step_s: float = 0.02) -> tuple[NavState, np.ndarray, PropagationTrace, int]:
    """Propagate from t0 (last sample `last_gyro/last_acc`) to t1 over samples in (t0, t1] by the midpoint
    rule: (state, covariance, trace, IMU gaps over `max_gap_s`, each coasted at constant velocity)."""
    m = (imu.stamp_s > t0_s) & (imu.stamp_s <= t1_s)
    stamps = np.concatenate([[t0_s], imu.stamp_s[m], [t1_s]])
    gyros = np.vstack([last_gyro[None], imu.gyro_radps[m]])
    accs = np.vstack([last_acc[None], imu.accel_mps2[m]])
    dts = np.diff(stamps)
    n_seg = dts.shape[0]
    gyro_seg = np.vstack([0.5 * (gyros[:-1] + gyros[1:]), gyros[-1:]])
    acc_seg = np.vstack([0.5 * (accs[:-1] + accs[1:]), accs[-1:]])
    coast = dts > max_gap_s
    omega = gyro_seg - x.bg
    a_imu = acc_seg - x.ba
    # Nominal state, segment by segment (batched but for the rotation chain).
    dR = exp_so3_batch(omega * dts[:, None])
    Rs = np.empty((n_seg + 1, 3, 3))
    Rs[0] = x.R
    for j in range(n_seg):
        Rs[j + 1] = Rs[j] @ dR[j]
    acc_world = np.einsum("nij,nj->ni", Rs[:-1], a_imu) + x.g
    acc_world[coast] = 0.0
    vs = x.v + np.vstack([np.zeros(3), np.cumsum(acc_world * dts[:, None], axis=0)])
    ps = x.p + np.vstack([np.zeros(3), np.cumsum(vs[:-1] * dts[:, None] + 0.5 * acc_world * (dts**2)[:, None],
                                                 axis=0)])
    # Covariance in steps of about `cov_step_s` (several IMU segments, little Python per scan): F from
    # the step's mean rate, acceleration and exact rotation; noise sums FAST-LIO2's q dt² per segment.
    q = np.array([noise.gyr_cov, noise.acc_cov, noise.bias_gyr_cov, noise.bias_acc_cov])
    rel = stamps[:-1] - t0_s
    step_id = np.floor(rel / cov_step_s).astype(np.int64) if cov_step_s > 0 else np.arange(n_seg)
    step_id[coast] = -1 - np.arange(int(coast.sum()))  # a gap is a step of its own
    starts = np.flatnonzero(np.r_[True, step_id[1:] != step_id[:-1]])
    ends = np.r_[starts[1:], n_seg]
    diag = np.arange(DIM)
    eye3 = np.eye(3)
    for a, b in zip(starts, ends):
        dt = float(dts[a:b].sum())
        if dt <= 0.0:
            continue
        w = dts[a:b, None] / dt
        F = np.eye(DIM)
        F[ROT, ROT] = (Rs[a].T @ Rs[b]).T
        F[ROT, BG] = -eye3 * dt
        F[POS, VEL] = eye3 * dt
        if not coast[a]:
            a_mean = (a_imu[a:b] * w).sum(axis=0)
            R_mid = Rs[(a + b) // 2]
            F[VEL, ROT] = -R_mid @ hat(a_mean) * dt
            F[VEL, BA] = -R_mid * dt
            F[VEL, GRAV] = eye3 * dt
        P = F @ P @ F.T
        sum_dt2 = float((dts[a:b] ** 2).sum())
        P[diag[ROT], diag[ROT]] += q[0] * sum_dt2
        P[diag[VEL], diag[VEL]] += q[1] * sum_dt2
        P[diag[BG], diag[BG]] += q[2] * sum_dt2
        P[diag[BA], diag[BA]] += q[3] * sum_dt2
    x_new = NavState(Rs[-1], ps[-1], vs[-1], x.bg, x.ba, x.g)
    trace = PropagationTrace(stamps[:-1].copy(), Rs[:-1], ps[:-1], vs[:-1], omega, acc_world)
    return x_new, P, trace, int(coast.sum())


def deskew_to_end(points_imu: np.ndarray, times_s: np.ndarray, trace: PropagationTrace,
                  R_end: np.ndarray, p_end: np.ndarray) -> np.ndarray:
    """Each point, measured in the imu frame at its own time, in the imu frame at the end pose, by backward
    propagation through the trace (points before it use its first segment)."""
    idx = np.clip(np.searchsorted(trace.t_s, times_s, side="right") - 1, 0, trace.t_s.shape[0] - 1)
    dt = (times_s - trace.t_s[idx])[:, None]
    R_pt = trace.R[idx] @ exp_so3_batch(trace.omega_imu[idx] * dt)
    p_pt = trace.p[idx] + trace.v[idx] * dt + 0.5 * trace.acc_world[idx] * dt * dt
    world = np.einsum("nij,nj->ni", R_pt, points_imu) + p_pt
    return (world - p_end) @ R_end


def deskew_constant_velocity(points: np.ndarray, times_s: np.ndarray, t_end_s: float,
                             omega_body: np.ndarray, v_body: np.ndarray) -> np.ndarray:
    """De-skew to the end time under a constant body twist (LiDAR-only mode): the pose at t relative to
    the end is Exp(-(t_end - t)·[ω, v]), first order in translation, enough for a 0.1 s sweep."""
    back = (t_end_s - times_s)[:, None]
    R_rel = exp_so3_batch(-omega_body[None] * back)
    return np.einsum("nij,nj->ni", R_rel, points) - v_body[None] * back


def gravity_aligned_rotation(acc_mean: np.ndarray) -> np.ndarray:
    """R_world_frame: the smallest rotation taking the mean specific force (in that frame) to +z, so it
    levels the frame without turning it about the vertical more than the tilt requires."""
    z_imu = acc_mean / np.linalg.norm(acc_mean)  # world +z seen in the frame
    axis = np.cross(z_imu, [0.0, 0.0, 1.0])
    s, c = np.linalg.norm(axis), float(np.dot(z_imu, [0.0, 0.0, 1.0]))
    if s < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return exp_so3(axis / s * np.arctan2(s, c))


class ImuBuffer:
    """IMU samples collected between two sensor frames, for the drivers that feed odometry
    from one event stream. Samples going back in time are skipped and counted in `stats`."""

    def __init__(self, stats: dict) -> None:
        self._samples: list = []
        self._last_s = -np.inf
        self.stats = stats
        stats.setdefault("imu_backwards_skipped", 0)

    def add(self, sample) -> None:
        if sample.stamp_s < self._last_s:
            self.stats["imu_backwards_skipped"] += 1
            return
        self._last_s = sample.stamp_s
        self._samples.append(sample)

    def take(self):
        """The samples since the last take, as an ImuBatch; the newest is kept, since the
        next interval starts from it."""
        batch = ImuBatch.from_samples(self._samples)
        self._samples = self._samples[-1:]
        return batch
