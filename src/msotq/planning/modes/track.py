"""TRACK: the target is visible or predicted. Score the peacock library on the map (S = M ∘ D,
D toward where the target will be when each trajectory ends) and hand argmax S to the MPC.

Replanned every cycle, so only the first step of each trajectory is followed. When the straight
line to the target crosses an obstacle, D pulls toward a carrot on the A* path instead. A goal
outside the camera's view is turned to in place first: the fan's curves all start straight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msotq.config.planning import ScoringConfig
from msotq.planning.modes.base import Cycle, PlannerMode, PlanResult, Step, ToEscape, ToGiveWay
from msotq.planning.modes.context import ModeContext, line_blocked
from msotq.planning.modes.stop import stop
from msotq.planning.peacock import PeacockLibrary, to_world
from msotq.planning.recovery import path_arc_length_m
from msotq.planning.scoring import score
from msotq.types import ReferenceTrajectory


@dataclass
class TrackState:
    scored_library: PeacockLibrary  # the one TRACK scored last (the recorder draws it)
    turning_in_place: bool = False  # turning in place toward a goal far off the heading
    turned_in_place: bool = False  # ... and did so in the cycle before this one

    def begin_cycle(self) -> None:
        """Whether the last cycle turned in place (turn_in_place_until_deg); any other cycle ends it."""
        self.turned_in_place, self.turning_in_place = self.turning_in_place, False


def approach_speed_cap(sc: ScoringConfig, x: np.ndarray, target_xy: np.ndarray,
                       target_velocity_xy: np.ndarray | None) -> float:
    """The fastest row (m/s) that still stops at the following distance should the target brake
    now: c·t_react + c²/2a, plus the braking distance u²/2b of a target driving away at u."""
    rel = np.asarray(target_xy, dtype=np.float64)[:2] - x[:2]
    gap = float(np.linalg.norm(rel))
    u_away = 0.0
    if target_velocity_xy is not None and gap > 1e-6 and np.all(np.isfinite(target_velocity_xy[:2])):
        u_away = float(np.dot(np.asarray(target_velocity_xy, dtype=np.float64)[:2], rel / gap))
        u_away = float(np.clip(u_away, 0.0, sc.target_speed_cap_mps))
    margin = max(0.0, gap - sc.following_distance_m) + u_away**2 / (2.0 * sc.target_decel_mps2)
    a, tr = sc.approach_decel_mps2, sc.approach_reaction_s
    return float(-a * tr + np.sqrt((a * tr) ** 2 + 2.0 * a * margin))


def carrot(ctx: ModeContext, t: float, x: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
    """The first point of the (cached) A* path to goal `scoring.carrot_lookahead_m` from the robot,
    but none with less than the following distance of path left to the goal, nor one hidden
    behind an obstacle."""
    ctx.update_path(t, x, goal)
    path = ctx.path.xy
    if path is None:
        return None
    sc = ctx.cfg.scoring
    k = int(np.argmin(np.linalg.norm(path - x[:2], axis=1)))
    rest = path[k:]
    ahead = np.linalg.norm(rest - x[:2], axis=1)
    if sc.carrot_lookahead_m is None:
        lookahead = float(np.median(np.linalg.norm(ctx.library.poses_body[:, :, -1, :2], axis=2)))
        far = np.nonzero(ahead >= lookahead)[0]
        return rest[far[0]] if far.size else rest[-1]
    along = path_arc_length_m(rest)
    short = np.nonzero(along[-1] - along >= sc.following_distance_m)[0]
    last = int(short[-1]) if short.size else 0
    far = np.nonzero(ahead[: last + 1] >= sc.carrot_lookahead_m)[0]
    i = int(far[0]) if far.size else last
    # A carrot round a corner would pull D into the wall that the path goes round: step back
    # along the path to the farthest point in straight sight.
    while i > 0 and line_blocked(ctx.occupancy.grid, x[:2], rest[i]):
        i -= 1
    return rest[i]


def track(ctx: ModeContext, state: TrackState, cyc: Cycle, target_xy: np.ndarray,
          target_velocity_xy: np.ndarray | None = None) -> Step:
    t, x, u_now = cyc.t, cyc.x, cyc.u_now
    sc = ctx.cfg.scoring
    gap = float(np.linalg.norm(target_xy - x[:2]))
    # Hysteresis: once giving way, go on until beyond give_way_release_m, so that a target
    # estimate a few decimetres off does not stop the robot while still in the way.
    if gap < sc.give_way_distance_m or (cyc.prev == PlannerMode.GIVE_WAY and gap < sc.give_way_release_m):
        return ToGiveWay(target_xy, target_velocity_xy)
    if gap <= sc.following_distance_m:
        # Hold the distance but keep facing the target: one that turns off beside a stopped
        # robot leaves the camera's view.
        bearing = float(np.arctan2(target_xy[1] - x[1], target_xy[0] - x[0]))
        if abs(np.arctan2(np.sin(bearing - x[2]), np.cos(bearing - x[2]))) > np.deg2rad(sc.face_target_deg):
            return PlanResult(PlannerMode.STOP, ctx.rotate_reference(t, x, bearing, None, sc.face_target_yaw_rate_radps),
                              "target within the following distance: turning to face it")
        return stop(t, x, "target within the following distance")
    goal_xy, cfg_d, goal_velocity = target_xy, sc, target_velocity_xy
    if line_blocked(ctx.occupancy.grid, x[:2], target_xy):
        # The target is behind an obstacle: M ∘ D alone would push into the wall (a
        # local minimum), so D pulls toward a carrot on the A* path to the target.
        aim = carrot(ctx, t, x, target_xy)
        if aim is not None:
            goal_xy, cfg_d, goal_velocity = aim, sc.model_copy(update={"following_distance_m": 0.0}), None
    to_goal = float(np.arctan2(goal_xy[1] - x[1], goal_xy[0] - x[0]))
    off_rad = abs(float(np.arctan2(np.sin(to_goal - x[2]), np.cos(to_goal - x[2]))))
    turn_beyond_rad = np.deg2rad(sc.turn_in_place_beyond_deg)
    if state.turned_in_place and sc.turn_in_place_until_deg is not None:
        turn_beyond_rad = min(turn_beyond_rad, np.deg2rad(sc.turn_in_place_until_deg))
    state.turning_in_place = off_rad > turn_beyond_rad
    if state.turning_in_place:
        step = ctx.step_clear(t, x, "goal off the camera's view: stepping away from the obstacle to turn to it")
        if step is not None:
            return PlanResult(PlannerMode.TRACK, step[0], step[1])
        return PlanResult(PlannerMode.TRACK, ctx.rotate_reference(t, x, to_goal, None, sc.turn_in_place_yaw_rate_radps),
                          "goal off the camera's view: turning in place to face it")
    row_cap = None
    if cfg_d is sc:  # heading for the target itself (not a carrot): come to rest at the following distance
        row_cap = approach_speed_cap(sc, x, target_xy, target_velocity_xy)
        if row_cap < float(np.min(ctx.library.speeds_mps)):
            return stop(t, x, "closing on the target: braking to stop at the following distance")
    # The curves that start at the yaw rate the robot is turning at now (the nearest class).
    w0 = min(ctx.libraries, key=lambda w: (abs(w - u_now[2]), abs(w)))
    lib = state.scored_library = ctx.libraries[w0]
    scores = score(lib, ctx.occupancy.grid, x, u_now, goal_xy, cfg_d, goal_velocity, row_cap)
    if scores.best is None:
        return ToEscape(target_xy, scores)
    r, c = scores.best
    poses = to_world(lib.poses_body[r, c], x)
    why = "conservative: map nearly empty, slowest row" if scores.conservative else f"best trajectory {r},{c}"
    if w0 != 0.0:
        why += f" of the curves starting at {w0:+.2f} rad/s"
    return PlanResult(PlannerMode.TRACK, ReferenceTrajectory(t + lib.t_s[r, c], poses), why, scores)
