"""Leg-inertial dead reckoning: the A1's planar pose from a known start, integrating the attitude
filter's yaw and the estimator's level-frame velocity; it drifts, as a real A1's would.
"""

from __future__ import annotations

import math

from msotq.locomotion.estimator import BodyState


def wrap_angle(a_rad: float) -> float:
    return (a_rad + math.pi) % (2.0 * math.pi) - math.pi


class LegInertialOdometry:
    """Planar pose (x, y, yaw) in the world from `BodyState`s, starting at `start_xyyaw`.
    The attitude filter's yaw starts at 0 wherever the robot points, so the start yaw is added."""

    def __init__(self, start_xyyaw: tuple[float, float, float]) -> None:
        self.x_m, self.y_m, self.yaw_rad = (float(v) for v in start_xyyaw)
        self._yaw0_rad = self.yaw_rad
        self._filter_yaw_ref: float | None = None
        self._filter_yaw_prev = 0.0
        self._turns = 0.0  # unwrapped filter yaw accumulated since the first state
        self.distance_m = 0.0

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.x_m, self.y_m, self.yaw_rad

    def update(self, dt_s: float, state: BodyState) -> tuple[float, float, float]:
        """Advance by `dt_s` with the newest body state; returns (x, y, yaw)."""
        if self._filter_yaw_ref is None:
            self._filter_yaw_ref = self._filter_yaw_prev = state.yaw_rad
        self._turns += wrap_angle(state.yaw_rad - self._filter_yaw_prev)
        self._filter_yaw_prev = state.yaw_rad
        yaw_prev = self.yaw_rad
        self.yaw_rad = self._yaw0_rad + self._turns
        # Midpoint heading: the level-frame velocity turned during the step.
        yaw_mid = 0.5 * (yaw_prev + self.yaw_rad)
        vx, vy, _ = state.v_level_mps
        c, s = math.cos(yaw_mid), math.sin(yaw_mid)
        dx, dy = (c * vx - s * vy) * dt_s, (s * vx + c * vy) * dt_s
        self.x_m += dx
        self.y_m += dy
        self.distance_m += math.hypot(dx, dy)
        return self.x_m, self.y_m, self.yaw_rad
