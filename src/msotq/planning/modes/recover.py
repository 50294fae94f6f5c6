"""RECOVER: the tracker has lost the target (or its position is not finite). Walk the A* path
on the traversability grid to the last seen (or, if so configured, the predicted) position."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from msotq.config.planning import RecoveryConfig
from msotq.planning.modes.base import Cycle, PlannerMode, PlanResult, Step, ToSearch
from msotq.planning.modes.context import ModeContext
from msotq.types import TargetState


@dataclass
class LostTrack:
    """What RECOVER and SEARCH know of the lost target, kept until it is tracked again."""

    last_seen_xy: np.ndarray | None = None
    velocity_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))  # the track's velocity when lost
    pursuit_offset_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))  # how far the search moved the goal on
    last_pursuit_step: np.ndarray = field(default_factory=lambda: np.zeros(2))
    # The prediction had no A* path (behind a wall, off the map): go to the last seen position.
    prediction_unreachable: bool = False

    def reacquired(self) -> None:
        self.pursuit_offset_xy = np.zeros(2)
        self.velocity_xy = np.zeros(2)
        self.prediction_unreachable = False


def recovery_goal(rc: RecoveryConfig, lost: LostTrack, target: TargetState) -> np.ndarray | None:
    """The tracker's prediction while it has one (and A* found a way to it), else the last seen
    position (alone with `recovery.goal: last_seen`), moved on by the search's pursuit."""
    seen = np.asarray(target.last_seen_position_world_m[:2], dtype=np.float64)
    lost.last_seen_xy = seen if np.all(np.isfinite(seen)) else None
    candidates = (target.position_world_m, target.last_seen_position_world_m)
    last_seen_only = lost.prediction_unreachable or rc.goal == "last_seen"
    goal = None
    for p in candidates[1:] if last_seen_only else candidates:
        if np.all(np.isfinite(p)):
            goal = np.asarray(p[:2], dtype=np.float64)
            break
    if goal is not None:
        v = np.asarray(target.velocity_world_mps[:2], dtype=np.float64)
        lost.velocity_xy = v if np.all(np.isfinite(v)) else np.zeros(2)
        goal = goal + lost.pursuit_offset_xy
    return goal


def recover(ctx: ModeContext, lost: LostTrack, cyc: Cycle, goal: np.ndarray) -> Step:
    t, x = cyc.t, cyc.x
    ctx.update_path(t, x, goal)
    if ctx.path.xy is None and not lost.prediction_unreachable and lost.last_seen_xy is not None:
        # A prediction can run on through a wall or off the map (a track's velocity from its
        # last, worst fixes); where the target was last seen is reachable ground.
        lost.prediction_unreachable = True
        goal = lost.last_seen_xy + lost.pursuit_offset_xy
        ctx.path.xy = None
        ctx.update_path(t, x, goal)
    if ctx.path.xy is None:
        return ToSearch(goal, "no path to the last known target position")
    return PlanResult(PlannerMode.RECOVER, ctx.path_reference(t, x), "target lost: A* to its last known position",
                      path_xy=ctx.path.xy)
