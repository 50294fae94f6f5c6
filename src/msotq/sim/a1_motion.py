"""The A1's scripted motions: the route behind the target, the kinematic follower, and the
pure-pursuit `PathFollower` that steers a walking A1 along that route from its own pose estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pybullet as pb
from scipy.ndimage import gaussian_filter1d

from msotq.config.sim import A1MotionConfig
from msotq.sim.robots import A1_JOINT_IDS, A1_STAND_HEIGHT_M, A1_STAND_POSE_RAD, RobotHandle
from msotq.sim.sensors import log_so3_small
from msotq.sim.target_motion import TimedPath
from msotq.types import VelocityCommand


class A1Host(Protocol):
    """What a scripted motion needs of the simulation: its pybullet client and the A1."""

    client: int
    a1: RobotHandle


def R_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """Rz(yaw) Ry(pitch) Rx(roll), PyBullet's Euler convention."""
    cr, sr = np.cos(rpy[0]), np.sin(rpy[0])
    cp, sp = np.cos(rpy[1]), np.sin(rpy[1])
    cy, sy = np.cos(rpy[2]), np.sin(rpy[2])
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def resample_polyline(xy: np.ndarray, step_m: float) -> np.ndarray:
    """Points every `step_m` of arc length along the polyline (repeated points dropped)."""
    d = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    keep = np.concatenate([[True], d > 1e-6])
    xy = xy[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    if s[-1] < step_m:
        return xy[[0, -1]] if len(xy) > 1 else np.vstack([xy, xy + [step_m, 0.0]])
    q = np.arange(0.0, s[-1], step_m)
    return np.column_stack([np.interp(q, s, xy[:, 0]), np.interp(q, s, xy[:, 1])])


PATH_STEP_M = 0.05
SMOOTH_SIGMA_M = 0.35  # rounds the route's corners so that the IMU never sees a step


@dataclass(frozen=True)
class FollowRoute:
    """The A1's route: the target's planned path from the A1's start, smoothed; an a-priori
    route planned before the run, not a measurement."""

    xy_m: np.ndarray  # (N, 2) every PATH_STEP_M
    s_m: np.ndarray  # (N,) arc length
    yaw_rad: np.ndarray  # (N,) tangent heading, unwrapped; [0] = the start yaw
    lead_in_m: float  # from the A1's start to the target's start
    target_path: TimedPath

    def target_arc_m(self, t_s: float | np.ndarray) -> float | np.ndarray:
        """Where the target is along this route at `t_s`: the lead-in plus its own arc length."""
        return self.lead_in_m + np.interp(t_s, self.target_path.t_s, self.target_path.s_m)

    def point(self, s_m: float) -> tuple[float, float]:
        return (float(np.interp(s_m, self.s_m, self.xy_m[:, 0])), float(np.interp(s_m, self.s_m, self.xy_m[:, 1])))


def follow_route(start_xyyaw: tuple[float, float, float], target_path: TimedPath) -> FollowRoute:
    start = np.array(start_xyyaw[:2], dtype=float)
    raw = np.vstack([start, target_path.xy_m])
    pts = resample_polyline(raw, PATH_STEP_M)
    sm = gaussian_filter1d(pts, SMOOTH_SIGMA_M / PATH_STEP_M, axis=0, mode="nearest")
    sm[0] = start
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(sm, axis=0), axis=1))])
    tangent = np.gradient(sm, axis=0)
    yaw = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    yaw[0] = start_xyyaw[2]
    lead_in = float(np.linalg.norm(target_path.xy_m[0] - start))
    return FollowRoute(sm, s, yaw, lead_in, target_path)


def follow_speed_mps(gap_m: float, speed_mps: float) -> float:
    """Both followers' speed rule: close the gap to the follow distance at 1/s, at most `speed_mps`."""
    return float(min(max(gap_m, 0.0), speed_mps))


def cross_track_m(route: FollowRoute, xy_m: np.ndarray) -> np.ndarray:
    """Distance of each point (M, 2) to the route polyline (brute force over its segments)."""
    a = route.xy_m[:-1]
    d = np.diff(route.xy_m, axis=0)
    L2 = np.maximum((d * d).sum(axis=1), 1e-12)
    out = np.empty(len(xy_m))
    for k, p in enumerate(np.asarray(xy_m, dtype=float)):
        u = np.clip(((p - a) * d).sum(axis=1) / L2, 0.0, 1.0)
        out[k] = float(np.sqrt((((a + u[:, None] * d) - p) ** 2).sum(axis=1).min()))
    return out


