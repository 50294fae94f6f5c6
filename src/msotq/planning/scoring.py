"""Score matrix M, distance matrix D and the selection argmax S = M ∘ D (paper eqs. 12–13).

M in [0, 1] is 0 where a footprint touches a blocked column or the robot cannot stop before unseen
space, else traversability (`unknown_sample_weight`, `unknown_end_weight`) × clearance × a
dynamic-window factor. D = gain / max(e, floor), e the end's distance beyond the following distance
to the target's predicted position, times our view factor for ends facing the target.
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


# Pose-independent quantities of a read-only library, once per library and config value; keyed by
# id(library), with the library held so that its id is not reused while the entry lives.
_LIB_CACHE: dict[int, tuple[PeacockLibrary, dict]] = {}


def _lib_constant(lib: PeacockLibrary, key: tuple, make):
    """make() for this library and key, computed once when the library's arrays are read-only
    (as `PeacockLibrary.from_config` leaves them); recomputed every call otherwise."""
    arrays = (lib.t_s, lib.poses_body, lib.inputs, lib.speeds_mps, lib.valid, lib.lateral_mps, lib.arc_m)
    if any(a is not None and (not isinstance(a, np.ndarray) or a.flags.writeable) for a in arrays):
        return make()
    entry = _LIB_CACHE.get(id(lib))
    if entry is None or entry[0] is not lib:
        if len(_LIB_CACHE) >= 16:
            _LIB_CACHE.clear()
        entry = _LIB_CACHE[id(lib)] = (lib, {})
    values = entry[1]
    if key not in values:
        if len(values) >= 64:  # (a key that never compares equal, NaN, must not grow it)
            values.clear()
        v = make()
        if isinstance(v, np.ndarray):
            v.setflags(write=False)
        values[key] = v
    return values[key]


def score_matrix(lib: PeacockLibrary, grid: TraversabilityGrid, pose_xyyaw: np.ndarray,
                 velocity_now: np.ndarray, cfg: ScoringConfig, conservative: bool = False) -> np.ndarray:
    """M for the robot at pose (x, y, yaw) moving with body velocity (v, s, ω)."""
    world = to_world(lib.poses_body, pose_xyyaw)  # (R, C, K, 3)
    # One cell-index computation for the classes, clearances and body bands of the samples
    # (the body band only matters for unknown_stop_ok, which a conservative M does not use).
    cls, clr, body_free = grid.lookup_xy(world[..., 0], world[..., 1], body_free=not conservative)
    K = lib.poses_body.shape[2]
    k0 = int(np.floor(cfg.check_from_fraction * (K - 1)))
    safe = footprint_ok(clr[..., k0:], cls[..., k0:], cfg.robot_radius_m).all(axis=2)
    body_safe, body_min_clr = body_discs_ok(grid, world, pose_xyyaw, cfg, k0)
    M = lib.valid & safe & body_safe
    if not conservative:  # (conservative | unknown_stop_ok(...)) is all True otherwise
        M = M & _unknown_stop_ok(lib, cls, body_free, cfg)
    per_sample = np.where(cls == TRAVERSABLE, 1.0, np.where(cls == TRAV_UNKNOWN, cfg.unknown_sample_weight, 0.0))
    trav = per_sample.mean(axis=2)
    end_factor = np.where(cls[..., -1] == TRAVERSABLE, 1.0, cfg.unknown_end_weight)
    min_clr = np.minimum(np.min(clr, axis=2), body_min_clr)
    span = max(cfg.clearance_good_m - cfg.robot_radius_m, 1e-6)
    clearance = 0.5 + 0.5 * np.clip((min_clr - cfg.robot_radius_m) / span, 0.0, 1.0)
    M = M * trav * end_factor * clearance * dynamic_window_factor(lib, velocity_now, cfg)
    if lib.lateral_mps is not None:  # the trot side-steps less precisely than it walks forward
        w = cfg.lateral_row_weight
        M = M * _lib_constant(lib, ("lateral_weight", w), lambda: np.where(lib.lateral_mps != 0.0, w, 1.0)[:, None])
    if conservative:
        slowest = np.argmin(lib.speeds_mps)
        M[np.arange(M.shape[0]) != slowest] = 0.0
    return M


def body_discs_ok(grid: TraversabilityGrid, world: np.ndarray, pose_xyyaw: np.ndarray, cfg: ScoringConfig,
                  k0: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(R, C) whether the discs at `footprint_offsets_m` along each sample's body axis keep robot_radius_m
    (or their current clearance, if nearer) from blocked columns, and (R, C) their least clearance."""
    ok = np.ones(world.shape[:2], dtype=bool)
    least = np.full(world.shape[:2], np.inf)
    if not cfg.footprint_offsets_m:
        return ok, least
    yaw0 = float(pose_xyyaw[2])
    # The body axis of every sample and of the current pose, once for all the discs.
    cos_yaw, sin_yaw = np.cos(world[..., 2]), np.sin(world[..., 2])
    cos0, sin0 = np.cos(yaw0), np.sin(yaw0)
    x, y = world[..., 0], world[..., 1]
    px, py = pose_xyyaw[0], pose_xyyaw[1]
    for off in cfg.footprint_offsets_m:
        _, clr, _ = grid.lookup_xy(x + off * cos_yaw, y + off * sin_yaw, classes=False)
        clr_now = grid.clearance_at_point(px + off * cos0, py + off * sin0)
        need = min(cfg.robot_radius_m, clr_now - 1e-6)
        ok &= (clr[..., k0:] >= need).all(axis=2)
        least = np.minimum(least, clr.min(axis=2))
    return ok, least


