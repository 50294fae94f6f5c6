"""What every mode reads: the config, the map, the peacock libraries, the shared A* path, and
the motions several modes use (turn in place, step clear, follow the path)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from msotq.config.planning import PlanningConfig
from msotq.planning.occupancy import BLOCKED, OccupancyMap, TraversabilityGrid
from msotq.planning.peacock import PeacockLibrary
from msotq.planning.recovery import path_arc_length_m, path_point_ahead, path_reference_poses, plan_path
from msotq.types import ReferenceTrajectory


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


@dataclass
class PathCache:
    """The A* path TRACK's carrot, ESCAPE, RECOVER and SEARCH share, with its goal and time (s)."""

    xy: np.ndarray | None = None
    goal_xy: np.ndarray | None = None
    stamp_s: float = -np.inf


@dataclass
class ModeContext:
    cfg: PlanningConfig
    occupancy: OccupancyMap
    library: PeacockLibrary  # the curves that start straight
    libraries: dict[float, PeacockLibrary]  # initial yaw rate (rad/s) -> its library
    path: PathCache = field(default_factory=PathCache)

    def samples(self) -> tuple[float, int]:
        """The reference's sample period (s) and length: one peacock trajectory's duration."""
        dt = self.cfg.peacock.sample_dt_s
        return dt, int(round(self.library.t_s[0, 0, -1] / dt)) + 1

    def update_path(self, t: float, x: np.ndarray, goal: np.ndarray) -> None:
        """Re-plan the cached A* path when it is due."""
        rc, cache = self.cfg.recovery, self.path
        # A moving target moves the goal every cycle: replan on the period, or when the goal
        # has moved by more than a robot length since the last path.
        stale = cache.xy is None or cache.goal_xy is None or np.linalg.norm(goal - cache.goal_xy) > 1.0
        if stale or t - cache.stamp_s >= rc.replan_period_s:
            cache.xy = plan_path(self.occupancy.grid, x[:2], goal, self.cfg.scoring.robot_radius_m,
                                 rc.unknown_cell_cost, comfort_clearance_m=rc.comfort_clearance_m,
                                 near_obstacle_cost=rc.near_obstacle_cost)
            cache.goal_xy, cache.stamp_s = goal.copy(), t

    def path_reference(self, t: float, x: np.ndarray) -> ReferenceTrajectory:
        """Poses along the cached A* path, from the point on it nearest the robot."""
        rc, cached = self.cfg.recovery, self.path.xy
        k = int(np.argmin(np.linalg.norm(cached - x[:2], axis=1)))
        path = np.vstack([x[:2], cached[k + 1:]]) if k + 1 < len(cached) else np.vstack([x[:2], cached[-1:]])
        dt, n = self.samples()
        poses = path_reference_poses(path, x[2], rc.path_speed_mps, dt, n, vertex_speed_mps=self.path_speeds(path, x[2]))
        return ReferenceTrajectory(t + dt * np.arange(n), poses)

    def path_speeds(self, path: np.ndarray, yaw: float) -> np.ndarray:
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

    def step_clear(self, t: float, x: np.ndarray, why: str) -> tuple[ReferenceTrajectory, str] | None:
        """A short straight step, heading kept, to where a turn in place has room; None when
        there is room here or no step gains clearance."""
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
        dt, n = self.samples()
        s_m = np.minimum(ec.back_off_speed_mps * dt * np.arange(n), ec.back_off_distance_m)
        d = np.array([np.cos(angles[best]), np.sin(angles[best])])
        poses = np.column_stack([x[0] + s_m * d[0], x[1] + s_m * d[1], np.full(n, x[2])])
        return ReferenceTrajectory(t + dt * np.arange(n), poses), why

    def rotate_reference(self, t: float, x: np.ndarray, yaw_goal: float, rate_radps: float | None = None,
                         toward_rate_radps: float | None = None) -> ReferenceTrajectory:
        """Turn in place toward yaw_goal at a bounded yaw rate. With `rate_radps` the turn is
        by yaw_goal − yaw as given (a scan); otherwise the shortest way, at toward_rate_radps."""
        if rate_radps is not None:
            rate = rate_radps
        else:
            rate = toward_rate_radps if toward_rate_radps is not None else 0.8 * self.cfg.mpc.omega_bounds_radps[1]
        dyaw = float(np.arctan2(np.sin(yaw_goal - x[2]), np.cos(yaw_goal - x[2]))) if rate_radps is None else yaw_goal - x[2]
        dt, n = self.samples()
        steps = np.clip(rate * dt * np.arange(n), 0.0, abs(dyaw)) * np.sign(dyaw)
        poses = np.column_stack([np.full(n, x[0]), np.full(n, x[1]), x[2] + steps])
        return ReferenceTrajectory(t + dt * np.arange(n), poses)
