"""The local planner and its explicit state machine: TRACK / ESCAPE / RECOVER / SEARCH / STOP.

TRACK   target visible or predicted: score the peacock library on the map (S = M ∘ D, D
        toward where the target will be when each trajectory ends), take argmax S and hand
        its poses to the MPC as the reference; replanned every cycle (≥ 10 Hz), so only the
        first step of each is ever followed. When the straight line to the target crosses
        an obstacle, D is taken toward a carrot on the A* path instead. A goal more than
        60° off the heading (outside the camera's view) is turned to in place first, until
        within 40°: the fan's curves all start straight, so replanned it barely turns.
ESCAPE  tracking, but every peacock trajectory is invalid (a dead end, a wall across the
        fan, the robot too close to an obstacle): back off straight back when the robot is
        inside its footprint margin; else follow the A* path to the target slowly, turning
        in place first when the path leaves far off the current heading; with no path,
        turn in place to scan. Never a silent stall: the reason says which.
STOP    target within the following distance (or so near it that the approach must brake
        now), no valid pose estimate, or (with `recovery.after_search: stop`) a search
        that ended without the target.
GIVE_WAY the target is nearer than the give-way distance (it drove toward the robot): walk
        sideways out of its path, still facing it, where the map has room, until it is beyond
        the release distance; else hold still.
RECOVER tracker says LOST (or the target position is not finite): A* on the traversability
        projection to the last seen (or, if so configured, the predicted) target position.
SEARCH  arrived there (or no path / no goal): rotate in place to scan; a reacquisition
        returns to TRACK; after a full turn without one, move the goal on along the lost
        track's heading (turned aside along a mapped wall in the way) and scan again; when
        those rounds are used up, walk out of a corner to open ground nearby and go on
        turning in place there ("watching") until the target is seen (or STOP, if so
        configured).

Inputs are estimates only: the SLAM pose (`PoseEstimate`) and the tracker (`TargetState`).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from msotq.config.planning import PlanningConfig
from msotq.planning.occupancy import BLOCKED, TRAVERSABLE, OccupancyMap, TraversabilityGrid
from msotq.planning.peacock import PeacockLibrary, to_world
from msotq.planning.recovery import path_arc_length_m, path_point_ahead, path_reference_poses, plan_path
from msotq.planning.scoring import Scores, body_discs_ok, score
from msotq.types import PoseEstimate, ReferenceTrajectory, TargetState, TrackStatus, VelocityCommand


def line_blocked(grid: TraversabilityGrid, a_xy: np.ndarray, b_xy: np.ndarray) -> bool:
    """Does the straight segment a→b cross a blocked column?"""
    n = max(2, int(np.ceil(np.linalg.norm(b_xy - a_xy) / (0.5 * grid.resolution_m))))
    pts = a_xy[None] + np.linspace(0.0, 1.0, n)[:, None] * (b_xy - a_xy)[None]
    cls, _ = grid.lookup(pts)
    return bool(np.any(cls == BLOCKED))


def line_min_clearance(grid: TraversabilityGrid, a_xy: np.ndarray, b_xy: np.ndarray) -> float:
    """The least clearance along the segment a→b, a itself left out."""
    n = max(2, int(np.ceil(np.linalg.norm(b_xy - a_xy) / (0.5 * grid.resolution_m))))
    pts = a_xy[None] + np.linspace(0.0, 1.0, n)[1:, None] * (b_xy - a_xy)[None]
    _, clr = grid.lookup(pts)
    return float(np.min(clr))


class PlannerMode(str, Enum):
    TRACK = "track"
    RECOVER = "recover"
    SEARCH = "search"
    STOP = "stop"
    ESCAPE = "escape"  # tracking with no valid peacock trajectory
    GIVE_WAY = "give_way"  # the target came too close: step out of its way


@dataclass(frozen=True)
class PlanResult:
    mode: PlannerMode
    reference: ReferenceTrajectory  # world-frame poses for the MPC
    reason: str  # why this mode, in words (logged and shown)
    scores: Scores | None = None  # TRACK: M, D, S and the selection
    path_xy: np.ndarray | None = None  # RECOVER: the A* path


def pose_xyyaw(T_world_base: np.ndarray) -> np.ndarray:
    return np.array([T_world_base[0, 3], T_world_base[1, 3], np.arctan2(T_world_base[1, 0], T_world_base[0, 0])])


class Planner:
    def __init__(self, cfg: PlanningConfig, occupancy: OccupancyMap, library: PeacockLibrary,
                 turning_libraries: dict[float, PeacockLibrary] | None = None) -> None:
        self.cfg = cfg
        self.occupancy = occupancy
        self.library = library  # the curves that start straight
        # initial yaw rate (rad/s) -> the library whose curves start turning at it
        self.libraries = {0.0: library, **(turning_libraries or {})}
        self.scored_library = library  # the one TRACK scored last (the recorder draws it)
        self.mode = PlannerMode.STOP
        self._searched_rad = 0.0
        self._search_exhausted = False
        self._watch_xy: np.ndarray | None = None  # open ground to watch from, once the search is used up
        self._watch_chosen = False  # that point has been chosen (None: watch where the robot is)
        self._search_dir = 1.0
        self._search_rounds = 0  # scans done since the target was lost
        self._pursuit_offset_xy = np.zeros(2)  # how far past the recovery goal the search has moved on
        self._lost_velocity_xy = np.zeros(2)  # the track's velocity when it was lost
        # The prediction had no A* path (behind a wall, off the map): the recovery goes to
        # the last seen position instead, until the target is tracked again.
        self._prediction_unreachable = False
        self._last_seen_xy: np.ndarray | None = None
        self._last_pursuit_step = np.zeros(2)
        self._last_stamp: float | None = None
        self._path: np.ndarray | None = None
        self._path_goal: np.ndarray | None = None
        self._path_stamp = -np.inf
        self._escape_scanning = False  # ESCAPE is turning in place with no path
        self._escape_scanned = False  # ... and did so in the cycle before this one
        self._search_stepping = False  # SEARCH is stepping clear before it turns
        self._escape_dir = 1.0
        self._turning_in_place = False  # TRACK is turning in place toward a goal far off the heading
        self._turned_in_place = False  # ... and did so in the cycle before this one
        self._give_way_side = 1.0  # GIVE_WAY steps to this side of the target's path (+1: its left)
        self._give_way_goal: np.ndarray | None = None  # where GIVE_WAY is walking to (world xy)
        self._give_way_goal_t = -np.inf  # when that point was chosen
        self._give_way_blocked: list[float] = []  # directions (yaw) of points not reached in time

    @classmethod
    def from_config(cls, cfg: PlanningConfig, occupancy: OccupancyMap | None = None) -> "Planner":
        occ = occupancy if occupancy is not None else OccupancyMap.from_config(cfg.occupancy)
        def build(initial_yaw_rate_radps: float) -> PeacockLibrary:
            return PeacockLibrary.from_config(cfg.peacock, cfg.mpc, cfg.scoring.max_accel_mps2,
                                              cfg.scoring.max_yaw_accel_radps2, initial_yaw_rate_radps)

        turning = {float(w): build(float(w)) for w in cfg.peacock.initial_yaw_rate_classes_radps if w != 0.0}
        return cls(cfg, occ, build(0.0), turning)

    def plan(self, pose: PoseEstimate, target: TargetState, velocity_now: VelocityCommand | None = None) -> PlanResult:
        t = float(pose.stamp_s)
        # Whether the last cycle turned in place (turn_in_place_until_deg); any other cycle ends it.
        self._turned_in_place, self._turning_in_place = self._turning_in_place, False
        # Likewise ESCAPE's scan goes on in its direction only from one cycle to the next: after
        # any other mode it starts again toward the target's side. (Closed-loop seed 10,
        # 2026-12-22: between TRACK's turns toward the target the scan resumed the other way,
        # and the A1 swung to and fro for 70 s.)
        self._escape_scanned, self._escape_scanning = self._escape_scanning, False
        dt = 0.0 if self._last_stamp is None else max(0.0, t - self._last_stamp)
        self._last_stamp = t
        x = pose_xyyaw(pose.T_world_base)
        if not pose.valid or not np.all(np.isfinite(x)):
            return self._stop(t, x, "no valid pose estimate")
        u_now = np.zeros(3) if velocity_now is None else np.array(
            [velocity_now.v_mps, velocity_now.s_mps, velocity_now.omega_radps])

        tracked = target.status in (TrackStatus.VISIBLE, TrackStatus.PREDICTED)
        position_ok = bool(np.all(np.isfinite(target.position_world_m)))
        if tracked and position_ok:
            self._searched_rad = 0.0
            self._search_exhausted = False
            self._watch_chosen = False
            self._search_rounds = 0
            self._pursuit_offset_xy = np.zeros(2)
            self._lost_velocity_xy = np.zeros(2)
            self._prediction_unreachable = False
            return self._track(t, x, u_now, target.position_world_m[:2], target.velocity_world_mps[:2])
        if self._search_exhausted:  # until the target is reacquired
            if self.cfg.recovery.after_search == "stop":
                return self._stop(t, x, "search finished without reacquiring the target")
            return self._watch(t, x)

        seen = np.asarray(target.last_seen_position_world_m[:2], dtype=np.float64)
        self._last_seen_xy = seen if np.all(np.isfinite(seen)) else None
        goal = self._recovery_goal(target)
        if goal is not None:
            v = np.asarray(target.velocity_world_mps[:2], dtype=np.float64)
            self._lost_velocity_xy = v if np.all(np.isfinite(v)) else np.zeros(2)
            goal = goal + self._pursuit_offset_xy
        if self.mode == PlannerMode.SEARCH or goal is None:
            return self._search(t, x, dt, goal, "no target position to go to" if goal is None else "scanning")
        gap = float(np.linalg.norm(goal - x[:2]))
        if gap <= self.cfg.recovery.arrival_radius_m:
            return self._search(t, x, dt, goal, "arrived at the last known target position")
        if self.mode != PlannerMode.RECOVER and gap <= self.cfg.recovery.lost_nearby_m:
            return self._search(t, x, dt, goal, f"target lost {gap:.2f} m away: scanning for it here")
        return self._recover(t, x, dt, goal)

    # --- modes -------------------------------------------------------------------------
    def _track(self, t: float, x: np.ndarray, u_now: np.ndarray, target_xy: np.ndarray,
               target_velocity_xy: np.ndarray | None = None) -> PlanResult:
        sc = self.cfg.scoring
        gap = float(np.linalg.norm(target_xy - x[:2]))
        # Hysteresis: once giving way, go on until beyond give_way_release_m, so that a target
        # estimate a few decimetres off does not stop the robot while still in the way.
        if gap < sc.give_way_distance_m or (self.mode == PlannerMode.GIVE_WAY and gap < sc.give_way_release_m):
            return self._give_way(t, x, target_xy, target_velocity_xy)
        if gap <= sc.following_distance_m:
            # Hold the distance but keep facing the target: a target that turns off beside a
            # stopped robot leaves the camera's view (seed 1, 2026-12-13: lost at 1.9 m, 30-45°
            # off the heading, then 5 s to find it again).
            bearing = float(np.arctan2(target_xy[1] - x[1], target_xy[0] - x[0]))
            if abs(np.arctan2(np.sin(bearing - x[2]), np.cos(bearing - x[2]))) > np.deg2rad(sc.face_target_deg):
                self.mode = PlannerMode.STOP
                return PlanResult(PlannerMode.STOP, self._rotate_reference(t, x, bearing, None, sc.face_target_yaw_rate_radps),
                                  "target within the following distance: turning to face it")
            return self._stop(t, x, "target within the following distance")
        goal_xy, cfg_d, goal_velocity = target_xy, sc, target_velocity_xy
        if line_blocked(self.occupancy.grid, x[:2], target_xy):
            # The target is behind an obstacle: M ∘ D alone would push into the wall (a
            # local minimum), so D pulls toward a carrot on the A* path to the target.
            carrot = self._carrot(t, x, target_xy)
            if carrot is not None:
                goal_xy, cfg_d, goal_velocity = carrot, sc.model_copy(update={"following_distance_m": 0.0}), None
        to_goal = float(np.arctan2(goal_xy[1] - x[1], goal_xy[0] - x[0]))
        off_rad = abs(float(np.arctan2(np.sin(to_goal - x[2]), np.cos(to_goal - x[2]))))
        turn_beyond_rad = np.deg2rad(sc.turn_in_place_beyond_deg)
        if self._turned_in_place and sc.turn_in_place_until_deg is not None:
            turn_beyond_rad = min(turn_beyond_rad, np.deg2rad(sc.turn_in_place_until_deg))
        self._turning_in_place = off_rad > turn_beyond_rad
        if self._turning_in_place:
            self.mode = PlannerMode.TRACK
            step = self._step_clear(t, x, "goal off the camera's view: stepping away from the obstacle to turn to it")
            if step is not None:
                return PlanResult(PlannerMode.TRACK, step[0], step[1])
            return PlanResult(PlannerMode.TRACK, self._rotate_reference(t, x, to_goal, None, sc.turn_in_place_yaw_rate_radps),
                              "goal off the camera's view: turning in place to face it")
        row_cap = None
        if cfg_d is sc:  # heading for the target itself (not a carrot): come to rest at the following distance
            row_cap = self._approach_speed_cap(x, target_xy, target_velocity_xy)
            if row_cap < float(np.min(self.library.speeds_mps)):
                return self._stop(t, x, "closing on the target: braking to stop at the following distance")
        # The curves that start at the yaw rate the robot is turning at now (the nearest class).
        w0 = min(self.libraries, key=lambda w: (abs(w - u_now[2]), abs(w)))
        lib = self.scored_library = self.libraries[w0]
        scores = score(lib, self.occupancy.grid, x, u_now, goal_xy, cfg_d, goal_velocity, row_cap)
        if scores.best is None:
            return self._escape(t, x, target_xy, scores)
        r, c = scores.best
        poses = to_world(lib.poses_body[r, c], x)
        self.mode = PlannerMode.TRACK
        why = "conservative: map nearly empty, slowest row" if scores.conservative else f"best trajectory {r},{c}"
        if w0 != 0.0:
            why += f" of the curves starting at {w0:+.2f} rad/s"
        return PlanResult(PlannerMode.TRACK, ReferenceTrajectory(t + lib.t_s[r, c], poses), why, scores)

    def _approach_speed_cap(self, x: np.ndarray, target_xy: np.ndarray, target_velocity_xy: np.ndarray | None) -> float:
        """The fastest row that can still stop at the following distance should the target
        brake now: the robot's speed c needs c·t_react + c²/2a (a: the trot's command ramp),
        and a target driving away at u adds its own braking distance u²/2b to the gap (b:
        `target_decel_mps2`, a prudent guess, since a target may stop much faster than the
        trot). (Seed 1, 2026-12-13: at 1 m/s 1.8 m behind a Husky that then stopped at a
        corner, the A1 stopped 0.67 m from it and touched it; the ramp needs 1 m to stop.)"""
        sc = self.cfg.scoring
        rel = np.asarray(target_xy, dtype=np.float64)[:2] - x[:2]
        gap = float(np.linalg.norm(rel))
        u_away = 0.0
        if target_velocity_xy is not None and gap > 1e-6 and np.all(np.isfinite(target_velocity_xy[:2])):
            u_away = float(np.dot(np.asarray(target_velocity_xy, dtype=np.float64)[:2], rel / gap))
            u_away = float(np.clip(u_away, 0.0, sc.target_speed_cap_mps))
        margin = max(0.0, gap - sc.following_distance_m) + u_away**2 / (2.0 * sc.target_decel_mps2)
        a, tr = sc.approach_decel_mps2, sc.approach_reaction_s
        return float(-a * tr + np.sqrt((a * tr) ** 2 + 2.0 * a * margin))

    def _give_way(self, t: float, x: np.ndarray, target_xy: np.ndarray,
                  target_velocity_xy: np.ndarray | None = None) -> PlanResult:
        """The target is too close: it is driving at the robot, which stands in its way. Walk
        `give_way_step_m` sideways out of its path (square to its tracked velocity; to the
        line between the two when it is not moving, since then it is waiting to come on),
        to the side of that path the robot is already on, still facing the target; a new
        point, fixed in the world, once there. Blocked ways give way to others, else the
        robot holds still. (Straight back, and 60° off it, only led the Husky on along its
        path: closed-loop seeds 1, 3 and 5, 2026-12-13.)"""
        sc, grid = self.cfg.scoring, self.occupancy.grid
        away = x[:2] - target_xy
        gap = float(np.linalg.norm(away))
        away_yaw = float(np.arctan2(away[1], away[0])) if gap > 1e-6 else x[2] + np.pi
        bearing = away_yaw + np.pi  # toward the target
        v = np.zeros(2) if target_velocity_xy is None else np.asarray(target_velocity_xy, dtype=np.float64)[:2]
        moving = bool(np.all(np.isfinite(v)) and np.linalg.norm(v) > 0.15)
        path_yaw = float(np.arctan2(v[1], v[0])) if moving else away_yaw  # where the target is heading
        dt = self.cfg.peacock.sample_dt_s
        n = int(round(self.library.t_s[0, 0, -1] / dt)) + 1
        step_m = sc.give_way_step_m
        # The step turns the robot toward the target as it goes, and a turning trot sweeps
        # its feet past the footprint circle: an end point with SEARCH's turning margin is
        # preferred, one with the footprint alone taken only when no way has the margin, and
        # no point on the way may come inside the footprint unless the start already is.
        # (Sweep seeds 4 and 6, 2026-12-13: stepping aside into a block 0.4 m from the A1's
        # centre. Requiring the margin everywhere on the way instead left the A1 of seed 1
        # holding still for 100 s in a pinch 0.35 m wide, the Husky waiting for it.)
        need_m = sc.robot_radius_m + self.cfg.escape.turn_clearance_margin_m
        _, clr_start = grid.lookup(x[:2][None])
        along_m = min(sc.robot_radius_m, float(clr_start[0])) - 1e-6

        dyaw = float(np.arctan2(np.sin(bearing - x[2]), np.cos(bearing - x[2])))
        yaw_k = x[2] + np.clip(sc.face_target_yaw_rate_radps * dt * np.arange(n), 0.0, abs(dyaw)) * np.sign(dyaw)

        def way(yaw: float, end_clearance_m: float = sc.robot_radius_m,
                step_m: float = step_m) -> tuple[np.ndarray, float, bool]:
            end = x[:2] + step_m * np.array([np.cos(yaw), np.sin(yaw)])
            cls, clr = grid.lookup(end[None])
            # A step must open the gap: square to a velocity that points off the line between
            # the two, it can lead into the target (endurance run, 2026-12-13: the A1 pushed
            # against the waiting Husky for two minutes, its goal on the far side).
            opens = float(np.linalg.norm(end - target_xy)) >= gap + 0.3
            ok = (opens and cls[0] != BLOCKED and float(clr[0]) >= end_clearance_m
                  and not line_blocked(grid, x[:2], end) and line_min_clearance(grid, x[:2], end) >= along_m)
            if ok:
                # The body's discs too, as the step turns it toward the target: a step
                # backwards leads with the rear, 0.35 m behind the centre (sweep seed 9,
                # 2026-12-21: the rear left thigh hit a block the A1 was backing toward).
                s_m = np.linspace(0.0, step_m, int(np.ceil(step_m / 0.05)) + 1)
                turned = np.clip(sc.face_target_yaw_rate_radps * s_m / sc.give_way_speed_mps, 0.0, abs(dyaw))
                poses = np.column_stack([x[0] + s_m * np.cos(yaw), x[1] + s_m * np.sin(yaw),
                                         x[2] + turned * np.sign(dyaw)])
                ok = bool(body_discs_ok(grid, poses[None, None], x, sc)[0][0, 0])
            return end, float(clr[0]), ok

        fresh = self.mode != PlannerMode.GIVE_WAY
        if fresh:
            self._give_way_blocked = []
            # The side of the target's path the robot is on; on the path itself, the roomier side.
            h = np.array([np.cos(path_yaw), np.sin(path_yaw)])
            lateral = float(h[0] * away[1] - h[1] * away[0])
            if abs(lateral) > 0.1:
                self._give_way_side = float(np.sign(lateral))
            else:
                left, right = way(path_yaw + np.pi / 2)[1], way(path_yaw - np.pi / 2)[1]
                self._give_way_side = 1.0 if left >= right else -1.0
        goal = self._give_way_goal
        # A new point once there, or when it has taken longer than it should (blocked).
        overdue = t - self._give_way_goal_t > step_m / sc.give_way_speed_mps + 2.0
        if fresh or goal is None or overdue or np.linalg.norm(goal - x[:2]) < 0.15:
            if overdue and goal is not None and not fresh and np.linalg.norm(goal - x[:2]) >= 0.15:
                # Not reached in time: something the map does not hold is in the way (an
                # obstacle beside the target, whose points stay out of the map with the
                # target's own). Another direction, then. (Endurance run, 2026-12-13: pinched
                # for 8 s between a block and the Husky, stepping toward the block.)
                d = goal - x[:2]
                self._give_way_blocked.append(float(np.arctan2(d[1], d[0])))
            self._give_way_goal_t = t
            side, goal = self._give_way_side, None
            aside = path_yaw + side * np.pi / 2
            ways = [yaw for yaw in (aside, aside + side * np.pi / 6, aside - side * np.pi / 6, away_yaw,
                                    path_yaw - side * np.pi / 2)
                    if not any(abs(np.arctan2(np.sin(yaw - b), np.cos(yaw - b))) < np.pi / 4
                               for b in self._give_way_blocked)]
            # A half step last, before holding still: in a pocket a full step reaches the far
            # side, while the target waits for the robot to leave its way (closed-loop seed 6,
            # 2026-12-22: 150 s holding still 0.8 m from a waiting Husky, a block and walls
            # about a metre off on the three other sides; the half step did not end that one:
            # the Husky followed it to its yield distance and waited again).
            for step_now_m, end_clearance_m in ((step_m, need_m), (step_m, sc.robot_radius_m),
                                                (0.5 * step_m, need_m), (0.5 * step_m, sc.robot_radius_m)):
                for yaw in ways:
                    end, _, ok = way(yaw, end_clearance_m, step_now_m)
                    if ok:
                        goal = end
                        break
                if goal is not None:
                    break
            self._give_way_goal = goal
        self.mode = PlannerMode.GIVE_WAY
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

    def _escape(self, t: float, x: np.ndarray, target_xy: np.ndarray, scores: Scores) -> PlanResult:
        """Every peacock trajectory is invalid: an explicit way out, never a stall."""
        ec, grid = self.cfg.escape, self.occupancy.grid
        scanning = self._escape_scanned
        radius = self.cfg.scoring.robot_radius_m
        dt = self.cfg.peacock.sample_dt_s
        n = int(round(self.library.t_s[0, 0, -1] / dt)) + 1
        stamps = t + dt * np.arange(n)
        self.mode = PlannerMode.ESCAPE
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
        self._update_path(t, x, target_xy)
        if self._path is not None and len(self._path) >= 2:
            k = int(np.argmin(np.linalg.norm(self._path - x[:2], axis=1)))
            path = np.vstack([x[:2], self._path[k + 1:]]) if k + 1 < len(self._path) else np.vstack([x[:2], self._path[-1:]])
            ahead = path_reference_poses(path, x[2], ec.path_speed_mps, dt, n)
            # The path's direction a little way along it (the first cell centres zig-zag).
            probe = ahead[min(n - 1, int(np.ceil(0.6 / (ec.path_speed_mps * dt))))]
            bearing = float(np.arctan2(probe[1] - x[1], probe[0] - x[0])) if np.linalg.norm(probe[:2] - x[:2]) > 1e-6 else x[2]
            if abs(np.arctan2(np.sin(bearing - x[2]), np.cos(bearing - x[2]))) > ec.turn_first_rad:
                # A turn in place beside an obstacle sweeps the feet into it (sweep seed 5,
                # 2026-12-13): room to turn first.
                step = self._step_clear(t, x, "no valid trajectory: stepping away from the obstacle to turn to the path")
                if step is not None:
                    return PlanResult(PlannerMode.ESCAPE, step[0], step[1], scores, path_xy=self._path)
                return PlanResult(PlannerMode.ESCAPE, self._rotate_reference(t, x, bearing, None, ec.yaw_rate_radps),
                                  "no valid trajectory: turning toward the A* path", scores, path_xy=self._path)
            return PlanResult(PlannerMode.ESCAPE, ReferenceTrajectory(stamps, ahead),
                              "no valid trajectory: following the A* path slowly", scores, path_xy=self._path)
        # No path known: turn in place to see more of the map, starting toward the target's
        # side and then on in the same direction (turning back and forth would stall).
        if not scanning:
            off = float(np.arctan2(target_xy[1] - x[1], target_xy[0] - x[0])) - x[2]
            self._escape_dir = 1.0 if np.sin(off) >= 0 else -1.0
        self._escape_scanning = True
        step = self._step_clear(t, x, "no valid trajectory and no path: stepping away from the obstacle to turn")
        if step is not None:
            return PlanResult(PlannerMode.ESCAPE, step[0], step[1], scores)
        return PlanResult(PlannerMode.ESCAPE, self._rotate_reference(t, x, x[2] + self._escape_dir * np.pi / 2, None,
                                                                     ec.yaw_rate_radps),
                          "no valid trajectory and no path: turning in place to scan", scores)

    def _recover(self, t: float, x: np.ndarray, dt: float, goal: np.ndarray) -> PlanResult:
        self._update_path(t, x, goal)
        if self._path is None and not self._prediction_unreachable and self._last_seen_xy is not None:
            # A prediction can run on through a wall or off the map (a track's velocity from
            # its last, worst fixes); where the target was last seen is known to be reachable
            # ground. 2026-12-13, seed 10: the A1 scanned in place for 30 s instead.
            self._prediction_unreachable = True
            goal = self._last_seen_xy + self._pursuit_offset_xy
            self._path = None
            self._update_path(t, x, goal)
        if self._path is None:
            return self._search(t, x, dt, goal, "no path to the last known target position")
        self.mode = PlannerMode.RECOVER
        return PlanResult(PlannerMode.RECOVER, self._path_reference(t, x), "target lost: A* to its last known position",
                          path_xy=self._path)

    def _path_reference(self, t: float, x: np.ndarray) -> ReferenceTrajectory:
        """Poses along the cached A* path, from the point on it nearest the robot."""
        rc = self.cfg.recovery
        k = int(np.argmin(np.linalg.norm(self._path - x[:2], axis=1)))
        path = np.vstack([x[:2], self._path[k + 1:]]) if k + 1 < len(self._path) else np.vstack([x[:2], self._path[-1:]])
        n = int(round(self.library.t_s[0, 0, -1] / self.cfg.peacock.sample_dt_s)) + 1
        poses = path_reference_poses(path, x[2], rc.path_speed_mps, self.cfg.peacock.sample_dt_s, n,
                                     vertex_speed_mps=self._path_speeds(path, x[2]))
        return ReferenceTrajectory(t + self.cfg.peacock.sample_dt_s * np.arange(n), poses)

    def _path_speeds(self, path: np.ndarray, yaw: float) -> np.ndarray:
        """Speed (m/s) at each path vertex: fast on open floor, slow near obstacles and while
        the robot still faces away from the path."""
        rc = self.cfg.recovery
        near_m = rc.comfort_clearance_m if rc.comfort_clearance_m is not None else (
            self.cfg.scoring.robot_radius_m + self.cfg.escape.turn_clearance_margin_m)
        _, clr = self.occupancy.grid.lookup(path)
        speed = np.interp(clr, [near_m, max(rc.open_clearance_m, near_m + 1e-3)],
                          [rc.path_speed_near_obstacle_mps, rc.path_speed_mps])
        s_along = path_arc_length_m(path)
        if s_along[-1] > 1e-6:
            # the heading error to the direction the reference will face at the start
            ax, ay = path_point_ahead(path, s_along, 0.0)
            err = float(np.arctan2(ay - path[0, 1], ax - path[0, 0])) - yaw
            speed = speed * max(rc.min_heading_speed_factor, float(np.cos(err)))
        return speed

    def _search(self, t: float, x: np.ndarray, dt: float, goal: np.ndarray | None, why: str) -> PlanResult:
        rc = self.cfg.recovery
        if self.mode != PlannerMode.SEARCH:
            self._searched_rad = 0.0
            # Start turning toward where the target was heading: along the track's velocity
            # when it was lost (at the goal itself the bearing to it is noise), else toward
            # the goal.
            v = self._lost_velocity_xy
            if float(np.linalg.norm(v)) >= rc.pursue_min_speed_mps:
                self._search_dir = 1.0 if np.sin(np.arctan2(v[1], v[0]) - x[2]) >= 0 else -1.0
            elif goal is not None:
                bearing = np.arctan2(goal[1] - x[1], goal[0] - x[0])
                self._search_dir = 1.0 if np.sin(bearing - x[2]) >= 0 else -1.0
        elif not self._search_stepping:  # only the time spent turning counts toward the scan
            self._searched_rad += rc.search_yaw_rate_radps * dt
        if self._searched_rad >= rc.search_turn_rad:
            if self._pursue(goal):  # on along the target's last heading, then scan again
                return self._recover(t, x, dt, goal + self._last_pursuit_step)
            self._search_exhausted = True
            if self.cfg.recovery.after_search == "stop":
                return self._stop(t, x, "search finished without reacquiring the target")
            return self._watch(t, x)
        self.mode = PlannerMode.SEARCH
        step = self._step_clear(t, x, "scanning needs room to turn: stepping away from the obstacle first")
        self._search_stepping = step is not None
        if step is not None:
            return PlanResult(PlannerMode.SEARCH, step[0], step[1])
        yaw_goal = x[2] + self._search_dir * rc.search_yaw_rate_radps * self.library.t_s[0, 0, -1]
        return PlanResult(PlannerMode.SEARCH, self._rotate_reference(t, x, yaw_goal, rc.search_yaw_rate_radps), why)

    def _watch(self, t: float, x: np.ndarray) -> PlanResult:
        """The search rounds are used up: turn in place on, so that the camera sweeps all
        round, until the tracker has the target again; first, from a corner or a passage,
        walk to the open ground nearby, where the camera sees far (`recovery.watch_clearance_m`).
        (Sweep seed 9 at 184ec5f, 2026-12-20: 43.5 s turning in place in a corner by the
        arena wall while the Husky drove about the arena's middle.)"""
        rc = self.cfg.recovery
        self.mode = PlannerMode.SEARCH
        if not self._watch_chosen:
            self._watch_chosen = True
            self._watch_xy = self._open_ground(x)
            self._path = None
        if self._watch_xy is not None and np.linalg.norm(self._watch_xy - x[:2]) > rc.arrival_radius_m:
            self._update_path(t, x, self._watch_xy)
            if self._path is not None:
                return PlanResult(PlannerMode.SEARCH, self._path_reference(t, x),
                                  "search finished without the target: walking to open ground to watch from",
                                  path_xy=self._path)
        self._watch_xy = None  # there, or no way there: watch from here
        step = self._step_clear(t, x, "search finished, watching: stepping away from the obstacle to turn")
        if step is not None:
            return PlanResult(PlannerMode.SEARCH, step[0], step[1])
        yaw_goal = x[2] + self._search_dir * rc.search_yaw_rate_radps * self.library.t_s[0, 0, -1]
        return PlanResult(PlannerMode.SEARCH, self._rotate_reference(t, x, yaw_goal, rc.search_yaw_rate_radps),
                          "search finished without the target: watching, turning in place until it is seen")

    def _open_ground(self, x: np.ndarray) -> np.ndarray | None:
        """The free cell within watch_radius_m with the most clearance (counted up to
        watch_clearance_m; ties to the nearest), or None when the robot stands on such
        ground already, or none has more room by a map cell."""
        rc, grid = self.cfg.recovery, self.occupancy.grid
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

    def _pursue(self, goal: np.ndarray | None) -> bool:
        """After a full scan without the target: move the recovery goal on by pursue_step_m
        along the velocity the track had when it was lost (a target that drove out of view
        behind an obstacle went on that way), at most max_search_rounds times."""
        rc = self.cfg.recovery
        speed = float(np.linalg.norm(self._lost_velocity_xy))
        if goal is None or self._search_rounds + 1 >= rc.max_search_rounds or speed < rc.pursue_min_speed_mps:
            return False
        step = self._pursuit_step(goal, self._lost_velocity_xy / speed)
        if step is None:
            return False
        self._search_rounds += 1
        self._last_pursuit_step = step
        # A step turned aside by a wall: the target went along it, and so do later rounds.
        self._lost_velocity_xy = speed * step / rc.pursue_step_m
        self._pursuit_offset_xy = self._pursuit_offset_xy + self._last_pursuit_step
        self._searched_rad = 0.0
        self._path = None  # a new goal: plan a new path
        return True

    def _pursuit_step(self, goal: np.ndarray, heading_xy: np.ndarray) -> np.ndarray | None:
        """pursue_step_m along the lost heading, or turned from it by up to 90° where a mapped
        wall or block stands in the way (a target that drove at a wall turned along it), to an
        end with room to scan, the roomier side first; None when every way is blocked.
        (Sweep seed 9 at 184ec5f, 2026-12-20: the pursuit went on through the arena's south
        wall, and its goal, off the map, had no path.)"""
        rc, grid = self.cfg.recovery, self.occupancy.grid
        need_m = self.cfg.scoring.robot_radius_m + self.cfg.escape.turn_clearance_margin_m  # room to scan there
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

    def _step_clear(self, t: float, x: np.ndarray, why: str) -> tuple[ReferenceTrajectory, str] | None:
        """A short straight step, heading kept, to where a turn in place has room; None when
        there is room here or no step gains clearance. (A closed-loop run on 2026-12-13 hit a
        block five times while scanning in place beside it.)"""
        ec, grid = self.cfg.escape, self.occupancy.grid
        need_m = self.cfg.scoring.robot_radius_m + ec.turn_clearance_margin_m
        _, clr_here = grid.lookup(x[:2])
        if float(clr_here) >= need_m:
            return None
        # Eight directions, straight back first: ties go to the way the robot came from.
        angles = x[2] + np.pi + np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
        ends = x[:2] + ec.back_off_distance_m * np.column_stack([np.cos(angles), np.sin(angles)])
        cls, clr = grid.lookup(ends)
        best, best_clr = None, float(clr_here)
        for k in range(len(angles)):
            if cls[k] != BLOCKED and float(clr[k]) > best_clr + 1e-6 and not line_blocked(grid, x[:2], ends[k]):
                best, best_clr = k, float(clr[k])
        if best is None:
            return None
        dt = self.cfg.peacock.sample_dt_s
        n = int(round(self.library.t_s[0, 0, -1] / dt)) + 1
        s_m = np.minimum(ec.back_off_speed_mps * dt * np.arange(n), ec.back_off_distance_m)
        d = np.array([np.cos(angles[best]), np.sin(angles[best])])
        poses = np.column_stack([x[0] + s_m * d[0], x[1] + s_m * d[1], np.full(n, x[2])])
        return ReferenceTrajectory(t + dt * np.arange(n), poses), why

    def _stop(self, t: float, x: np.ndarray, why: str) -> PlanResult:
        self.mode = PlannerMode.STOP
        n = 11
        poses = np.repeat(np.nan_to_num(x)[None], n, axis=0)
        return PlanResult(PlannerMode.STOP, ReferenceTrajectory(t + 0.1 * np.arange(n), poses), why)

    # --- helpers -----------------------------------------------------------------------
    def _update_path(self, t: float, x: np.ndarray, goal: np.ndarray) -> None:
        """Re-plan the cached A* path when it is due."""
        rc = self.cfg.recovery
        # A moving target moves the goal every cycle: replan on the period, or when the goal
        # has moved by more than a robot length since the last path.
        stale = self._path is None or self._path_goal is None or np.linalg.norm(goal - self._path_goal) > 1.0
        if stale or t - self._path_stamp >= rc.replan_period_s:
            self._path = plan_path(self.occupancy.grid, x[:2], goal, self.cfg.scoring.robot_radius_m,
                                   rc.unknown_cell_cost, comfort_clearance_m=rc.comfort_clearance_m,
                                   near_obstacle_cost=rc.near_obstacle_cost)
            self._path_goal, self._path_stamp = goal.copy(), t

    def _carrot(self, t: float, x: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
        """A point about one trajectory length ahead on the (cached) A* path to goal."""
        self._update_path(t, x, goal)
        if self._path is None:
            return None
        k = int(np.argmin(np.linalg.norm(self._path - x[:2], axis=1)))
        ahead = np.linalg.norm(self._path[k:] - x[:2], axis=1)
        lookahead = float(np.median(np.linalg.norm(self.library.poses_body[:, :, -1, :2], axis=2)))
        far = np.nonzero(ahead >= lookahead)[0]
        return self._path[k + far[0]] if far.size else self._path[-1]

    def _recovery_goal(self, target: TargetState) -> np.ndarray | None:
        """The tracker's prediction while it has one (and A* found a way to it), else the
        last seen position; the last seen position alone with `recovery.goal: last_seen`."""
        candidates = (target.position_world_m, target.last_seen_position_world_m)
        last_seen_only = self._prediction_unreachable or self.cfg.recovery.goal == "last_seen"
        for p in candidates[1:] if last_seen_only else candidates:
            if np.all(np.isfinite(p)):
                return np.asarray(p[:2], dtype=np.float64)
        return None

    def _rotate_reference(self, t: float, x: np.ndarray, yaw_goal: float, rate_radps: float | None = None,
                          toward_rate_radps: float | None = None) -> ReferenceTrajectory:
        """Turn in place toward yaw_goal at a bounded yaw rate. With `rate_radps` the turn is
        by yaw_goal − yaw as given (a scan); otherwise the shortest way, at toward_rate_radps."""
        if rate_radps is not None:
            rate = rate_radps
        else:
            rate = toward_rate_radps if toward_rate_radps is not None else 0.8 * self.cfg.mpc.omega_bounds_radps[1]
        dyaw = float(np.arctan2(np.sin(yaw_goal - x[2]), np.cos(yaw_goal - x[2]))) if rate_radps is None else yaw_goal - x[2]
        dt = self.cfg.peacock.sample_dt_s
        n = int(round(self.library.t_s[0, 0, -1] / dt)) + 1
        steps = np.clip(rate * dt * np.arange(n), 0.0, abs(dyaw)) * np.sign(dyaw)
        poses = np.column_stack([np.full(n, x[0]), np.full(n, x[1]), x[2] + steps])
        return ReferenceTrajectory(t + dt * np.arange(n), poses)
