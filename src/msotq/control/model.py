"""The omnidirectional kinematic model of the MPC (paper eq. 14), discretised by forward Euler.

Unlike the paper's eq. 15, the lateral velocity s stays in the position update, since a quadruped
side-steps: x' = x + dt (v cos θ − s sin θ), y' = y + dt (v sin θ + s cos θ), θ' = θ + dt ω.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Angle in (−π, π]."""
    return np.arctan2(np.sin(a), np.cos(a))


def rollout(x0_xyyaw: np.ndarray, u_vsw: np.ndarray, dt_s: float) -> np.ndarray:
    """States after each of the N inputs: (N, 3) from x0 (3,) and u (N, 3)."""
    return rollout_batch(x0_xyyaw, u_vsw[None], dt_s)[0]


def rollout_batch(x0_xyyaw: np.ndarray, u_batch: np.ndarray, dt_s: float) -> np.ndarray:
    """Rollout of S input sequences at once: u (S, N, 3) → states (S, N, 3)."""
    S, N, _ = u_batch.shape
    out = np.empty((S, N, 3))
    x = np.full(S, x0_xyyaw[0])
    y = np.full(S, x0_xyyaw[1])
    th = np.full(S, x0_xyyaw[2])
    for k in range(N):
        v, s, w = u_batch[:, k, 0], u_batch[:, k, 1], u_batch[:, k, 2]
        c, sn = np.cos(th), np.sin(th)
        x = x + dt_s * (v * c - s * sn)
        y = y + dt_s * (v * sn + s * c)
        th = th + dt_s * w
        out[:, k, 0], out[:, k, 1], out[:, k, 2] = x, y, th
    return out


def body_velocities(poses_xyyaw: np.ndarray, dt_s: float) -> np.ndarray:
    """Inputs (v, s, ω) that carry each pose to the next under the model: (N−1, 3)."""
    d = np.diff(poses_xyyaw, axis=0)
    th = poses_xyyaw[:-1, 2]
    c, s = np.cos(th), np.sin(th)
    v = (c * d[:, 0] + s * d[:, 1]) / dt_s
    lat = (-s * d[:, 0] + c * d[:, 1]) / dt_s
    w = wrap_angle(d[:, 2]) / dt_s
    return np.stack([v, lat, w], axis=1)
