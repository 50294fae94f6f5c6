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
        T = np.eye(4)
        T[:2, :2] = [[np.cos(x[2]), -np.sin(x[2])], [np.sin(x[2]), np.cos(x[2])]]
        T[:2, 3] = x[:2]
        res = planner.plan(PoseEstimate(t, T), TargetState(t, TrackStatus.VISIBLE, tgt, np.zeros(3), np.eye(6), t, tgt),
                           VelocityCommand(*u))
        cmd = mpc.solve(res.reference, x, u, t)
        u = np.array([cmd.v_mps, cmd.s_mps, cmd.omega_radps])
        x = rollout(x, (u + rng.normal(0, [0.02, 0.01, 0.02]))[None], 0.1)[0]
        b = world.boxes_m
        dx = np.maximum(0, np.maximum(b[:, 0] - x[0], x[0] - b[:, 3]))
        dy = np.maximum(0, np.maximum(b[:, 1] - x[1], x[1] - b[:, 4]))
        min_clear = min(min_clear, float(np.min(np.hypot(dx, dy))))
        dists.append(np.linalg.norm(tgt[:2] - x[:2]))
    # No contact: the A1's trunk is about 0.2 m wide, so 0.1 m from the centre is a touch.
    assert min_clear > 0.15
    # It catches up and holds the following distance (1.5 m) within a metre at the end.
    assert np.mean(dists[-50:]) < 2.5, (x, dists[-1])
    assert planner.mode in (PlannerMode.TRACK, PlannerMode.STOP)
