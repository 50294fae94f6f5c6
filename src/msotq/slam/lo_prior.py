"""LiDAR-only motion prior: the last twist extrapolated over an interval.

Keyframes are picked by motion, so their intervals vary while their steps do not: repeating the last step
(KISS-ICP's model, `lo_motion_prior: per_scan`) predicts them; the last velocity over the new interval
(`per_second`) suits a steady stream with dropped sweeps (docs/decisions/slam-lo-prior.md).
"""

from __future__ import annotations

import numpy as np

from msotq.geometry.se3 import exp_so3


def extrapolate(R: np.ndarray, p: np.ndarray, twist_per_s: np.ndarray, interval_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The pose after `interval_s` at the body twist [ω, v] (rad/s, m/s)."""
    return R @ exp_so3(twist_per_s[:3] * interval_s), p + R @ (twist_per_s[3:] * interval_s)
