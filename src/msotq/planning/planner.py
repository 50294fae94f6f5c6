"""The local planner: one `plan()` per cycle runs a state machine over the `planning.modes`.

TRACK while the target is visible or predicted; GIVE_WAY when it comes too close; ESCAPE when no
peacock trajectory is valid; STOP within the following distance or with no valid pose; RECOVER (A*
to where it was) once the tracker has lost it; SEARCH when there. Inputs are estimates only.
"""

from __future__ import annotations

import numpy as np

from msotq.config.planning import PlanningConfig
from msotq.planning.modes.base import Cycle, PlannerMode, PlanResult, Step, ToEscape, ToGiveWay, ToRecover, ToSearch
from msotq.planning.modes.context import ModeContext, line_blocked, line_min_clearance
from msotq.planning.modes.escape import EscapeState, escape
from msotq.planning.modes.give_way import GiveWayState, give_way
from msotq.planning.modes.recover import LostTrack, recover, recovery_goal
from msotq.planning.modes.search import SearchState, search, watch
from msotq.planning.modes.stop import stop
from msotq.planning.modes.track import TrackState, track
from msotq.planning.occupancy import OccupancyMap
from msotq.planning.peacock import PeacockLibrary
from msotq.types import PoseEstimate, TargetState, TrackStatus, VelocityCommand

__all__ = ["Planner", "PlannerMode", "PlanResult", "line_blocked", "line_min_clearance", "pose_xyyaw"]


def pose_xyyaw(T_world_base: np.ndarray) -> np.ndarray:
    return np.array([T_world_base[0, 3], T_world_base[1, 3], np.arctan2(T_world_base[1, 0], T_world_base[0, 0])])


class Planner:
    def __init__(self, cfg: PlanningConfig, occupancy: OccupancyMap, library: PeacockLibrary,
                 turning_libraries: dict[float, PeacockLibrary] | None = None) -> None:
        self._ctx = ModeContext(cfg, occupancy, library, {0.0: library, **(turning_libraries or {})})
        self.mode = PlannerMode.STOP  # the mode the last cycle ended in
        self._last_stamp: float | None = None
        self._track = TrackState(scored_library=library)
        self._give_way = GiveWayState()
        self._escape = EscapeState()
        self._lost = LostTrack()
        self._search = SearchState()

    @classmethod
    def from_config(cls, cfg: PlanningConfig, occupancy: OccupancyMap | None = None) -> "Planner":
        occ = occupancy if occupancy is not None else OccupancyMap.from_config(cfg.occupancy)
        def build(initial_yaw_rate_radps: float) -> PeacockLibrary:
            return PeacockLibrary.from_config(cfg.peacock, cfg.mpc, cfg.scoring.max_accel_mps2,
                                              cfg.scoring.max_yaw_accel_radps2, initial_yaw_rate_radps)

        turning = {float(w): build(float(w)) for w in cfg.peacock.initial_yaw_rate_classes_radps if w != 0.0}
        return cls(cfg, occ, build(0.0), turning)

    @property
    def cfg(self) -> PlanningConfig:
        return self._ctx.cfg

    @property
    def occupancy(self) -> OccupancyMap:
        return self._ctx.occupancy

    @property
    def library(self) -> PeacockLibrary:
        """The curves that start straight."""
        return self._ctx.library

    @property
    def libraries(self) -> dict[float, PeacockLibrary]:
        """Initial yaw rate (rad/s) -> the library whose curves start turning at it."""
        return self._ctx.libraries

    @property
    def scored_library(self) -> PeacockLibrary:
        """The library TRACK scored last (the recorder draws it)."""
        return self._track.scored_library

    @property
    def path_stamp_s(self) -> float:
        """When the shared A* path was last planned (s; -inf before the first)."""
        return self._ctx.path.stamp_s

    def plan(self, pose: PoseEstimate, target: TargetState, velocity_now: VelocityCommand | None = None) -> PlanResult:
        t = float(pose.stamp_s)
        self._track.begin_cycle()
        self._escape.begin_cycle()
        dt = 0.0 if self._last_stamp is None else max(0.0, t - self._last_stamp)
        self._last_stamp = t
        x = pose_xyyaw(pose.T_world_base)
        if not pose.valid or not np.all(np.isfinite(x)):
            return self._end(stop(t, x, "no valid pose estimate"))
        u_now = np.zeros(3) if velocity_now is None else np.array(
            [velocity_now.v_mps, velocity_now.s_mps, velocity_now.omega_radps])
        cyc = Cycle(t, x, dt, u_now, self.mode)

        tracked = target.status in (TrackStatus.VISIBLE, TrackStatus.PREDICTED)
        position_ok = bool(np.all(np.isfinite(target.position_world_m)))
        if tracked and position_ok:
            self._search.reacquired()
            self._lost.reacquired()
            return self._run(cyc, track(self._ctx, self._track, cyc, target.position_world_m[:2],
                                        target.velocity_world_mps[:2]))
        if self._search.exhausted:  # until the target is reacquired
            if self.cfg.recovery.after_search == "stop":
                return self._end(stop(t, x, "search finished without reacquiring the target"))
            return self._end(watch(self._ctx, self._search, cyc))

        goal = recovery_goal(self.cfg.recovery, self._lost, target)
        if self.mode == PlannerMode.SEARCH or goal is None:
            return self._run(cyc, ToSearch(goal, "no target position to go to" if goal is None else "scanning"))
        gap = float(np.linalg.norm(goal - x[:2]))
        if gap <= self.cfg.recovery.arrival_radius_m:
            return self._run(cyc, ToSearch(goal, "arrived at the last known target position"))
        if self.mode != PlannerMode.RECOVER and gap <= self.cfg.recovery.lost_nearby_m:
            return self._run(cyc, ToSearch(goal, f"target lost {gap:.2f} m away: scanning for it here"))
        return self._run(cyc, ToRecover(goal))

    def _run(self, cyc: Cycle, step: Step) -> PlanResult:
        """Follow the modes' hand-offs until one of them plans."""
        ctx = self._ctx
        while not isinstance(step, PlanResult):
            if isinstance(step, ToGiveWay):
                step = give_way(ctx, self._give_way, cyc, step.target_xy, step.target_velocity_xy)
            elif isinstance(step, ToEscape):
                step = escape(ctx, self._escape, cyc, step.target_xy, step.scores)
            elif isinstance(step, ToSearch):
                step = search(ctx, self._search, self._lost, cyc, step.goal_xy, step.why)
            else:
                step = recover(ctx, self._lost, cyc, step.goal_xy)
        return self._end(step)

    def _end(self, result: PlanResult) -> PlanResult:
        self.mode = result.mode
        return result
