"""GIVE_WAY: the target is nearer than the give-way distance (it drives at the robot). Walk
sideways out of its path, still facing it, where the map has room, until it is beyond the
release distance; else hold still."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from msotq.planning.modes.base import Cycle, PlannerMode, PlanResult
from msotq.planning.modes.context import ModeContext, line_blocked, line_min_clearance
from msotq.planning.occupancy import BLOCKED
from msotq.planning.scoring import body_discs_ok
from msotq.types import ReferenceTrajectory


@dataclass
class GiveWayState:
    side: float = 1.0  # steps go to this side of the target's path (+1: its left)
    goal_xy: np.ndarray | None = None  # where GIVE_WAY is walking to (world xy)
    goal_t: float = -np.inf  # when that point was chosen (s)
    blocked_yaw: list[float] = field(default_factory=list)  # directions of points not reached in time


def give_way(ctx: ModeContext, state: GiveWayState, cyc: Cycle, target_xy: np.ndarray,
             target_velocity_xy: np.ndarray | None = None) -> PlanResult:
    """Walk `give_way_step_m` square to the target's tracked velocity (to the line between the
    two when it stands), on the side the robot is on, still facing it; a new point once there."""
    t, x = cyc.t, cyc.x
    sc, grid = ctx.cfg.scoring, ctx.occupancy.grid
    away = x[:2] - target_xy
    gap = float(np.linalg.norm(away))
    away_yaw = float(np.arctan2(away[1], away[0])) if gap > 1e-6 else x[2] + np.pi
    bearing = away_yaw + np.pi  # toward the target
    v = np.zeros(2) if target_velocity_xy is None else np.asarray(target_velocity_xy, dtype=np.float64)[:2]
    moving = bool(np.all(np.isfinite(v)) and np.linalg.norm(v) > 0.15)
    path_yaw = float(np.arctan2(v[1], v[0])) if moving else away_yaw  # where the target is heading
    dt, n = ctx.samples()
    step_m = sc.give_way_step_m
    # A turning trot sweeps its feet past the footprint: end points with SEARCH's turning
    # margin first, the footprint alone only when no way has it.
    need_m = sc.robot_radius_m + ctx.cfg.escape.turn_clearance_margin_m
    _, clr_start = grid.lookup(x[:2][None])
    along_m = min(sc.robot_radius_m, float(clr_start[0])) - 1e-6

    dyaw = float(np.arctan2(np.sin(bearing - x[2]), np.cos(bearing - x[2])))
    yaw_k = x[2] + np.clip(sc.face_target_yaw_rate_radps * dt * np.arange(n), 0.0, abs(dyaw)) * np.sign(dyaw)

    def clear_to(end: np.ndarray, end_clearance_m: float = sc.robot_radius_m) -> tuple[float, bool]:
        """The end point's clearance, and whether the map has room for the walk there."""
        cls, clr = grid.lookup(end[None])
        ok = (cls[0] != BLOCKED and float(clr[0]) >= end_clearance_m
              and not line_blocked(grid, x[:2], end) and line_min_clearance(grid, x[:2], end) >= along_m)
        d = end - x[:2]
        dist = float(np.linalg.norm(d))
        if ok and dist > 1e-9:
            # The body's discs too, as the step turns it toward the target: a step
            # backwards leads with the rear, 0.35 m behind the centre.
            s_m = np.linspace(0.0, dist, int(np.ceil(dist / 0.05)) + 1)
            turned = np.clip(sc.face_target_yaw_rate_radps * s_m / sc.give_way_speed_mps, 0.0, abs(dyaw))
            poses = np.column_stack([x[0] + s_m * d[0] / dist, x[1] + s_m * d[1] / dist,
                                     x[2] + turned * np.sign(dyaw)])
            ok = bool(body_discs_ok(grid, poses[None, None], x, sc)[0][0, 0])
        return float(clr[0]), ok

    def way(yaw: float, end_clearance_m: float = sc.robot_radius_m,
            step_m: float = step_m) -> tuple[np.ndarray, float, bool]:
        end = x[:2] + step_m * np.array([np.cos(yaw), np.sin(yaw)])
        # A step must open the gap: square to a velocity off the line between the two, it
        # can lead into the target.
        if float(np.linalg.norm(end - target_xy)) < gap + 0.3:
            return end, float(grid.lookup(end[None])[1][0]), False
        clr, ok = clear_to(end, end_clearance_m)
        return end, clr, ok

    fresh = cyc.prev != PlannerMode.GIVE_WAY
    if fresh:
        state.blocked_yaw = []
        # The side of the target's path the robot is on; on the path itself, the roomier side.
        h = np.array([np.cos(path_yaw), np.sin(path_yaw)])
        lateral = float(h[0] * away[1] - h[1] * away[0])
        if abs(lateral) > 0.1:
            state.side = float(np.sign(lateral))
        else:
            left, right = way(path_yaw + np.pi / 2)[1], way(path_yaw - np.pi / 2)[1]
            state.side = 1.0 if left >= right else -1.0
    goal = state.goal_xy
    # A new point once there, when it has taken longer than it should, or when the map no
    # longer has room for the rest of the way (a person stepped into it since).
    there = goal is not None and np.linalg.norm(goal - x[:2]) < 0.15
    overdue = t - state.goal_t > step_m / sc.give_way_speed_mps + 2.0
    closed = goal is not None and not fresh and not there and not clear_to(goal)[1]
    if fresh or goal is None or overdue or closed or there:
        if (overdue or closed) and goal is not None and not fresh and not there:
            # Not reached in time (something the map does not hold, beside the target whose
            # points stay out of the map), or closed: another direction, then.
            d = goal - x[:2]
            state.blocked_yaw.append(float(np.arctan2(d[1], d[0])))
        state.goal_t = t
        side, goal = state.side, None
        aside = path_yaw + side * np.pi / 2
        ways = [yaw for yaw in (aside, aside + side * np.pi / 6, aside - side * np.pi / 6, away_yaw,
                                path_yaw - side * np.pi / 2)
                if not any(abs(np.arctan2(np.sin(yaw - b), np.cos(yaw - b))) < np.pi / 4
                           for b in state.blocked_yaw)]
        # A half step last, before holding still: in a pocket a full step reaches the far side.
        for step_now_m, end_clearance_m in ((step_m, need_m), (step_m, sc.robot_radius_m),
                                            (0.5 * step_m, need_m), (0.5 * step_m, sc.robot_radius_m)):
            for yaw in ways:
                end, _, ok = way(yaw, end_clearance_m, step_now_m)
                if ok:
                    goal = end
                    break
            if goal is not None:
                break
        state.goal_xy = goal
    if goal is None:
        poses = np.repeat(np.nan_to_num(x)[None], n, axis=0)
        return PlanResult(PlannerMode.GIVE_WAY, ReferenceTrajectory(t + dt * np.arange(n), poses),
                          f"target {gap:.2f} m away, inside the give-way distance, no room to step aside: holding still")
    d = goal - x[:2]
    dist = float(np.linalg.norm(d))
    u = d / dist if dist > 1e-9 else np.zeros(2)
    s_m = np.minimum(sc.give_way_speed_mps * dt * np.arange(n), dist)
    poses = np.column_stack([x[0] + s_m * u[0], x[1] + s_m * u[1], np.full(n, x[2])])
    poses[:, 2] = yaw_k
    return PlanResult(PlannerMode.GIVE_WAY, ReferenceTrajectory(t + dt * np.arange(n), poses),
                      f"target {gap:.2f} m away, inside the give-way distance: stepping out of its way")
