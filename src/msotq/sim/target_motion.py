"""The Husky target's kinematic motion: A* routes between seeded free waypoints on the inflated grid,
pruned to line-of-sight legs and driven as a unicycle (gentle: cruise, brake, turn in place, stop).
"""

from __future__ import annotations

import heapq
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from msotq.config.sim import TargetConfig
from msotq.errors import SimError
from msotq.sim.world_spec import WorldSpec

TRAJ_DT_S = 0.01


# ---------------------------------------------------------------- grid planning

def world_to_cell(xy: np.ndarray, origin: np.ndarray, res_m: float) -> tuple[int, int]:
    j, i = np.floor((np.asarray(xy) - origin) / res_m).astype(int)
    return int(i), int(j)


def cell_to_world(ij: tuple[int, int], origin: np.ndarray, res_m: float) -> np.ndarray:
    return origin + (np.array([ij[1], ij[0]]) + 0.5) * res_m


def astar(occupied: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]] | None:
    """8-connected A* on a boolean grid (True = occupied); None if the goal is unreachable."""
    ny, nx = occupied.shape
    if occupied[start] or occupied[goal]:
        return None
    moves = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
             (-1, -1, 2**0.5), (-1, 1, 2**0.5), (1, -1, 2**0.5), (1, 1, 2**0.5)]
    gi, gj = goal

    def h(i: int, j: int) -> float:
        di, dj = abs(i - gi), abs(j - gj)
        return max(di, dj) + (2**0.5 - 1) * min(di, dj)

    g = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(h(*start), 0.0, start)]
    closed = set()
    while heap:
        _, gc, cur = heapq.heappop(heap)
        if cur in closed:
            continue
        if cur == goal:
            path = [cur]
            while cur in parent:
                cur = parent[cur]
                path.append(cur)
            return path[::-1]
        closed.add(cur)
        ci, cj = cur
        for di, dj, cost in moves:
            ni, nj = ci + di, cj + dj
            if not (0 <= ni < ny and 0 <= nj < nx) or occupied[ni, nj]:
                continue
            # No corner cutting: a diagonal move needs both side cells free.
            if di and dj and (occupied[ci + di, cj] or occupied[ci, cj + dj]):
                continue
            ng = gc + cost
            if ng < g.get((ni, nj), np.inf):
                g[(ni, nj)] = ng
                parent[(ni, nj)] = cur
                heapq.heappush(heap, (ng + h(ni, nj), ng, (ni, nj)))
    return None


