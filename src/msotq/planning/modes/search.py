"""SEARCH: at the lost target's last known position (or with no path or goal), turn in place
to scan; after a full turn, move the goal on along the lost track's heading and scan again.

When those rounds are used up, walk from a corner to open ground nearby and go on turning
there ("watching") until the target is seen (or STOP, with `recovery.after_search: stop`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msotq.planning.modes.base import Cycle, PlannerMode, PlanResult, Step, ToRecover
from msotq.planning.modes.context import ModeContext, line_blocked
from msotq.planning.modes.recover import LostTrack
from msotq.planning.modes.stop import stop
from msotq.planning.occupancy import BLOCKED, TRAVERSABLE


@dataclass
class SearchState:
    turned_rad: float = 0.0  # how far this scan has turned
    direction: float = 1.0  # the scan's turn direction (+1: counter-clockwise)
    rounds: int = 0  # scans done since the target was lost
    stepping: bool = False  # stepping clear before it turns
    exhausted: bool = False  # the rounds are used up: watch (or stop) until the target is seen
    watch_xy: np.ndarray | None = None  # open ground to watch from
    watch_chosen: bool = False  # that point has been chosen (None: watch where the robot is)

    def reacquired(self) -> None:
        self.turned_rad = 0.0
        self.exhausted = False
        self.watch_chosen = False
        self.rounds = 0


def search(ctx: ModeContext, state: SearchState, lost: LostTrack, cyc: Cycle, goal: np.ndarray | None,
           why: str) -> Step:
    t, x, dt = cyc.t, cyc.x, cyc.dt
    rc = ctx.cfg.recovery
    if cyc.prev != PlannerMode.SEARCH:
        state.turned_rad = 0.0
        # Start turning toward where the target was heading: along the track's velocity when
        # it was lost (at the goal itself the bearing to it is noise), else toward the goal.
        v = lost.velocity_xy
        if float(np.linalg.norm(v)) >= rc.pursue_min_speed_mps:
            state.direction = 1.0 if np.sin(np.arctan2(v[1], v[0]) - x[2]) >= 0 else -1.0
        elif goal is not None:
            bearing = np.arctan2(goal[1] - x[1], goal[0] - x[0])
            state.direction = 1.0 if np.sin(bearing - x[2]) >= 0 else -1.0
    elif not state.stepping:  # only the time spent turning counts toward the scan
        state.turned_rad += rc.search_yaw_rate_radps * dt
    if state.turned_rad >= rc.search_turn_rad:
        if pursue(ctx, state, lost, goal):  # on along the target's last heading, then scan again
            return ToRecover(goal + lost.last_pursuit_step)
        state.exhausted = True
        if rc.after_search == "stop":
            return stop(t, x, "search finished without reacquiring the target")
        return watch(ctx, state, cyc)
    step = ctx.step_clear(t, x, "scanning needs room to turn: stepping away from the obstacle first")
    state.stepping = step is not None
    if step is not None:
        return PlanResult(PlannerMode.SEARCH, step[0], step[1])
    yaw_goal = x[2] + state.direction * rc.search_yaw_rate_radps * ctx.library.t_s[0, 0, -1]
    return PlanResult(PlannerMode.SEARCH, ctx.rotate_reference(t, x, yaw_goal, rc.search_yaw_rate_radps), why)


def watch(ctx: ModeContext, state: SearchState, cyc: Cycle) -> PlanResult:
    """The rounds are used up: turn in place on until the target is seen again, first walking
    from a corner or a passage to open ground nearby, where the camera sees far."""
    t, x = cyc.t, cyc.x
    rc = ctx.cfg.recovery
    if not state.watch_chosen:
        state.watch_chosen = True
        state.watch_xy = open_ground(ctx, x)
        ctx.path.xy = None
    if state.watch_xy is not None and np.linalg.norm(state.watch_xy - x[:2]) > rc.arrival_radius_m:
        ctx.update_path(t, x, state.watch_xy)
        if ctx.path.xy is not None:
            return PlanResult(PlannerMode.SEARCH, ctx.path_reference(t, x),
                              "search finished without the target: walking to open ground to watch from",
                              path_xy=ctx.path.xy)
    state.watch_xy = None  # there, or no way there: watch from here
    step = ctx.step_clear(t, x, "search finished, watching: stepping away from the obstacle to turn")
    if step is not None:
        return PlanResult(PlannerMode.SEARCH, step[0], step[1])
    yaw_goal = x[2] + state.direction * rc.search_yaw_rate_radps * ctx.library.t_s[0, 0, -1]
    return PlanResult(PlannerMode.SEARCH, ctx.rotate_reference(t, x, yaw_goal, rc.search_yaw_rate_radps),
                      "search finished without the target: watching, turning in place until it is seen")


def open_ground(ctx: ModeContext, x: np.ndarray) -> np.ndarray | None:
    """The free cell within watch_radius_m with the most clearance (counted up to
    watch_clearance_m; ties to the nearest), or None when none has more room by a map cell."""
    rc, grid = ctx.cfg.recovery, ctx.occupancy.grid
    if rc.watch_clearance_m is None:
        return None
    _, clr_here = grid.lookup(x[:2][None])
    here_m = min(float(clr_here[0]), rc.watch_clearance_m)
    r = int(np.ceil(rc.watch_radius_m / grid.resolution_m))
    ci, cj, _ = grid.cell_of(x[:2])
    i0, j0 = max(0, int(ci) - r), max(0, int(cj) - r)
    cls = grid.classes[i0: int(ci) + r + 1, j0: int(cj) + r + 1]
    clr = np.minimum(grid.clearance_m[i0: int(ci) + r + 1, j0: int(cj) + r + 1], rc.watch_clearance_m)
    ii, jj = np.meshgrid(np.arange(cls.shape[0]) + i0, np.arange(cls.shape[1]) + j0, indexing="ij")
    centres = grid.cell_centre(ii.ravel(), jj.ravel())
    d = np.linalg.norm(centres - x[:2], axis=1)
    ok = (cls.ravel() == TRAVERSABLE) & (d <= rc.watch_radius_m) & (clr.ravel() >= here_m + grid.resolution_m)
    if not np.any(ok):
        return None
    k = np.flatnonzero(ok)[np.lexsort((d[ok], -clr.ravel()[ok]))[0]]
    return centres[k]


def pursue(ctx: ModeContext, state: SearchState, lost: LostTrack, goal: np.ndarray | None) -> bool:
    """After a full scan without the target: move the goal on by pursue_step_m along the
    track's velocity when it was lost, at most max_search_rounds times."""
    rc = ctx.cfg.recovery
    speed = float(np.linalg.norm(lost.velocity_xy))
    if goal is None or state.rounds + 1 >= rc.max_search_rounds or speed < rc.pursue_min_speed_mps:
        return False
    step = pursuit_step(ctx, goal, lost.velocity_xy / speed)
    if step is None:
        return False
    state.rounds += 1
    lost.last_pursuit_step = step
    # A step turned aside by a wall: the target went along it, and so do later rounds.
    lost.velocity_xy = speed * step / rc.pursue_step_m
    lost.pursuit_offset_xy = lost.pursuit_offset_xy + lost.last_pursuit_step
    state.turned_rad = 0.0
    ctx.path.xy = None  # a new goal: plan a new path
    return True


