"""Moving actors beside the target: pedestrians (PyBullet's humanoid as a walker, posed kinematically
with a leg and arm swing) and a look-alike Husky, each on a seeded route planned like the target's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from msotq.config.sim import ActorsConfig, TargetConfig
from msotq.errors import SimError
from msotq.sim.robots import Pedestrian, RobotHandle, load_husky, load_pedestrian
from msotq.sim.target_motion import TRAJ_DT_S, DriveLimits, TargetMotion, TimedPath, drive_polyline, plan_route
from msotq.sim.world_spec import WorldSpec

# Footprint radii, m, for the distances actors keep while they move (the Husky's half diagonal).
RADIUS_M = {"pedestrian": 0.3, "distractor": 0.6, "a1": 0.4, "target": 0.6}
KEEP_MARGIN_M = 0.2
HIP_SWING_RAD = 0.45  # at PEDESTRIAN_REF_MPS; the swing grows with speed
KNEE_FLEX_RAD = 0.7
SHOULDER_SWING_RAD = 0.35
ELBOW_FLEX_RAD = 0.35
PEDESTRIAN_REF_MPS = 1.3
STANDOFF_S = 3.0  # an actor (or the target) that has waited this long, net of the time it moved, ...
SQUEEZE_S = 2.0  # ... squeezes past the others for this long (never past the A1)
PEDESTRIAN_REACH = 0.7  # of its height, about the pelvis: the soles lie 0.55 of it away, head and hands nearer


@dataclass(frozen=True)
class _Route:
    path: TimedPath
    route: np.ndarray


def _near_route(points: np.ndarray, n: int, spread_m: float, rng: np.random.Generator) -> np.ndarray:
    """`n` points drawn near the polyline `points` (N, 2): a point on it, offset up to `spread_m`."""
    seg = np.diff(points, axis=0)
    length = np.linalg.norm(seg, axis=1)
    s = rng.uniform(0.0, length.sum(), size=n)
    k = np.clip(np.searchsorted(np.cumsum(length), s), 0, len(seg) - 1)
    frac = (s - (np.cumsum(length) - length)[k]) / np.maximum(length[k], 1e-9)
    return points[k] + seg[k] * frac[:, None] + rng.uniform(-spread_m, spread_m, size=(n, 2))


def actor_waypoints(spec: WorldSpec, target_route: np.ndarray, n: int, near_fraction: float,
                    clearance_m: float, keep_out: list[tuple[np.ndarray, float]],
                    rng: np.random.Generator) -> np.ndarray:
    """`n` free waypoints, each drawn with probability `near_fraction` within 2 m of the target's
    route (the A1's likely path: the actor crosses it) and otherwise anywhere, outside the `keep_out` discs."""
    out: list[np.ndarray] = []
    for _ in range(50 * n):
        if len(out) >= n:
            break
        p = _near_route(target_route, 1, 2.0, rng)[0] if rng.random() < near_fraction \
            else spec.sample_free_points(1, rng, clearance_m)[0]
        if spec.is_free(p[None], clearance_m)[0] and all(np.hypot(*(p - c)) >= r for c, r in keep_out):
            out.append(p)
    return np.array(out).reshape(-1, 2)


class Actors:
    """The actors of one simulation: `body_ids` in order, `body_kinds` (body id -> "pedestrian" |
    "distractor"), routes and motions; `advance` moves their clocks, `apply` sets their bodies."""

    def __init__(self, client: int, spec: WorldSpec, cfg: ActorsConfig, target_cfg: TargetConfig,
                 target_route: np.ndarray, husky_height_m: float, rng: np.random.Generator,
                 horizon_s: float, floor_id: int | None = None) -> None:
        self.client, self.cfg = client, cfg
        self.kinds: list[str] = ["pedestrian"] * cfg.n_pedestrians + ["distractor"] * int(cfg.distractor)
        self.motions: list[ActorMotion] = []
        self.bodies: list[RobotHandle | Pedestrian] = []
        a1_xy = np.array(spec.a1_start_xyyaw[:2])
        starts = [a1_xy, np.array(spec.husky_start_xyyaw[:2])]
        for i, kind in enumerate(self.kinds):
            if i < len(cfg.scripted_routes_m):
                r = self._scripted_route(spec, i, kind, target_cfg, rng, horizon_s)
            else:
                r = self._route(spec, kind, target_cfg, target_route, starts, rng, horizon_s)
            starts.append(r.route[0])
            x, y, yaw = r.path.at(0.0)
            body: RobotHandle | Pedestrian
            if kind == "pedestrian":
                rgb = (float(rng.uniform(0.1, 0.9)), float(rng.uniform(0.1, 0.9)), float(rng.uniform(0.1, 0.9)))
                body = load_pedestrian(client, (x, y), yaw, cfg.pedestrian_height_m, rgb, floor_id)
                motion = ActorMotion(r.path, r.route, body.base_height_m)
            else:
                body = load_husky(client, (x, y), yaw)
                motion = ActorMotion(r.path, r.route, husky_height_m)
            self.bodies.append(body)
            self.motions.append(motion)
        self.body_ids: tuple[int, ...] = tuple(b.body_id for b in self.bodies)
        # Per agent (the actors in order, then the target): net time waited, and squeeze time left.
        self._wait_s = [0.0] * (len(self.kinds) + 1)
        self._squeeze_s = [0.0] * (len(self.kinds) + 1)
        self.body_kinds: dict[int, str] = dict(zip(self.body_ids, self.kinds))
        # A sphere about a pedestrian's base (its pelvis) that holds it at any phase of its gait.
        self.reach_m: dict[int, float] = {b.body_id: PEDESTRIAN_REACH * cfg.pedestrian_height_m
                                          for b in self.bodies if isinstance(b, Pedestrian)}
        self.apply()

    def _limits(self, kind: str, tc: TargetConfig) -> tuple[DriveLimits, float]:
        """How an actor of `kind` walks or drives, and its route planner's inflation, m."""
        c = self.cfg
        if kind == "pedestrian":
            return DriveLimits(c.pedestrian_speed_mps, c.pedestrian_accel_mps2, c.pedestrian_yaw_rate_radps,
                               c.stop_probability, c.stop_duration_s), c.pedestrian_clearance_m
        return DriveLimits(c.distractor_speed_mps, tc.max_accel_mps2, tc.max_yaw_rate_radps,
                           c.stop_probability, c.stop_duration_s), tc.inflation_m

    def _scripted_route(self, spec: WorldSpec, i: int, kind: str, tc: TargetConfig, rng: np.random.Generator,
                        horizon_s: float) -> _Route:
        """Actor `i`'s scripted route (`scripted_routes_m`), starting at its first waypoint, facing the second."""
        lim, clear = self._limits(kind, tc)
        wps = np.array(self.cfg.scripted_routes_m[i], float).reshape(-1, 2)
        bad = ~spec.is_free(wps, clear)
        if len(wps) < 2 or bad.any():
            raise SimError(f"sim.actors.scripted_routes_m[{i}]: expected 2 or more waypoints free of obstacles "
                           f"(clearance {clear} m), got {wps.tolist()}")
        route = plan_route(spec, wps, tc.grid_resolution_m, clear)
        yaw0 = float(np.arctan2(*(route[1] - route[0])[::-1])) if len(route) > 1 else 0.0
        return _Route(drive_polyline(route, yaw0, lim, rng, horizon_s), route)

    def _route(self, spec: WorldSpec, kind: str, tc: TargetConfig, target_route: np.ndarray,
               starts: list[np.ndarray], rng: np.random.Generator, horizon_s: float) -> _Route:
        """A seeded route off the A1's start clearance, starting apart from the bodies at `starts`."""
        c = self.cfg
        lim, clear = self._limits(kind, tc)
        speed = lim.speed_range_mps
        ped = kind == "pedestrian"
        a1_disc = (starts[0], c.start_clearance_m)
        apart = [(p, c.start_separation_m + RADIUS_M[kind]) for p in starts[1:]]
        near = c.crossing_fraction if ped else c.distractor_near_target_fraction
        n = max(8, int(horizon_s * speed[1] / 5.0) + 2)
        for _ in range(20):
            start = actor_waypoints(spec, target_route, 1, 0.0, clear + tc.grid_resolution_m,
                                    [a1_disc, *apart], rng)
            wps = actor_waypoints(spec, target_route, n, near, clear + tc.grid_resolution_m,
                                  [(starts[0], c.start_clearance_m + tc.grid_resolution_m)], rng)
            if len(start) == 0:
                continue
            route = plan_route(spec, np.vstack([start, wps]), tc.grid_resolution_m, clear, [a1_disc])
            if len(route) >= 2:
                yaw0 = float(rng.uniform(-np.pi, np.pi))
                return _Route(drive_polyline(route, yaw0, lim, rng, horizon_s), route)
        raise SimError(f"world '{spec.scenario}' seed {spec.seed}: no route for a {kind} off the A1's start")

    def positions_xy(self) -> np.ndarray:
        """Ground truth (N, 2) of each actor on its route now, in the order of `body_ids` (evaluation only)."""
        return np.array([m.at_fast(m.clock_s)[:2] for m in self.motions]).reshape(-1, 2)

    def advance(self, dt_s: float, a1_xy_m: np.ndarray, target_xy_m: np.ndarray) -> None:
        """Move each actor's clock on, unless the step closes in on the A1, the target or another actor. One
        that has waited STANDOFF_S (net of the time it moved) disregards all but the A1 for SQUEEZE_S."""
        xy = [m.at_fast(m.clock_s)[:2] for m in self.motions]
        for i, (kind, m) in enumerate(zip(self.kinds, self.motions)):
            r = RADIUS_M[kind] + KEEP_MARGIN_M
            others = [(a1_xy_m, r + RADIUS_M["a1"])]
            if not self._squeeze(i, dt_s):
                others.append((target_xy_m, r + RADIUS_M["target"]))
                others += [(xy[j], r + RADIUS_M[self.kinds[j]]) for j in range(len(xy)) if j != i]
            m.advance_among(dt_s, others)
            self._waited(i, dt_s, m.waiting and m.blocked_by > 0)
            xy[i] = m.at_fast(m.clock_s)[:2]

    def _waited(self, i: int, dt_s: float, waited: bool) -> None:
        """Count agent `i`'s wait (net of the time it moves); past STANDOFF_S it squeezes for SQUEEZE_S."""
        self._wait_s[i] = max(0.0, self._wait_s[i] + (dt_s if waited else -dt_s))
        if self._wait_s[i] > STANDOFF_S:
            self._wait_s[i], self._squeeze_s[i] = 0.0, SQUEEZE_S

    def _squeeze(self, i: int, dt_s: float) -> bool:
        """Whether agent `i` squeezes past the others now, spending `dt_s` of its squeeze."""
        if self._squeeze_s[i] <= 0.0:
            return False
        self._squeeze_s[i] -= dt_s
        return True

    def keep_clear(self, dt_s: float, target_waited: bool) -> list[tuple[tuple[float, float], float]]:
        """Where the actors are and how far the target keeps from each ((x, y), m), for its waits over the
        next `dt_s`; none while it squeezes past them (`target_waited`: its last step waited for an actor)."""
        self._waited(-1, dt_s, target_waited)
        if self._squeeze(-1, dt_s):
            return []
        r = RADIUS_M["target"] + KEEP_MARGIN_M
        return [(m.at_fast(m.clock_s)[:2], r + RADIUS_M[k]) for k, m in zip(self.kinds, self.motions)]

    def apply(self) -> None:
        """Put every actor's body where its route clock says, legs and arms swung for a pedestrian."""
        for b, m in zip(self.bodies, self.motions):
            if isinstance(b, RobotHandle):
                m.apply(self.client, b.body_id, b.joint_ids)
                continue
            x, y, yaw = m.at_fast(m.clock_s)
            # Rz(yaw) Rx(pi/2): the humanoid's y up along z.
            cz, sz = math.cos(yaw / 2) * math.sqrt(0.5), math.sin(yaw / 2) * math.sqrt(0.5)
            pb.resetBasePositionAndOrientation(b.body_id, [x, y, m.base_height_m], [cz, sz, sz, cz],
                                               physicsClientId=self.client)
            walked_m, v = m.walked_fast(m.clock_s)
            angles = gait_angles(walked_m, v, self.cfg.pedestrian_stride_m)
            pb.resetJointStatesMultiDof(b.body_id, list(b.swing_joint_ids), [[a] for a in angles],
                                        physicsClientId=self.client)


class ActorMotion(TargetMotion):
    """The target's motion model on an actor's route, read by index on its uniform time grid (TRAJ_DT_S)
    rather than by a search: cheaper per tick, the same to rounding."""

    def __init__(self, path: TimedPath, route: np.ndarray, base_height_m: float) -> None:
        super().__init__(path, route, base_height_m)
        self._at = self.at_fast

    def _index(self, t_s: float) -> tuple[int, float]:
        """The sample before `t_s` and the fraction of the way to the next (held at the ends)."""
        t = self.path.t_s
        i = min(max(int(t_s / TRAJ_DT_S), 0), len(t) - 2)
        while i > 0 and t[i] > t_s:
            i -= 1
        while i < len(t) - 2 and t[i + 1] < t_s:
            i += 1
        return i, min(max((t_s - t[i]) / (t[i + 1] - t[i]), 0.0), 1.0)

    def at_fast(self, t_s: float) -> tuple[float, float, float]:
        i, w = self._index(t_s)
        xy, yaw = self.path.xy_m, self.path.yaw_rad
        return (float(xy[i, 0] + w * (xy[i + 1, 0] - xy[i, 0])), float(xy[i, 1] + w * (xy[i + 1, 1] - xy[i, 1])),
                float(yaw[i] + w * (yaw[i + 1] - yaw[i])))

    def walked_fast(self, t_s: float) -> tuple[float, float]:
        """Distance along the route (m) and forward speed (m/s) at `t_s`."""
        i, w = self._index(t_s)
        s, v = self.path.s_m, self.path.v_mps
        return float(s[i] + w * (s[i + 1] - s[i])), float(v[i] + w * (v[i + 1] - v[i]))


def gait_angles(walked_m: float, speed_mps: float, stride_m: float) -> list[float]:
    """The PEDESTRIAN_SWING_JOINTS' values: hips and shoulders swing in opposition, knees flex on the swing
    forward; the phase follows the distance walked (one cycle per `stride_m`), the amplitude the speed."""
    phi = 2 * math.pi * walked_m / stride_m
    amp = min(speed_mps / PEDESTRIAN_REF_MPS, 1.3)
    s, c = math.sin(phi), math.cos(phi)
    return [HIP_SWING_RAD * amp * s, -HIP_SWING_RAD * amp * s,
            -KNEE_FLEX_RAD * amp * max(0.0, c), -KNEE_FLEX_RAD * amp * max(0.0, -c),
            -SHOULDER_SWING_RAD * amp * s, SHOULDER_SWING_RAD * amp * s,
            ELBOW_FLEX_RAD * (0.3 + amp * max(0.0, s)), ELBOW_FLEX_RAD * (0.3 + amp * max(0.0, -s))]