def segment_free(occupied: np.ndarray, origin: np.ndarray, res_m: float, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the straight segment a-b crosses only free cells (sampled at a quarter cell)."""
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / (res_m / 4))) + 1)
    pts = a + (b - a) * np.linspace(0, 1, n)[:, None]
    ij = np.floor((pts - origin) / res_m).astype(int)
    ny, nx = occupied.shape
    if np.any(ij < 0) or np.any(ij[:, 0] >= nx) or np.any(ij[:, 1] >= ny):
        return False
    return not bool(occupied[ij[:, 1], ij[:, 0]].any())


def prune_path(occupied: np.ndarray, origin: np.ndarray, res_m: float, pts: np.ndarray) -> np.ndarray:
    """Keep only the corners needed for line of sight (greedy string pulling)."""
    out = [pts[0]]
    i = 0
    while i < len(pts) - 1:
        j = len(pts) - 1
        while j > i + 1 and not segment_free(occupied, origin, res_m, pts[i], pts[j]):
            j -= 1
        out.append(pts[j])
        i = j
    return np.array(out)


def keep_out_grid(spec: WorldSpec, res_m: float, inflation_m: float,
                  discs_m: Sequence[tuple[np.ndarray, float]] = ()) -> tuple[np.ndarray, np.ndarray]:
    """The inflated occupancy grid and its origin, with the discs ((x, y), radius) marked occupied too."""
    occ, origin = spec.occupancy_grid(res_m, inflation_m)
    if not discs_m:
        return occ, origin
    occ = occ.copy()
    c = origin[0] + (np.arange(occ.shape[1]) + 0.5) * res_m
    X, Y = np.meshgrid(c, origin[1] + (np.arange(occ.shape[0]) + 0.5) * res_m)
    for xy, r in discs_m:
        occ |= np.hypot(X - xy[0], Y - xy[1]) < r
    return occ, origin


def plan_route(spec: WorldSpec, waypoints_m: np.ndarray, res_m: float, inflation_m: float,
               keep_out_m: Sequence[tuple[np.ndarray, float]] = ()) -> np.ndarray:
    """A polyline (N, 2) through the waypoints around the inflated obstacles and the `keep_out_m` discs
    ((x, y), radius); unreachable waypoints are skipped."""
    occ, origin = keep_out_grid(spec, res_m, inflation_m, keep_out_m)
    route = [np.asarray(waypoints_m[0], float)]
    for wp in waypoints_m[1:]:
        cells = astar(occ, world_to_cell(route[-1], origin, res_m), world_to_cell(wp, origin, res_m))
        if cells is None or len(cells) < 2:
            continue
        pts = np.array([cell_to_world(c, origin, res_m) for c in cells])
        pts[0], pts[-1] = route[-1], wp
        route += list(prune_path(occ, origin, res_m, pts)[1:])
    return np.array(route)


# ---------------------------------------------------------------- timed trajectory

@dataclass(frozen=True)
class TimedPath:
    """A planar trajectory sampled every TRAJ_DT_S: time, x, y, yaw, forward speed, arc length."""

    t_s: np.ndarray
    xy_m: np.ndarray
    yaw_rad: np.ndarray  # unwrapped
    v_mps: np.ndarray
    s_m: np.ndarray

    def at(self, t_s: float) -> tuple[float, float, float]:
        """(x, y, yaw) at `t_s` (held at the ends)."""
        x = float(np.interp(t_s, self.t_s, self.xy_m[:, 0]))
        y = float(np.interp(t_s, self.t_s, self.xy_m[:, 1]))
        yaw = float(np.interp(t_s, self.t_s, self.yaw_rad))
        return x, y, yaw

    def arc_length_at(self, t_s: float) -> float:
        return float(np.interp(t_s, self.t_s, self.s_m))

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])


@dataclass(frozen=True)
class DriveLimits:
    """How a unicycle drives a polyline: cruise speed range (drawn per leg), limits and stops."""

    speed_range_mps: tuple[float, float]
    max_accel_mps2: float
    max_yaw_rate_radps: float
    stop_probability: float
    stop_duration_s: tuple[float, float]

    @staticmethod
    def of_target(cfg: TargetConfig) -> "DriveLimits":
        return DriveLimits((min(0.3, cfg.max_speed_mps), cfg.max_speed_mps), cfg.max_accel_mps2,
                           cfg.max_yaw_rate_radps, cfg.stop_probability, cfg.stop_duration_s)


def drive_polyline(route: np.ndarray, yaw0_rad: float, cfg: TargetConfig | DriveLimits, rng: np.random.Generator,
                   horizon_s: float) -> TimedPath:
    """Drive the route as a unicycle: turn in place at corners, straight legs with a trapezoidal
    speed profile (cruise speed drawn per leg), random stops at corners, until `horizon_s`."""
    lim = cfg if isinstance(cfg, DriveLimits) else DriveLimits.of_target(cfg)
    dt = TRAJ_DT_S
    ts, xs, ys, yaws, vs = [0.0], [route[0][0]], [route[0][1]], [yaw0_rad], [0.0]
    yaw = yaw0_rad

    def push(x: float, y: float, th: float, v: float) -> None:
        ts.append(ts[-1] + dt)
        xs.append(x)
        ys.append(y)
        yaws.append(th)
        vs.append(v)

    for k in range(1, len(route)):
        if ts[-1] >= horizon_s:
            break
        p0, p1 = np.array([xs[-1], ys[-1]]), np.asarray(route[k], float)
        d = p1 - p0
        length = float(np.linalg.norm(d))
        if length < 1e-3:
            continue
        heading = float(np.arctan2(d[1], d[0]))
        dyaw = (heading - yaw + np.pi) % (2 * np.pi) - np.pi
        if rng.random() < lim.stop_probability:
            for _ in range(int(rng.uniform(*lim.stop_duration_s) / dt)):
                push(xs[-1], ys[-1], yaw, 0.0)
        n_turn = int(np.ceil(abs(dyaw) / (lim.max_yaw_rate_radps * dt)))
        for i in range(1, n_turn + 1):
            push(xs[-1], ys[-1], yaw + dyaw * i / n_turn, 0.0)
        yaw += dyaw
        cruise = float(rng.uniform(*lim.speed_range_mps))
        s, v = 0.0, 0.0
        u = d / length
        a_max = lim.max_accel_mps2
        while s < length - 1e-6:
            remaining = length - s
            v_brake = np.sqrt(2 * a_max * remaining)
            v = min(cruise, v + a_max * dt, v_brake)
            v = max(v, min(a_max * dt, cruise))  # never stall short of the corner
            s = min(length, s + v * dt)
            push(*(p0 + u * s), yaw, v)
    return timed_path(np.array(ts), np.column_stack([xs, ys]), yaws, vs, horizon_s)


def timed_path(t: np.ndarray, xy: np.ndarray, yaws: list[float], vs: list[float], horizon_s: float) -> TimedPath:
    """The TimedPath of samples every TRAJ_DT_S, held at its end until `horizon_s` if it ends before."""
    dt = TRAJ_DT_S
    yaws, vs = list(yaws), list(vs)
    if t[-1] < horizon_s:  # the route ended: wait at its end
        n_more = int(np.ceil((horizon_s - t[-1]) / dt)) + 1
        t = np.concatenate([t, t[-1] + dt * np.arange(1, n_more + 1)])
        xy = np.vstack([xy, np.repeat(xy[-1:], n_more, axis=0)])
        yaws += [yaws[-1]] * n_more
        vs += [0.0] * n_more
    s_m = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    return TimedPath(t, xy, np.array(yaws), np.array(vs), s_m)


def target_path(spec: WorldSpec, cfg: TargetConfig, rng: np.random.Generator, horizon_s: float) -> tuple[TimedPath, np.ndarray]:
    """The Husky's timed trajectory from its start pose and its route polyline, through
    `cfg.scripted_waypoints_m` or else enough seeded free points to cover the horizon at full speed."""
    start = np.array(spec.husky_start_xyyaw[:2])
    if cfg.scripted_waypoints_m:
        wps = np.vstack([start, np.array(cfg.scripted_waypoints_m, float)])
        bad = ~spec.is_free(wps[1:], cfg.inflation_m)
        if bad.any():
            raise SimError(f"sim.target.scripted_waypoints_m: waypoint {int(np.argmax(bad))} "
                           f"{wps[1:][bad][0].tolist()} is not free of obstacles (clearance {cfg.inflation_m} m)")
    else:
        top_mps = cfg.fast_speed_mps[1] if cfg.profile == "fast" else cfg.max_speed_mps
        n = max(cfg.route_waypoints, int(horizon_s * top_mps / 6.0) + 2)
        # Clearance a little above the inflation so that each waypoint's cell is free on the grid.
        wps = np.vstack([start, spec.sample_free_points(n, rng, cfg.inflation_m + cfg.grid_resolution_m)])
    if cfg.profile == "fast":
        return fast_target_path(spec, cfg, wps, rng, horizon_s)
    route = plan_route(spec, wps, cfg.grid_resolution_m, cfg.inflation_m)
    if len(route) < 2:
        raise SimError(f"world '{spec.scenario}' seed {spec.seed}: no route for the target from {start.tolist()}")
    return drive_polyline(route, spec.husky_start_xyyaw[2], cfg, rng, horizon_s), route


# ---------------------------------------------------------------- the fast profile

_FAST_DS_M = 0.02  # arc-length step of the smoothed route


def hidden_waypoints(spec: WorldSpec, wps: np.ndarray, clearance_m: float, probability: float,
                     rng: np.random.Generator) -> np.ndarray:
    """The waypoints with some (each with `probability`) moved behind a block or inner wall, seen from
    the waypoint before it, where that spot is free by `clearance_m`."""
    a = spec.arena_size_m / 2 - 1.0
    covers = [b for b in spec.boxes if b.kind == "block" or max(abs(b.center_m[0]), abs(b.center_m[1])) < a]
    out = np.array(wps, float)
    for k in range(1, len(out)):
        if not covers or rng.random() >= probability:
            continue
        b = covers[int(rng.integers(len(covers)))]
        c = np.array(b.center_m[:2])
        away = c - out[k - 1]
        if np.linalg.norm(away) < 1e-6:
            continue
        spot = c + away / np.linalg.norm(away) * (np.hypot(*b.half_extents_m[:2]) + clearance_m + 0.2)
        if spec.is_free(spot[None], clearance_m)[0]:
            out[k] = spot
    return out


def onward_waypoints(start: np.ndarray, yaw0_rad: float, pool: np.ndarray, n: int,
                     max_turn_rad: float = 1.6, min_leg_m: float = 3.0) -> np.ndarray:
    """`n` waypoints after `start` from `pool`, each the first turning less than `max_turn_rad` from the
    last leg and `min_leg_m` away (else the first left): a route that drives on, not back."""
    out, heading, left = [np.asarray(start, float)], yaw0_rad, list(pool)
    while len(out) <= n and left:
        pick = 0
        for i, q in enumerate(left):
            d = q - out[-1]
            turn = abs((np.arctan2(d[1], d[0]) - heading + np.pi) % (2 * np.pi) - np.pi)
            if turn < max_turn_rad and np.hypot(*d) >= min_leg_m:
                pick = i
                break
        q = left.pop(pick)
        heading = float(np.arctan2(*(q - out[-1])[::-1]))
        out.append(q)
    return np.array(out)


def fillet_route(route: np.ndarray, occ: np.ndarray, origin: np.ndarray, res_m: float,
                 max_radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The route with each corner rounded by the widest arc (radius up to `max_radius_m`) whose points
    stay on free cells: points (M, 2) every _FAST_DS_M and the path's curvature there (M,), 1/m."""
    pts: list[np.ndarray] = [route[0]]
    kappa: list[float] = [0.0]

    def line_to(p: np.ndarray) -> None:
        a = pts[-1]
        n = int(np.ceil(np.linalg.norm(p - a) / _FAST_DS_M))
        pts.extend(a + (p - a) * (np.arange(1, n + 1) / n)[:, None])
        kappa.extend([0.0] * n)

    for k in range(1, len(route) - 1):
        a, b, c = route[k - 1], route[k], route[k + 1]
        u0, u1 = (b - a) / np.linalg.norm(b - a), (c - b) / np.linalg.norm(c - b)
        turn = float(np.arctan2(u0[0] * u1[1] - u0[1] * u1[0], u0 @ u1))
        if abs(turn) < 1e-3:
            line_to(b)
            continue
        half = np.tan(abs(turn) / 2)
        t = min(np.linalg.norm(b - pts[-1]), 0.5 * np.linalg.norm(c - b), max_radius_m * half)
        while True:  # the widest free arc, down to a 5 cm corner
            p0, r = b - u0 * t, t / half
            normal = np.array([-u0[1], u0[0]]) * np.sign(turn)
            centre = p0 + normal * r
            n = max(2, int(np.ceil(r * abs(turn) / _FAST_DS_M)))
            phi = np.linspace(0.0, turn, n + 1)[1:]
            start = p0 - centre
            cs, sn = np.cos(phi), np.sin(phi)
            arc = centre + np.column_stack([start[0] * cs - start[1] * sn, start[0] * sn + start[1] * cs])
            if t <= 0.05 or segment_free_points(occ, origin, res_m, arc):
                break
            t *= 0.7
        line_to(p0)
        pts.extend(arc)
        kappa.extend([1.0 / r] * len(arc))
    line_to(route[-1])
    return np.array(pts), np.array(kappa)


def segment_free_points(occ: np.ndarray, origin: np.ndarray, res_m: float, pts: np.ndarray) -> bool:
    """Whether every point (N, 2) lies on a free cell inside the grid."""
    ij = np.floor((pts - origin) / res_m).astype(int)
    ny, nx = occ.shape
    if np.any(ij < 0) or np.any(ij[:, 0] >= nx) or np.any(ij[:, 1] >= ny):
        return False
    return not bool(occ[ij[:, 1], ij[:, 0]].any())


def drive_smooth(pts: np.ndarray, kappa: np.ndarray, leg_speed_mps: np.ndarray, yaw0_rad: float,
                 cfg: TargetConfig, horizon_s: float) -> TimedPath:
    """Drive the smoothed route under the leg's cruise speed, the lateral-acceleration and yaw-rate caps
    and the acceleration limit; a turn in place only at the start, toward the first heading."""
    ds = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    with np.errstate(divide="ignore"):
        v_cap = np.minimum.reduce([leg_speed_mps, np.sqrt(cfg.fast_lateral_accel_mps2 / kappa),
                                   cfg.max_yaw_rate_radps / kappa])
    v_cap[0] = v_cap[-1] = 0.0
    a = cfg.max_accel_mps2
    for i in range(1, len(v_cap)):  # accelerate forward, brake backward
        v_cap[i] = min(v_cap[i], np.sqrt(v_cap[i - 1] ** 2 + 2 * a * ds[i - 1]))
    for i in range(len(v_cap) - 2, -1, -1):
        v_cap[i] = min(v_cap[i], np.sqrt(v_cap[i + 1] ** 2 + 2 * a * ds[i]))
    v_mid = np.maximum((v_cap[1:] + v_cap[:-1]) / 2, 1e-3)
    heading = np.unwrap(np.arctan2(*np.diff(pts, axis=0).T[::-1]))
    # A segment takes its length at speed, or the turn onto it at the yaw rate limit if longer (a sharp
    # corner, or a reversal, turns nearly in place).
    turn_s = np.abs(np.diff(heading, prepend=heading[0])) / cfg.max_yaw_rate_radps
    t_pts = np.concatenate([[0.0], np.cumsum(np.maximum(ds / v_mid, turn_s))])
    heading = np.concatenate([heading[:1], heading])
    dyaw = (heading[0] - yaw0_rad + np.pi) % (2 * np.pi) - np.pi
    t_turn = abs(dyaw) / cfg.max_yaw_rate_radps
    heading += (yaw0_rad + dyaw) - heading[0]
    t = np.arange(0.0, min(horizon_s + TRAJ_DT_S, t_turn + t_pts[-1]), TRAJ_DT_S)
    tr = np.clip(t - t_turn, 0.0, None)
    xy = np.column_stack([np.interp(tr, t_pts, pts[:, 0]), np.interp(tr, t_pts, pts[:, 1])])
    yaw = np.where(t < t_turn, yaw0_rad + dyaw * t / max(t_turn, 1e-9), np.interp(tr, t_pts, heading))
    v = np.interp(tr, t_pts, v_cap) * (t >= t_turn)
    return timed_path(t, xy, list(yaw), list(v), horizon_s)


def fast_target_path(spec: WorldSpec, cfg: TargetConfig, wps: np.ndarray, rng: np.random.Generator,
                     horizon_s: float) -> tuple[TimedPath, np.ndarray]:
    """The fast profile: waypoints partly behind cover, an A* route with extra clearance whose corners
    are rounded within the planner's inflation, driven with curvature-limited speed and no stops."""
    res, infl = cfg.grid_resolution_m, cfg.inflation_m
    if not cfg.scripted_waypoints_m:
        pool = np.vstack([wps[1:], spec.sample_free_points(2 * len(wps), rng, infl + res)])
        wps = onward_waypoints(wps[0], spec.husky_start_xyyaw[2], pool, len(wps) - 1)
        wps = hidden_waypoints(spec, wps, infl + cfg.fast_corner_margin_m + res, cfg.fast_hide_probability, rng)
    route = plan_route(spec, wps, res, infl + cfg.fast_corner_margin_m)
    if len(route) < 3:  # the extra clearance closed every passage
        route = plan_route(spec, wps, res, infl)
    if len(route) < 2:
        raise SimError(f"world '{spec.scenario}' seed {spec.seed}: no route for the target from {wps[0].tolist()}")
    occ, origin = spec.occupancy_grid(res, infl)
    v_top = cfg.fast_speed_mps[1]
    pts, kappa = fillet_route(route, occ, origin, res, v_top**2 / cfg.fast_lateral_accel_mps2)
    # A cruise speed per leg of the planned route, drawn in order, held along the leg's points.
    cruise = rng.uniform(*cfg.fast_speed_mps, size=len(route))
    s_pts = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    s_route = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))])
    leg = np.clip(np.searchsorted(s_route, s_pts * s_route[-1] / max(s_pts[-1], 1e-9), side="right") - 1,
                  0, len(route) - 1)
    return drive_smooth(pts, kappa, cruise[leg], spec.husky_start_xyyaw[2], cfg, horizon_s), route


