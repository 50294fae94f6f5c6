"""Score matrix M, distance matrix D and the selection argmax S = M ∘ D (paper eqs. 12–13).

M (rows × columns of the peacock library) in [0, 1]:
- 0 for an invalid trajectory: any sample whose footprint (a disc of the robot radius)
  touches a blocked column, or an end point in unknown space (TROT-Q counts it occupied);
- otherwise the traversability along it (a seen free sample counts 1, an unknown one
  `unknown_sample_weight`, as TROT-Q's 0.11 vs 0.09), times a clearance factor in
  [0.5, 1] and a dynamic-window factor: 0 if the velocity at the window time is not
  reachable from the current velocity within the acceleration limits, else in [0.5, 1],
  higher for smaller changes (DWA's kinodynamic term).
D = gain / max(e, floor) with e the end point's distance to the target beyond the
following distance (twice its shortfall when the end point is nearer than that).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msotq.config.planning import ScoringConfig
from msotq.planning.occupancy import BLOCKED, TRAV_UNKNOWN, TRAVERSABLE, TraversabilityGrid
from msotq.planning.peacock import PeacockLibrary, to_world


@dataclass(frozen=True)
class Scores:
    M: np.ndarray  # (R, C)
    D: np.ndarray  # (R, C)
    S: np.ndarray  # (R, C) = M ∘ D
    conservative: bool  # the map around the robot is (nearly) empty: slowest row only
    best: tuple[int, int] | None  # argmax S with ties toward straight; None if all zero


def footprint_ok(clearance_m: np.ndarray, classes: np.ndarray, robot_radius_m: float) -> np.ndarray:
    """A sample is collision-free when no blocked column lies within the robot's radius."""
    return (classes != BLOCKED) & (clearance_m >= robot_radius_m)


def score_matrix(lib: PeacockLibrary, grid: TraversabilityGrid, pose_xyyaw: np.ndarray,
                 velocity_now: np.ndarray, cfg: ScoringConfig, conservative: bool = False) -> np.ndarray:
    """M for the robot at pose (x, y, yaw) moving with body velocity (v, s, ω)."""
    world = to_world(lib.poses_body, pose_xyyaw)  # (R, C, K, 3)
    cls, clr = grid.lookup(world[..., :2])
    K = lib.poses_body.shape[2]
    k0 = int(np.floor(cfg.check_from_fraction * (K - 1)))
    safe = footprint_ok(clr[..., k0:], cls[..., k0:], cfg.robot_radius_m).all(axis=2)
    end_known = cls[..., -1] == TRAVERSABLE
    per_sample = np.where(cls == TRAVERSABLE, 1.0, np.where(cls == TRAV_UNKNOWN, cfg.unknown_sample_weight, 0.0))
    trav = per_sample.mean(axis=2)
    min_clr = np.min(clr, axis=2)
    span = max(cfg.clearance_good_m - cfg.robot_radius_m, 1e-6)
    clearance = 0.5 + 0.5 * np.clip((min_clr - cfg.robot_radius_m) / span, 0.0, 1.0)
    M = lib.valid & safe & (end_known | conservative)
    M = M * trav * clearance * dynamic_window_factor(lib, velocity_now, cfg)
    if conservative:
        slowest = np.argmin(lib.speeds_mps)
        M[np.arange(M.shape[0]) != slowest] = 0.0
    return M


def dynamic_window_factor(lib: PeacockLibrary, velocity_now: np.ndarray, cfg: ScoringConfig) -> np.ndarray:
    """DWA: is each trajectory's (v, ω) at the window time reachable from the current one?"""
    t = lib.t_s
    k = np.clip(np.argmin(np.abs(t - cfg.window_s), axis=2), 0, t.shape[2] - 1)
    u_w = np.take_along_axis(lib.inputs, k[..., None, None], axis=2)[..., 0, :]  # (R, C, 3)
    dv = np.abs(u_w[..., 0] - velocity_now[0]) / (cfg.max_accel_mps2 * cfg.window_s)
    dw = np.abs(u_w[..., 2] - velocity_now[2]) / (cfg.max_yaw_accel_radps2 * cfg.window_s)
    change = np.maximum(dv, dw)
    return np.where(change <= 1.0, 1.0 - 0.5 * change, 0.0)


def distance_matrix(lib: PeacockLibrary, pose_xyyaw: np.ndarray, target_xy: np.ndarray, cfg: ScoringConfig) -> np.ndarray:
    ends = to_world(lib.poses_body[:, :, -1], pose_xyyaw)[..., :2]
    d = np.linalg.norm(ends - np.asarray(target_xy)[None, None], axis=2)
    excess = d - cfg.following_distance_m
    e = np.where(excess >= 0, excess, -2.0 * excess)
    return cfg.distance_gain / np.maximum(e, cfg.distance_floor_m)


def select(S: np.ndarray, tie_tolerance: float, middle: tuple[int, int]) -> tuple[int, int] | None:
    """argmax S; scores within tie_tolerance (relative) of the best go to the one nearest
    the middle column (straight ahead), then the middle row."""
    s_max = float(S.max())
    if not s_max > 0.0:
        return None
    rows, cols = np.nonzero(S >= s_max * (1.0 - tie_tolerance))
    key = np.abs(cols - middle[1]) * S.shape[0] + np.abs(rows - middle[0])
    i = int(np.argmin(key))
    return int(rows[i]), int(cols[i])


def score(lib: PeacockLibrary, grid: TraversabilityGrid, pose_xyyaw: np.ndarray, velocity_now: np.ndarray,
          target_xy: np.ndarray, cfg: ScoringConfig) -> Scores:
    reach = float(np.max(np.linalg.norm(lib.poses_body[:, :, -1, :2], axis=2)))
    conservative = grid.known_fraction(pose_xyyaw[:2], reach) < cfg.known_fraction_min
    M = score_matrix(lib, grid, pose_xyyaw, velocity_now, cfg, conservative)
    D = distance_matrix(lib, pose_xyyaw, target_xy, cfg)
    S = M * D
    return Scores(M, D, S, conservative, select(S, cfg.tie_tolerance, lib.middle))
