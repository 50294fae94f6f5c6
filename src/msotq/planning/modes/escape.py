"""ESCAPE: tracking, but every peacock trajectory is invalid (a dead end, a wall across the fan,
the robot too close to an obstacle). Back off, follow the A* path slowly, or turn in place to
scan; never a silent stall: the reason says which."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msotq.planning.modes.base import Cycle, PlannerMode, PlanResult
from msotq.planning.modes.context import ModeContext, line_blocked
from msotq.planning.recovery import path_reference_poses
from msotq.planning.scoring import Scores
from msotq.types import ReferenceTrajectory


@dataclass
class EscapeState:
    scanning: bool = False  # ESCAPE is turning in place with no path
    scanned: bool = False  # ... and did so in the cycle before this one
    direction: float = 1.0  # the scan's turn direction (+1: counter-clockwise)

    def begin_cycle(self) -> None:
        """The scan keeps its direction only from one cycle to the next: after any other mode
        it starts again toward the target's side."""
        self.scanned, self.scanning = self.scanning, False


def escape(ctx: ModeContext, state: EscapeState, cyc: Cycle, target_xy: np.ndarray, scores: Scores) -> PlanResult:
    """Every peacock trajectory is invalid: an explicit way out, never a stall."""
    t, x = cyc.t, cyc.x
    ec, grid = ctx.cfg.escape, ctx.occupancy.grid
    scanning = state.scanned
    radius = ctx.cfg.scoring.robot_radius_m
    dt, n = ctx.samples()
    stamps = t + dt * np.arange(n)
    heading = np.array([np.cos(x[2]), np.sin(x[2])])
    _, clr_here = grid.lookup(x[:2])
    if float(clr_here) < radius:
        # Inside the footprint margin of an obstacle: every trajectory touches it, so
        # step straight back (v < 0 is within the A1's limits) if that gains clearance.
        back_m = ec.back_off_distance_m
        back_xy = x[:2] - back_m * heading
        _, clr_back = grid.lookup(back_xy)
        if float(clr_back) > float(clr_here) and not line_blocked(grid, x[:2], back_xy):
            s_m = np.minimum(ec.back_off_speed_mps * dt * np.arange(n), back_m)
            poses = np.column_stack([x[0] - s_m * heading[0], x[1] - s_m * heading[1], np.full(n, x[2])])
            return PlanResult(PlannerMode.ESCAPE, ReferenceTrajectory(stamps, poses),
                              "no valid trajectory: too close to an obstacle, backing off", scores)
    ctx.update_path(t, x, target_xy)
    cached = ctx.path.xy
    if cached is not None and len(cached) >= 2:
        k = int(np.argmin(np.linalg.norm(cached - x[:2], axis=1)))
        path = np.vstack([x[:2], cached[k + 1:]]) if k + 1 < len(cached) else np.vstack([x[:2], cached[-1:]])
        ahead = path_reference_poses(path, x[2], ec.path_speed_mps, dt, n)
        # The path's direction a little way along it (the first cell centres zig-zag).
        probe = ahead[min(n - 1, int(np.ceil(0.6 / (ec.path_speed_mps * dt))))]
        bearing = float(np.arctan2(probe[1] - x[1], probe[0] - x[0])) if np.linalg.norm(probe[:2] - x[:2]) > 1e-6 else x[2]
        if abs(np.arctan2(np.sin(bearing - x[2]), np.cos(bearing - x[2]))) > ec.turn_first_rad:
            # A turn in place beside an obstacle sweeps the feet into it: room to turn first.
            step = ctx.step_clear(t, x, "no valid trajectory: stepping away from the obstacle to turn to the path")
            if step is not None:
                return PlanResult(PlannerMode.ESCAPE, step[0], step[1], scores, path_xy=cached)
            return PlanResult(PlannerMode.ESCAPE, ctx.rotate_reference(t, x, bearing, None, ec.yaw_rate_radps),
                              "no valid trajectory: turning toward the A* path", scores, path_xy=cached)
        return PlanResult(PlannerMode.ESCAPE, ReferenceTrajectory(stamps, ahead),
                          "no valid trajectory: following the A* path slowly", scores, path_xy=cached)
    # No path known: turn in place to see more of the map, starting toward the target's
    # side and then on in the same direction (turning back and forth would stall).
    if not scanning:
        off = float(np.arctan2(target_xy[1] - x[1], target_xy[0] - x[0])) - x[2]
        state.direction = 1.0 if np.sin(off) >= 0 else -1.0
    state.scanning = True
    step = ctx.step_clear(t, x, "no valid trajectory and no path: stepping away from the obstacle to turn")
    if step is not None:
        return PlanResult(PlannerMode.ESCAPE, step[0], step[1], scores)
    return PlanResult(PlannerMode.ESCAPE, ctx.rotate_reference(t, x, x[2] + state.direction * np.pi / 2, None,
                                                               ec.yaw_rate_radps),
                      "no valid trajectory and no path: turning in place to scan", scores)