def unknown_stop_ok(lib: PeacockLibrary, grid: TraversabilityGrid, world: np.ndarray, cls: np.ndarray,
                    cfg: ScoringConfig) -> np.ndarray:
    """(R, C): can the robot stop before the first sample whose body band is unseen? Samples in the blind
    radius, and unknown columns whose body band was seen free, do not count."""
    return _unknown_stop_ok(lib, cls, grid.body_free_at(world[..., :2]), cfg)


def _unknown_stop_ok(lib: PeacockLibrary, cls: np.ndarray, body_free: np.ndarray, cfg: ScoringConfig) -> np.ndarray:
    """`unknown_stop_ok` given the samples' body_free_at."""
    unseen = (cls == TRAV_UNKNOWN) & ~body_free
    if lib.arc_m is None:
        return ~unseen.any(axis=2)
    blind = cfg.sensor_blind_radius_m
    unseen &= _lib_constant(lib, ("beyond_blind", blind), lambda: lib.arc_m > blind)
    first_unseen_m = np.where(unseen, lib.arc_m, np.inf).min(axis=2)
    stop_key = ("stop_m", cfg.reaction_time_s, cfg.max_accel_mps2, cfg.unknown_stop_margin_m)
    return first_unseen_m >= _lib_constant(lib, stop_key, lambda: _stop_distance_m(lib, cfg))


def _stop_distance_m(lib: PeacockLibrary, cfg: ScoringConfig) -> np.ndarray:
    speed = np.max(np.hypot(lib.inputs[..., 0], lib.inputs[..., 1]), axis=2)
    return speed * cfg.reaction_time_s + speed**2 / (2.0 * cfg.max_accel_mps2) + cfg.unknown_stop_margin_m


def dynamic_window_factor(lib: PeacockLibrary, velocity_now: np.ndarray, cfg: ScoringConfig) -> np.ndarray:
    """DWA: is each trajectory's (v, s, ω) at the window time reachable from the current one?"""
    u_w = _lib_constant(lib, ("window_inputs", cfg.window_s), lambda: _window_inputs(lib, cfg.window_s))  # (R, C, 3)
    dv = np.abs(u_w[..., 0] - velocity_now[0]) / (cfg.max_accel_mps2 * cfg.window_s)
    ds = np.abs(u_w[..., 1] - velocity_now[1]) / (cfg.max_accel_mps2 * cfg.window_s)
    dw = np.abs(u_w[..., 2] - velocity_now[2]) / (cfg.max_yaw_accel_radps2 * cfg.window_s)
    change = np.maximum(np.maximum(dv, ds), dw)
    return np.where(change <= 1.0, 1.0 - cfg.window_change_penalty * change, 0.0)


