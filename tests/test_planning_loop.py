"""Kinematic closed loop: planner + MPC (our DE) + the MPC's own model as the robot.

No locomotion or SLAM here: the robot's (x, y, yaw) integrates the commands with velocity
noise, and the pose handed to the planner is that integrated state (a stand-in estimate,
said here on purpose to isolate planning and control). The true boxes score collisions.
"""

import numpy as np
import pytest

from msotq.config.planning import PlanningConfig
from msotq.control.model import rollout
from msotq.control.mpc import VelocityMpc
from msotq.planning.occupancy import OccupancyMap
from msotq.planning.planner import Planner, PlannerMode
from msotq.planning.synthetic import BoxWorld, map_world, wall
from msotq.types import PoseEstimate, TargetState, TrackStatus, VelocityCommand


WAYPOINTS = np.array([[0.0, 0.0], [1.0, 2.8], [3.5, 2.8], [5.0, 0.0], [5.0, -3.0]])


def waypoint_path(s_m: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(WAYPOINTS, axis=0), axis=1)
    s_along = np.concatenate([[0.0], np.cumsum(seg)])
    s_m = min(s_m, s_along[-1])
    return np.array([np.interp(s_m, s_along, WAYPOINTS[:, 0]), np.interp(s_m, s_along, WAYPOINTS[:, 1])])


def loop_step(planner: Planner, mpc: VelocityMpc, world: BoxWorld, x: np.ndarray, u: np.ndarray, t: float,
              tgt: np.ndarray, vel: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    """Plan, solve and move the robot one 0.1 s step; returns (x, u, least clearance to a box)."""
    T = np.eye(4)
    T[:2, :2] = [[np.cos(x[2]), -np.sin(x[2])], [np.sin(x[2]), np.cos(x[2])]]
    T[:2, 3] = x[:2]
    res = planner.plan(PoseEstimate(t, T), TargetState(t, TrackStatus.VISIBLE, tgt, vel, np.eye(6), t, tgt),
                       VelocityCommand(*u))
    cmd = mpc.solve(res.reference, x, u, t)
    u = np.array([cmd.v_mps, cmd.s_mps, cmd.omega_radps])
    x = rollout(x, (u + rng.normal(0, [0.02, 0.01, 0.02]))[None], 0.1)[0]
    b = world.boxes_m
    dx = np.maximum(0, np.maximum(b[:, 0] - x[0], x[0] - b[:, 3]))
    dy = np.maximum(0, np.maximum(b[:, 1] - x[1], x[1] - b[:, 4]))
    return x, u, float(np.min(np.hypot(dx, dy)))


@pytest.mark.slow
def test_follows_a_target_around_a_wall_without_collision() -> None:
    cfg = PlanningConfig()
    a = 8.0
    world = BoxWorld(np.array([wall(-a, -a, a, -a), wall(-a, a, a, a), wall(-a, -a, -a, a), wall(a, -a, a, a),
                               wall(2.0, -2.0, 2.0, 2.0), wall(-3.0, 3.5, 0.0, 3.5)]))
    occ = OccupancyMap.from_config(cfg.occupancy)
    map_world(occ, world, np.array([[x, y, 0.35] for x in (-4.0, 0.0, 4.0) for y in (-4.0, 0.0, 4.0)]))
    planner = Planner.from_config(cfg, occ)
    mpc = VelocityMpc.from_config(cfg.mpc)
    rng = np.random.default_rng(0)
    x, u = np.array([-2.0, 0.0, 0.0]), np.zeros(3)
    dists, min_clear = [], np.inf
    for k in range(400):
        t = 0.1 * k
        # The target walks around the wall's end to behind it, then stops there.
        tgt = np.array([*waypoint_path(min(0.4 * t, 13.0)), 0.3])
        x, u, clear_now = loop_step(planner, mpc, world, x, u, t, tgt, np.zeros(3), rng)
        min_clear = min(min_clear, clear_now)
        dists.append(np.linalg.norm(tgt[:2] - x[:2]))
    # No contact: the A1's trunk is about 0.2 m wide, so 0.1 m from the centre is a touch.
    assert min_clear > 0.15
    # It catches up and holds the following distance (1.5 m) within a metre at the end.
    assert np.mean(dists[-50:]) < 2.5, (x, dists[-1])
    assert planner.mode in (PlannerMode.TRACK, PlannerMode.STOP)


def _chase(cfg: PlanningConfig, speed_mps: float, steps: int = 300) -> tuple[np.ndarray, float]:
    """A target driving a 5 m circle through an arena with blocks at `speed_mps` (its
    tracked velocity given to the planner); the map grows from LiDAR scans at the robot's
    integrated pose (5 Hz). Returns the distances and the least clearance to the boxes."""
    from msotq.planning.synthetic import arena, cast_rays, lidar_directions

    world = arena(20.0, blocks=10, seed=2)
    occ = OccupancyMap.from_config(cfg.occupancy)
    planner, mpc = Planner.from_config(cfg, occ), VelocityMpc.from_config(cfg.mpc)
    dirs = lidar_directions(azimuth_steps=360)
    rng = np.random.default_rng(0)
    x, u = np.array([-6.0, -6.0, np.pi / 4]), np.zeros(3)
    dists, clear = [], np.inf
    for k in range(steps):
        t = 0.1 * k
        ang = -3 * np.pi / 4 + 0.6 + min(speed_mps, 0.1 + 0.3 * t) * t / 5.0
        tgt = np.array([5.0 * np.cos(ang), 5.0 * np.sin(ang), 0.3])
        vel = speed_mps * np.array([-np.sin(ang), np.cos(ang), 0.0])
        if k % 2 == 0:
            o = np.array([x[0], x[1], 0.35])
            occ.update(cast_rays(world, o, dirs, 12.0), o)
        x, u, clear_now = loop_step(planner, mpc, world, x, u, t, tgt, vel, rng)
        clear = min(clear, clear_now)
        dists.append(np.linalg.norm(tgt[:2] - x[:2]))
    return np.asarray(dists), clear


@pytest.mark.slow
def test_keeps_up_with_a_fast_target() -> None:
    """#9's complaint: the A1 fell behind a fast Husky. Against a target at 0.7 m/s the
    planner must close in (mean distance over the last 20 s within 3 m; the start is 5 m
    away) and do clearly better than session 1's planner (rows to 0.8 m/s only, an unknown
    end point invalid, D toward the target's current position), without touching a box."""
    cfg = PlanningConfig()
    dists, clear = _chase(cfg, 0.7)
    old = cfg.model_copy(update={
        "peacock": cfg.peacock.model_copy(update={"speed_classes_mps": (0.3, 0.5, 0.8), "lateral_rows_mps": ()}),
        "scoring": cfg.scoring.model_copy(update={"unknown_end_weight": 0.0, "target_prediction_s": 0.0})})
    dists_old, _ = _chase(old, 0.7)
    assert clear > 0.15  # the trunk's half-width plus a margin
    assert np.mean(dists[100:]) < 3.0
    assert np.mean(dists[100:]) < 0.8 * np.mean(dists_old[100:])