class KinematicFollower:
    """Kinematic A1 base motion: follow the target's path `follow_distance_m` behind it."""

    PATH_STEP_M = PATH_STEP_M
    SMOOTH_SIGMA_M = SMOOTH_SIGMA_M

    def __init__(self, cfg: A1MotionConfig, start_xyyaw: tuple[float, float, float], target_path: TimedPath,
                 physics_rate_hz: float, horizon_s: float, accel_mps2: float = 0.5) -> None:
        self.cfg = cfg
        self.route = follow_route(start_xyyaw, target_path)
        self.path_xy = self.route.xy_m
        self.path_s = self.route.s_m
        self.path_yaw = self.route.yaw_rad
        dt = 1.0 / physics_rate_hz
        n = int(np.ceil(horizon_s * physics_rate_hz)) + 2
        self.t_s = np.arange(n) * dt
        s_target = self.route.target_arc_m(self.t_s)
        s = np.zeros(n)
        v = np.zeros(n)
        for k in range(1, n):
            v_des = follow_speed_mps(s_target[k - 1] - cfg.follow_distance_m - s[k - 1], cfg.speed_mps)
            v[k] = v[k - 1] + np.clip(v_des - v[k - 1], -accel_mps2 * dt, accel_mps2 * dt)
            s[k] = min(s[k - 1] + v[k] * dt, self.path_s[-1])
        self.s_m = s
        self.v_mps = v
        # Heading follows the tangent at a walking robot's turn rate: where the route doubles
        # back, an unlimited yaw would turn the A1 by ~180° within one camera frame.
        yaw_des = np.interp(s, self.path_s, self.path_yaw)
        yaw = np.empty(n)
        yaw[0] = yaw_des[0]
        step = cfg.max_yaw_rate_radps * dt
        for k in range(1, n):
            yaw[k] = yaw[k - 1] + np.clip(yaw_des[k] - yaw[k - 1], -step, step)
        self.yaw_rad = yaw

    # The pose as a function of time; the base velocity comes from its central difference.
    def pose(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,), roll-pitch-yaw (3,)) of the base at `t_s`."""
        c = self.cfg
        s = float(np.interp(t_s, self.t_s, self.s_m))
        v = float(np.interp(t_s, self.t_s, self.v_mps))
        x = float(np.interp(s, self.path_s, self.path_xy[:, 0]))
        y = float(np.interp(s, self.path_s, self.path_xy[:, 1]))
        yaw = float(np.interp(t_s, self.t_s, self.yaw_rad))
        m = float(np.clip(v / 0.2, 0.0, 1.0))  # the gait's vibration fades out when standing still
        ph = 2 * np.pi * c.stride_hz * t_s
        w = 2 * np.pi * t_s
        z = (A1_STAND_HEIGHT_M + m * c.bounce_m * np.sin(2 * ph)
             + m * c.vibration_m * (np.sin(w * 11.0) + 0.5 * np.sin(w * 23.0 + 1.0)))
        rp = np.radians(c.roll_pitch_deg)
        vib = np.radians(c.vibration_deg)
        roll = m * (rp * np.sin(ph) + vib * np.sin(w * 13.0 + 0.4))
        pitch = m * (0.7 * rp * np.sin(2 * ph + 0.7) + vib * np.sin(w * 17.0 + 0.3))
        return np.array([x, y, z]), np.array([roll, pitch, yaw])

    def leg_angles(self, t_s: float) -> np.ndarray:
        m = float(np.clip(np.interp(t_s, self.t_s, self.v_mps) / 0.2, 0.0, 1.0))
        ph = 2 * np.pi * self.cfg.stride_hz * t_s
        q = A1_STAND_POSE_RAD.copy()
        for leg, off in enumerate((0.0, np.pi, np.pi, 0.0)):  # FR, FL, RR, RL: diagonal pairs
            sw = np.sin(ph + off)
            q[3 * leg + 1] += 0.25 * m * sw
            q[3 * leg + 2] -= 0.35 * m * max(0.0, np.cos(ph + off))
        return q

    def apply(self, client: int, body_id: int, t_s: float) -> None:
        h = 1e-4
        p, rpy = self.pose(t_s)
        p_a, rpy_a = self.pose(t_s - h)
        p_b, rpy_b = self.pose(t_s + h)
        q = pb.getQuaternionFromEuler(rpy.tolist())
        pb.resetBasePositionAndOrientation(body_id, p.tolist(), q, physicsClientId=client)
        omega_world = log_so3_small(R_from_rpy(rpy_b) @ R_from_rpy(rpy_a).T) / (2 * h)
        pb.resetBaseVelocity(body_id, ((p_b - p_a) / (2 * h)).tolist(), omega_world.tolist(), physicsClientId=client)
        for jid, angle in zip(A1_JOINT_IDS, self.leg_angles(t_s)):
            pb.resetJointState(body_id, jid, float(angle), 0.0, physicsClientId=client)

    def before_step(self, sim: A1Host, t_s: float) -> None:
        pass

    def after_step(self, sim: A1Host, t_s: float) -> None:
        self.apply(sim.client, sim.a1.body_id, t_s)


class StandStill:
    """The A1's base held where it was loaded, at rest, legs in the stand pose (a recording's still case)."""

    name = "standing"

    def __init__(self) -> None:
        self._pose: tuple | None = None

    def before_step(self, sim: A1Host, t_s: float) -> None:
        pass

    def after_step(self, sim: A1Host, t_s: float) -> None:
        if self._pose is None:
            self._pose = pb.getBasePositionAndOrientation(sim.a1.body_id, physicsClientId=sim.client)
        pb.resetBasePositionAndOrientation(sim.a1.body_id, *self._pose, physicsClientId=sim.client)
        pb.resetBaseVelocity(sim.a1.body_id, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=sim.client)
        for jid, angle in zip(A1_JOINT_IDS, A1_STAND_POSE_RAD):
            pb.resetJointState(sim.a1.body_id, jid, float(angle), 0.0, physicsClientId=sim.client)


class PathFollower:
    """Pure pursuit (κ = 2 sin α / d) along a `FollowRoute` from a pose estimate, keeping
    `follow_distance_m` behind the target; beyond `turn_in_place_rad` it turns on the spot."""

    SEARCH_BACK_M = 0.5
    SEARCH_AHEAD_M = 2.0

    def __init__(self, cfg: A1MotionConfig, route: FollowRoute) -> None:
        self.cfg = cfg
        self.route = route
        self._i = 0
        self.s_m = 0.0  # the estimated progress along the route

    def _progress_m(self, x: float, y: float) -> float:
        """Arc length of the route point nearest (x, y), searched near the last one: the route may cross itself."""
        r = self.route
        n = len(r.s_m)
        lo = max(0, self._i - int(self.SEARCH_BACK_M / PATH_STEP_M))
        hi = min(n - 1, self._i + int(self.SEARCH_AHEAD_M / PATH_STEP_M))
        if hi <= lo:
            return float(r.s_m[lo])
        a = r.xy_m[lo:hi]
        d = r.xy_m[lo + 1:hi + 1] - a
        L2 = np.maximum((d * d).sum(axis=1), 1e-12)
        p = np.array([x, y])
        u = np.clip(((p - a) * d).sum(axis=1) / L2, 0.0, 1.0)
        dist2 = (((a + u[:, None] * d) - p) ** 2).sum(axis=1)
        k = int(np.argmin(dist2))
        self._i = lo + k
        return float(r.s_m[lo + k] + u[k] * (r.s_m[lo + k + 1] - r.s_m[lo + k]))

    def command(self, t_s: float, pose_xyyaw: tuple[float, float, float]) -> VelocityCommand:
        c = self.cfg
        r = self.route
        x, y, yaw = pose_xyyaw
        s = self._progress_m(x, y)
        self.s_m = s
        gap_m = float(r.target_arc_m(t_s)) - c.follow_distance_m - s
        v_des = follow_speed_mps(gap_m, c.speed_mps)
        end_m = float(r.s_m[-1])
        if end_m - s < 0.05 or v_des <= 0.0:
            return VelocityCommand(0.0, 0.0, 0.0, t_s)
        px, py = r.point(min(s + c.lookahead_m, end_m))
        dx, dy = px - x, py - y
        cy, sy = math.cos(yaw), math.sin(yaw)
        fx, fy = cy * dx + sy * dy, -sy * dx + cy * dy  # the aim point in the body frame
        alpha = math.atan2(fy, fx)
        w_max = c.max_yaw_rate_radps
        if abs(alpha) > c.turn_in_place_rad:
            return VelocityCommand(0.0, 0.0, float(np.clip(2.0 * alpha, -w_max, w_max)), t_s)
        d = max(math.hypot(fx, fy), 1e-3)
        kappa = 2.0 * math.sin(alpha) / d
        v = v_des
        if abs(kappa) > 1e-6:
            v = min(v, math.sqrt(c.max_lateral_accel_mps2 / abs(kappa)), w_max / abs(kappa))
        return VelocityCommand(v, 0.0, v * kappa, t_s)


def ghost_pair(client: int, body_a: int, body_b: int) -> None:
    """No contacts between two bodies (rays and rendering still see both): the Husky's fixed
    route sometimes doubles back through the A1, which would otherwise be shoved metres away."""
    links_a = range(-1, pb.getNumJoints(body_a, physicsClientId=client))
    links_b = list(range(-1, pb.getNumJoints(body_b, physicsClientId=client)))
    for la in links_a:
        for lb in links_b:
            pb.setCollisionFilterPair(body_a, body_b, la, lb, 0, physicsClientId=client)