def pursuit_step(ctx: ModeContext, goal: np.ndarray, heading_xy: np.ndarray) -> np.ndarray | None:
    """pursue_step_m along the lost heading, or turned off it by up to 90° where a mapped wall
    stands in the way, to an end with room to scan, roomier side first; None when all are blocked."""
    rc, grid = ctx.cfg.recovery, ctx.occupancy.grid
    need_m = ctx.cfg.scoring.robot_radius_m + ctx.cfg.escape.turn_clearance_margin_m  # room to scan there
    best: tuple[float, np.ndarray] | None = None
    for turn_deg in (0.0, 30.0, 60.0, 90.0):
        for side in ((1.0,) if turn_deg == 0.0 else (1.0, -1.0)):
            a = side * np.deg2rad(turn_deg)
            c, s = np.cos(a), np.sin(a)
            step = rc.pursue_step_m * np.array([c * heading_xy[0] - s * heading_xy[1],
                                                s * heading_xy[0] + c * heading_xy[1]])
            end = goal + step
            _, _, inside = grid.cell_of(end)
            cls, clr = grid.lookup(end[None])
            if (bool(inside) and cls[0] != BLOCKED and float(clr[0]) >= need_m
                    and not line_blocked(grid, goal, end)) and (best is None or float(clr[0]) > best[0]):
                best = (float(clr[0]), step)
        if best is not None:
            return best[1]
    return None