class TargetMotion:
    """Sets the Husky's pose (and wheel angles) from its timed trajectory, on its own clock that
    waits while the A1 is within `yield_distance_m` (docs/decisions/sim-target-yields.md)."""

    def __init__(self, path: TimedPath, route: np.ndarray, base_height_m: float, wheel_radius_m: float = 0.165,
                 yield_distance_m: float = 0.0) -> None:
        self.path = path
        self.route = route
        self.base_height_m = base_height_m
        self.wheel_radius_m = wheel_radius_m
        self.yield_distance_m = yield_distance_m
        self.clock_s = 0.0
        self.yielded_s = 0.0  # simulated time spent waiting for the A1
        self._at = path.at  # (x, y, yaw) at a route time
        self.waiting = False  # whether the last step was waited out
        self.blocked_by = -1  # which of the `others` it waited for

    def advance(self, dt_s: float, a1_xy_m: np.ndarray | None = None) -> None:
        """Move the route clock on by `dt_s`, unless that step closes in on (or turns beside)
        an A1 within the yield distance."""
        others = [(a1_xy_m, self.yield_distance_m)] if a1_xy_m is not None and self.yield_distance_m > 0.0 else []
        self.advance_among(dt_s, others)

    def advance_among(self, dt_s: float, others: Sequence[tuple[np.ndarray, float]]) -> None:
        """Move the route clock on by `dt_s`, unless that step closes in on (or turns beside) one of
        the `others` ((x, y), distance to keep): then `blocked_by` is its index (else -1)."""
        nxt = self.clock_s + dt_s
        self.blocked_by = self._blocker(nxt, others) if others else -1
        self.waiting = self.blocked_by >= 0
        if self.waiting:
            self.yielded_s += dt_s
        else:
            self.clock_s = nxt

    def retreat(self, dt_s: float, others: Sequence[tuple[np.ndarray, float]]) -> None:
        """Move the route clock back by `dt_s` (not before 0), unless that step closes in on one of `others`."""
        prev = max(0.0, self.clock_s - dt_s)
        self.blocked_by = self._blocker(prev, others) if others else -1
        self.waiting = True
        self.yielded_s += dt_s
        if self.blocked_by < 0:
            self.clock_s = prev

    def _blocker(self, t1_s: float, others: Sequence[tuple[np.ndarray, float]]) -> int:
        """The first of `others` that the step from now to `t1_s` closes in on within its distance, or -1."""
        x0, y0, yaw0 = self._at(self.clock_s)
        x1, y1, yaw1 = self._at(t1_s)
        moving = abs(x1 - x0) + abs(y1 - y0) > 1e-9 or abs(yaw1 - yaw0) > 1e-9
        for k, (xy, keep_m) in enumerate(others):
            d0 = float(np.hypot(x0 - xy[0], y0 - xy[1]))
            d1 = float(np.hypot(x1 - xy[0], y1 - xy[1]))
            # A turn in place keeps d constant but sweeps the Husky's corners (0.6 m from its
            # centre): inside the yield distance only a step that opens the gap is taken.
            if min(d0, d1) < keep_m and moving and d1 <= d0 + 1e-6:
                return k
        return -1

    def pose(self, t_s: float | None = None) -> np.ndarray:
        """T_world_target (4x4) at route time `t_s` (default: now, `clock_s`)."""
        x, y, yaw = self.path.at(self.clock_s if t_s is None else t_s)
        c, s = np.cos(yaw), np.sin(yaw)
        T = np.eye(4)
        T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        T[:3, 3] = [x, y, self.base_height_m]
        return T

    def apply(self, client: int, body_id: int, wheel_ids: tuple[int, ...], t_s: float | None = None) -> None:
        """Put the Husky where it is at route time `t_s` (default: now, `clock_s`)."""
        import pybullet as pb

        t_s = self.clock_s if t_s is None else t_s
        x, y, yaw = self.path.at(t_s)
        pb.resetBasePositionAndOrientation(body_id, [x, y, self.base_height_m],
                                           pb.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=client)
        pb.resetBaseVelocity(body_id, [0, 0, 0], [0, 0, 0], physicsClientId=client)
        angle = self.path.arc_length_at(t_s) / self.wheel_radius_m
        for j in wheel_ids:
            pb.resetJointState(body_id, j, angle, 0.0, physicsClientId=client)
