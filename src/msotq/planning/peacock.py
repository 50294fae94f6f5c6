"""The peacock library: precomputed local trajectories laid out as a matrix (TROT-Q).

Rows are speed, then lateral classes; columns end headings from −90° to +90°. Each is a quintic
minimum-jerk curve from the robot at its row speed to distance v·T in the column's heading; a lateral
row (v, s) is that curve at √(v² + s²) turned by atan2(s, v). A curve past the speed, yaw-rate or
acceleration limits is slowed in time until it fits; the library is cached per configuration.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from msotq.config.planning import MpcConfig, PeacockConfig


@dataclass(frozen=True)
class PeacockLibrary:
    t_s: np.ndarray  # (R, C, K) sample times from 0; wide turns are slowed to stay in the limits
    poses_body: np.ndarray  # (R, C, K, 3) x, y, yaw in the frame of the robot at t = 0
    inputs: np.ndarray  # (R, C, K, 3) v, s, omega along each trajectory
    speeds_mps: np.ndarray  # (R,) the row's path speed, √(v² + s²)
    headings_rad: np.ndarray  # (C,)
    valid: np.ndarray  # (R, C) within the velocity and acceleration limits
    lateral_mps: np.ndarray | None = None  # (R,) the row's body lateral speed s (0 for speed rows)
    arc_m: np.ndarray | None = None  # (R, C, K) path length from the start to each sample
    middle_row: int | None = None  # the speed row at the median speed (ties go there)

    @property
    def shape(self) -> tuple[int, int]:
        return self.valid.shape  # type: ignore[return-value]

    @property
    def middle(self) -> tuple[int, int]:
        """The straight-ahead trajectory at the middle speed: where ties go."""
        row = self.shape[0] // 2 if self.middle_row is None else self.middle_row
        return row, self.shape[1] // 2

    @classmethod
    def from_config(cls, cfg: PeacockConfig, limits: MpcConfig, max_accel_mps2: float = 1.0,
                    max_yaw_accel_radps2: float = 2.0, initial_yaw_rate_radps: float = 0.0) -> "PeacockLibrary":
        rows = tuple((float(v), 0.0) for v in sorted(cfg.speed_classes_mps)) + tuple(
            (float(v), float(s)) for v, s in cfg.lateral_rows_mps)
        return _build(rows, cfg.max_heading_deg, cfg.heading_step_deg, cfg.duration_s,
                      cfg.sample_dt_s, tuple(limits.v_bounds_mps), tuple(limits.s_bounds_mps),
                      tuple(limits.omega_bounds_radps),
                      max_accel_mps2, max_yaw_accel_radps2, initial_yaw_rate_radps)


def quintic_coefficients(p0: float, v0: float, a0: float, p1: float, v1: float, a1: float, T: float) -> np.ndarray:
    """Coefficients c0..c5 of the quintic with the given position, velocity and acceleration
    at t = 0 and t = T (the minimum-jerk boundary-value solution)."""
    A = np.array([
        [1, 0, 0, 0, 0, 0],
        [0, 1, 0, 0, 0, 0],
        [0, 0, 2, 0, 0, 0],
        [1, T, T**2, T**3, T**4, T**5],
        [0, 1, 2 * T, 3 * T**2, 4 * T**3, 5 * T**4],
        [0, 0, 2, 6 * T, 12 * T**2, 20 * T**3],
    ])
    return np.linalg.solve(A, np.array([p0, v0, a0, p1, v1, a1]))


def _poly(c: np.ndarray, t: np.ndarray, der: int) -> np.ndarray:
    return np.polynomial.polynomial.polyval(t, np.polynomial.polynomial.polyder(c, der) if der else c)


@lru_cache(maxsize=8)
def _build(rows: tuple[tuple[float, float], ...], max_heading_deg: float, step_deg: float, duration_s: float,
           dt_s: float, v_bounds: tuple[float, float], s_bounds: tuple[float, float], w_bounds: tuple[float, float],
           max_accel: float, max_yaw_accel: float, initial_yaw_rate: float = 0.0) -> PeacockLibrary:
    w_max = min(-w_bounds[0], w_bounds[1])
    n_half = int(round(max_heading_deg / step_deg))
    headings = np.deg2rad(np.arange(-n_half, n_half + 1) * step_deg)
    t = np.arange(0.0, duration_s + 1e-9, dt_s)
    R, C, K = len(rows), headings.size, t.size
    times = np.zeros((R, C, K))
    poses = np.zeros((R, C, K, 3))
    inputs = np.zeros((R, C, K, 3))
    arc = np.zeros((R, C, K))
    valid = np.ones((R, C), dtype=bool)
    speeds = np.array([np.hypot(v, s) for v, s in rows])
    for r, (v_body, s_body) in enumerate(rows):
        v = float(speeds[r])
        beta = float(np.arctan2(s_body, v_body))  # the path's direction in the body frame
        L = v * duration_s
        for c, psi in enumerate(headings):
            cx = quintic_coefficients(0, v, 0, L * np.cos(psi), v * np.cos(psi), 0, duration_s)
            # A start turning at ω0: the path's curvature ω0 / v, a sideways acceleration v·ω0.
            cy = quintic_coefficients(0, 0, v * initial_yaw_rate, L * np.sin(psi), v * np.sin(psi), 0, duration_s)
            x0, y0 = _poly(cx, t, 0), _poly(cy, t, 0)
            dx0, dy0 = _poly(cx, t, 1), _poly(cy, t, 1)
            ddx, ddy = _poly(cx, t, 2), _poly(cy, t, 2)
            speed = np.hypot(dx0, dy0)
            path_yaw = np.unwrap(np.arctan2(dy0, dx0))
            omega = (dx0 * ddy - dy0 * ddx) / np.maximum(speed, 1e-9) ** 2
            accel = np.hypot(ddx, ddy)
            yaw_accel = np.gradient(omega, t)
            # Lateral rows: the curve turned by beta; the body faces its heading less beta.
            cb, sb = np.cos(beta), np.sin(beta)
            x, y = cb * x0 - sb * y0, sb * x0 + cb * y0
            # Slow the whole curve down (same path, time stretched by f) until it is within
            # the limits: rates scale with 1/f, accelerations with 1/f².
            f = max(1.0, float(np.max(speed * cb)) / v_bounds[1], float(np.max(np.abs(omega))) / w_max,
                    float(np.max(np.abs(speed * sb))) / max(abs(s_bounds[1 if sb >= 0 else 0]), 1e-9),
                    np.sqrt(float(np.max(accel)) / max_accel), np.sqrt(float(np.max(np.abs(yaw_accel))) / max_yaw_accel))
            f *= 1.0 + 1e-6 if f > 1.0 else 1.0
            times[r, c] = t * f
            poses[r, c] = np.stack([x, y, path_yaw], axis=1)  # path_yaw + beta - beta: the body yaw
            inputs[r, c] = np.stack([speed * cb / f, speed * sb / f, omega / f], axis=1)
            arc[r, c, 1:] = np.cumsum(np.hypot(np.diff(x), np.diff(y)))
            valid[r, c] = bool(np.all(speed > 1e-6))
    lateral = np.array([s for _, s in rows])
    forward = np.nonzero(lateral == 0.0)[0]
    middle_row = int(forward[(len(forward) - 1) // 2]) if forward.size else R // 2
    for a in (times, poses, inputs, valid, arc, speeds, lateral):
        a.setflags(write=False)
    return PeacockLibrary(times, poses, inputs, speeds, headings, valid, lateral, arc, middle_row)


def to_world(poses_body: np.ndarray, pose_xyyaw: np.ndarray) -> np.ndarray:
    """Body-frame (…, 3) poses to the world, given the robot's (x, y, yaw)."""
    c, s = np.cos(pose_xyyaw[2]), np.sin(pose_xyyaw[2])
    x = pose_xyyaw[0] + c * poses_body[..., 0] - s * poses_body[..., 1]
    y = pose_xyyaw[1] + s * poses_body[..., 0] + c * poses_body[..., 1]
    return np.stack([x, y, poses_body[..., 2] + pose_xyyaw[2]], axis=-1)