def _window_inputs(lib: PeacockLibrary, window_s: float) -> np.ndarray:
    """(R, C, 3): each trajectory's input at the sample nearest window_s."""
    t = lib.t_s
    k = np.clip(np.argmin(np.abs(t - window_s), axis=2), 0, t.shape[2] - 1)
    return np.take_along_axis(lib.inputs, k[..., None, None], axis=2)[..., 0, :]


def predicted_target(lib: PeacockLibrary, target_xy: np.ndarray, target_velocity_xy: np.ndarray | None,
                     cfg: ScoringConfig) -> np.ndarray:
    """(R, C, 2): where the target will be when each trajectory ends (constant velocity,
    at most target_prediction_s ahead; a velocity above the cap is not trusted)."""
    goal = np.broadcast_to(np.asarray(target_xy, dtype=np.float64)[:2], lib.shape + (2,))
    if target_velocity_xy is None:
        return goal
    vel = np.asarray(target_velocity_xy, dtype=np.float64)[:2]
    if not np.all(np.isfinite(vel)) or np.linalg.norm(vel) > cfg.target_speed_cap_mps:
        return goal
    t_pred = cfg.target_prediction_s
    t_end = _lib_constant(lib, ("t_end", t_pred), lambda: np.minimum(lib.t_s[..., -1], t_pred)[..., None])
    return goal + t_end * vel


def distance_matrix(lib: PeacockLibrary, pose_xyyaw: np.ndarray, target_xy: np.ndarray, cfg: ScoringConfig,
                    target_velocity_xy: np.ndarray | None = None) -> np.ndarray:
    ends = to_world(lib.poses_body[:, :, -1], pose_xyyaw)
    goal = predicted_target(lib, target_xy, target_velocity_xy, cfg)
    d = np.linalg.norm(ends[..., :2] - goal, axis=2)
    excess = d - cfg.following_distance_m
    e = np.where(excess >= 0, excess, -2.0 * excess)
    return cfg.distance_gain / np.maximum(e, cfg.distance_floor_m) ** cfg.distance_exponent * view_factor(ends, goal, cfg)


def view_factor(ends_xyyaw: np.ndarray, goal_xy: np.ndarray, cfg: ScoringConfig) -> np.ndarray:
    """Our addition to D: 1 where the target lies within view_half_angle_deg of the end heading, falling
    linearly to view_min_factor at 90°, since the ±43° camera is the only way to keep the track."""
    bearing = np.arctan2(goal_xy[..., 1] - ends_xyyaw[..., 1], goal_xy[..., 0] - ends_xyyaw[..., 0])
    off = np.abs(np.arctan2(np.sin(bearing - ends_xyyaw[..., 2]), np.cos(bearing - ends_xyyaw[..., 2])))
    a0, a1 = np.deg2rad(cfg.view_half_angle_deg), 0.5 * np.pi
    frac = np.clip((off - a0) / max(a1 - a0, 1e-9), 0.0, 1.0)
    return 1.0 - (1.0 - cfg.view_min_factor) * frac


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
          target_xy: np.ndarray, cfg: ScoringConfig, target_velocity_xy: np.ndarray | None = None,
          max_row_speed_mps: float | None = None) -> Scores:
    """S = M ∘ D and its argmax; rows faster than `max_row_speed_mps` (if given) get M = 0."""
    reach = _lib_constant(lib, ("reach",), lambda: float(np.max(np.linalg.norm(lib.poses_body[:, :, -1, :2], axis=2))))
    conservative = grid.known_fraction(pose_xyyaw[:2], reach) < cfg.known_fraction_min
    M = score_matrix(lib, grid, pose_xyyaw, velocity_now, cfg, conservative)
    if max_row_speed_mps is not None:
        M = np.where((lib.speeds_mps <= max_row_speed_mps + 1e-9)[:, None], M, 0.0)
    D = distance_matrix(lib, pose_xyyaw, target_xy, cfg, target_velocity_xy)
    S = M * D
    return Scores(M, D, S, conservative, select(S, cfg.tie_tolerance, lib.middle))
