"""Leg-inertial dead reckoning and the recordings' pure-pursuit path follower, without physics.

Known inputs stand in for the estimator and the route here (unit tests of one stage each)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msotq.config.sim import A1MotionConfig
from msotq.locomotion.estimator import BodyState
from msotq.locomotion.odometry import LegInertialOdometry
from msotq.sim.a1_motion import PathFollower, cross_track_m, follow_route
from msotq.sim.target_motion import TimedPath


def _state(yaw_rad: float, v_level: tuple[float, float]) -> BodyState:
    eye = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    return BodyState(0.0, 0.0, yaw_rad, (0.0, 0.0, 0.0), (v_level[0], v_level[1], 0.0), 0.28, eye, (), ())


def test_dead_reckoning_integrates_a_circle_from_the_start_pose() -> None:
    # The attitude filter's yaw starts at 0.3 rad (arbitrary) and wraps past ±π; the start
    # pose says the robot faces +y. Forward 0.5 m/s at 0.5 rad/s: a circle of radius 1 m.
    odo = LegInertialOdometry((2.0, -1.0, math.pi / 2))
    dt, w, v = 0.002, 0.5, 0.5
    t_end = 2 * math.pi / w * 0.75  # three quarters of a turn
    n = int(round(t_end / dt))
    for k in range(n + 1):
        filt_yaw = (0.3 + w * k * dt + math.pi) % (2 * math.pi) - math.pi
        odo.update(dt, _state(filt_yaw, (v, 0.0)))
    # Heading after 3/4 turn: pi/2 + 3pi/2 (unwrapped); centre of the circle at (1, -1).
    x, y, yaw = odo.pose
    assert yaw == pytest.approx(math.pi / 2 + w * n * dt, abs=1e-9)
    assert math.hypot(x - 1.0, y + 1.0) == pytest.approx(1.0, abs=2e-3)
    # 3/4 of the way round counter-clockwise from (2, -1): at the bottom, (1, -2).
    assert x == pytest.approx(1.0, abs=5e-3) and y == pytest.approx(-2.0, abs=5e-3)
    assert odo.distance_m == pytest.approx(v * (n + 1) * dt, rel=1e-6)


def _straight_route(length_m: float = 20.0, target_speed_mps: float = 0.5):
    t = np.arange(0.0, 60.0, 0.01)
    s = np.minimum(3.0 + target_speed_mps * t, length_m) - 3.0
    xy = np.column_stack([3.0 + s, np.zeros_like(s)])
    path = TimedPath(t, xy, np.zeros_like(t), np.full_like(t, target_speed_mps), s)
    return follow_route((0.0, 0.0, 0.0), path)


def test_follower_steers_back_to_the_route_and_keeps_behind_the_target() -> None:
    cfg = A1MotionConfig()
    route = _straight_route()
    # 0.3 m left of the route, heading along it: turn right (ω < 0), forward within limits.
    # (The follower searches for its place 2 m ahead of the last one: poses within reach.)
    f = PathFollower(cfg, route)
    c = f.command(10.0, (1.5, 0.3, 0.0))
    assert c.omega_radps < 0 and 0 < c.v_mps <= cfg.speed_mps
    assert abs(c.v_mps * c.omega_radps) <= cfg.max_lateral_accel_mps2 + 1e-9
    # Right of it: turn left.
    assert PathFollower(cfg, route).command(10.0, (1.5, -0.3, 0.0)).omega_radps > 0
    # At the follow distance behind the target (t = 0: target 3 m ahead): wait.
    c0 = PathFollower(cfg, route).command(0.0, (0.0, 0.0, 0.0))
    assert (c0.v_mps, c0.omega_radps) == (0.0, 0.0)
    # Facing backwards: stop and turn on the spot, at most the configured turn rate.
    cb = PathFollower(cfg, route).command(10.0, (1.5, 0.0, 3.0))
    assert cb.v_mps == 0.0 and 0 < abs(cb.omega_radps) <= cfg.max_yaw_rate_radps


def test_cross_track_is_the_distance_to_the_route() -> None:
    route = _straight_route()
    d = cross_track_m(route, np.array([[5.0, 0.2], [7.5, -0.4], [1.0, 0.0]]))
    np.testing.assert_allclose(d, [0.2, 0.4, 0.0], atol=1e-9)
