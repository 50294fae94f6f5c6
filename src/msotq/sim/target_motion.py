"""The Husky target's kinematic motion: A* routes between seeded free waypoints on the inflated grid,
pruned to line-of-sight legs and driven as a unicycle (cruise, brake, turn in place, stop).
"""

from __future__ import annotations

import heapq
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


def plan_route(spec: WorldSpec, waypoints_m: np.ndarray, res_m: float, inflation_m: float) -> np.ndarray:
    """A polyline (N, 2) through the waypoints around the inflated obstacles; unreachable
    waypoints are skipped."""
    occ, origin = spec.occupancy_grid(res_m, inflation_m)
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


def drive_polyline(route: np.ndarray, yaw0_rad: float, cfg: TargetConfig, rng: np.random.Generator,
                   horizon_s: float) -> TimedPath:
    """Drive the route as a unicycle: turn in place at corners, straight legs with a trapezoidal
    speed profile (cruise speed drawn per leg), random stops at corners, until `horizon_s`."""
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
        if rng.random() < cfg.stop_probability:
            for _ in range(int(rng.uniform(*cfg.stop_duration_s) / dt)):
                push(xs[-1], ys[-1], yaw, 0.0)
        n_turn = int(np.ceil(abs(dyaw) / (cfg.max_yaw_rate_radps * dt)))
        for i in range(1, n_turn + 1):
            push(xs[-1], ys[-1], yaw + dyaw * i / n_turn, 0.0)
        yaw += dyaw
        cruise = float(rng.uniform(min(0.3, cfg.max_speed_mps), cfg.max_speed_mps))
        s, v = 0.0, 0.0
        u = d / length
        while s < length - 1e-6:
            remaining = length - s
            v_brake = np.sqrt(2 * cfg.max_accel_mps2 * remaining)
            v = min(cruise, v + cfg.max_accel_mps2 * dt, v_brake)
            v = max(v, min(cfg.max_accel_mps2 * dt, cruise))  # never stall short of the corner
            s = min(length, s + v * dt)
            push(*(p0 + u * s), yaw, v)
    t = np.array(ts)
    xy = np.column_stack([xs, ys])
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
        n = max(cfg.route_waypoints, int(horizon_s * cfg.max_speed_mps / 6.0) + 2)
        # Clearance a little above the inflation so that each waypoint's cell is free on the grid.
        wps = np.vstack([start, spec.sample_free_points(n, rng, cfg.inflation_m + cfg.grid_resolution_m)])
    route = plan_route(spec, wps, cfg.grid_resolution_m, cfg.inflation_m)
    if len(route) < 2:
        raise SimError(f"world '{spec.scenario}' seed {spec.seed}: no route for the target from {start.tolist()}")
    return drive_polyline(route, spec.husky_start_xyyaw[2], cfg, rng, horizon_s), route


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

    def advance(self, dt_s: float, a1_xy_m: np.ndarray | None = None) -> None:
        """Move the route clock on by `dt_s`, unless that step closes in on (or turns beside)
        an A1 within the yield distance."""
        nxt = self.clock_s + dt_s
        if a1_xy_m is not None and self.yield_distance_m > 0.0:
            x0, y0, yaw0 = self.path.at(self.clock_s)
            x1, y1, yaw1 = self.path.at(nxt)
            d0 = float(np.hypot(x0 - a1_xy_m[0], y0 - a1_xy_m[1]))
            d1 = float(np.hypot(x1 - a1_xy_m[0], y1 - a1_xy_m[1]))
            # A turn in place keeps d constant but sweeps the Husky's corners (0.6 m from its
            # centre): inside the yield distance only a step that opens the gap is taken.
            near = min(d0, d1) < self.yield_distance_m
            moving = abs(x1 - x0) + abs(y1 - y0) > 1e-9 or abs(yaw1 - yaw0) > 1e-9
            if near and moving and d1 <= d0 + 1e-6:
                self.yielded_s += dt_s
                return
        self.clock_s = nxt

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
