"""How the A1's base moves: a pluggable strategy.

`BaseMotion` is the hook: the simulation calls `before_step` just before each physics step
(a walking gait applies its joint torques here) and `after_step` just after it (a kinematic
motion overrides the base state here).

- `WalkingMotion` plugs in the gait of issue 3; whoever owns it sets the velocity command
  (the closed loop's MPC does).
- `WalkingFollower` is what recordings use by default: the A1 trots under `msotq.locomotion`,
  steered along the route by a pure-pursuit `PathFollower` at 20 Hz. The follower steers by
  the robot's OWN pose estimate (leg-inertial dead reckoning: the locomotion layer's body
  velocity turned by the IMU attitude filter's yaw), never by simulator ground truth; so it
  drifts off the route as a real A1 would.
- `KinematicFollower` is the old stand-in (`--motion kinematic`): it moves the base along
  the same route, a few metres behind the target, with trot-like bounce, roll/pitch sway and
  foot-strike vibration, and swings the legs for looks. It sets the base velocity to the
  exact derivative of the pose it sets, so that the IMU (which reads the simulated velocity)
  sees a consistent motion.

Both followers share `follow_route` (the target's path, smoothed, from the A1's start) and
the speed rule: keep `follow_distance_m` behind the target along the route, at most
`speed_mps`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np
from scipy.ndimage import gaussian_filter1d

from msotq.config.sim import A1MotionConfig
from msotq.sim.robots import A1_JOINT_IDS, A1_STAND_HEIGHT_M, A1_STAND_POSE_RAD
from msotq.sim.sensors import log_so3_small
from msotq.sim.target_motion import TimedPath

if TYPE_CHECKING:
    from msotq.config import MsotqConfig
    from msotq.config.locomotion import LocomotionConfig
    from msotq.locomotion.odometry import LegInertialOdometry
    from msotq.sim.simulation import Simulation
    from msotq.types import VelocityCommand


class BaseMotion(Protocol):
    def before_step(self, sim: "Simulation", t_s: float) -> None:
        """Called with the current time, before the physics step from t to t + dt."""

    def after_step(self, sim: "Simulation", t_s: float) -> None:
        """Called with the new time, after the physics step."""


class WalkingMotion:
    """The A1 walks under `msotq.locomotion` (issue 3): every tick, before the physics step,
    its driver reads the encoders and the newest simulated IMU sample and sends joint torques.
    Whoever owns the mission sets the velocity command on `locomotion` (`set_command`)."""

    # The A1 goes where its owner sends it, so the Husky waits rather than run into it
    # (`sim.target.yield_distance_m`). The followers below keep their gap by the route's own
    # timing, and the recordings' walking one passes through the Husky: no waiting there.
    target_waits_for_a1 = True

    def __init__(self, locomotion: object) -> None:
        self.locomotion = locomotion
        self.driver: object | None = None

    def before_step(self, sim: "Simulation", t_s: float) -> None:
        if self.driver is None:
            from msotq.locomotion import A1Driver

            self.driver = A1Driver(sim.client, sim.a1, self.locomotion)  # type: ignore[arg-type]
        self.driver.apply(t_s, sim.latest_imu)  # type: ignore[attr-defined]

    def after_step(self, sim: "Simulation", t_s: float) -> None:
        pass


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
    """The A1's route: the target's planned path, from the A1's start, smoothed.

    It is the mission's a-priori route (planned before the run), not a measurement."""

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
        # Heading follows the path's tangent at a walking robot's turn rate: where the route
        # doubles back the tangent flips within centimetres, and an unlimited yaw would turn
        # the A1 by ~180° in one camera frame (no legged robot does; the VO cannot follow it).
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
        import pybullet as pb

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

    def before_step(self, sim: "Simulation", t_s: float) -> None:
        pass

    def after_step(self, sim: "Simulation", t_s: float) -> None:
        self.apply(sim.client, sim.a1.body_id, t_s)


class PathFollower:
    """Pure pursuit along a `FollowRoute`, from a pose ESTIMATE, keeping behind the target.

    `command(t, pose)` finds the route point nearest the estimated pose (searched in a window
    ahead of the last one: the route may cross itself), aims at the point `lookahead_m`
    further along, and turns with pure pursuit's curvature κ = 2 sin α / d. Speed follows the
    kinematic follower's rule (close the gap to `follow_distance_m` behind the target, at
    most `speed_mps`), lowered so that v·ω stays within `max_lateral_accel_mps2`. Beyond
    `turn_in_place_rad` of heading error it stops and turns on the spot.
    """

    SEARCH_BACK_M = 0.5
    SEARCH_AHEAD_M = 2.0

    def __init__(self, cfg: A1MotionConfig, route: FollowRoute) -> None:
        self.cfg = cfg
        self.route = route
        self._i = 0
        self.s_m = 0.0  # the estimated progress along the route

    def _progress_m(self, x: float, y: float) -> float:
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
        from msotq.types import VelocityCommand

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


@dataclass
class MotionLog:
    """The walking follower's own view, per physics tick: estimated pose and the command."""

    t_s: list[float] = field(default_factory=list)
    est_xyyaw: list[tuple[float, float, float]] = field(default_factory=list)
    command: list[tuple[float, float, float]] = field(default_factory=list)


class WalkingFollower:
    """Recordings' default A1 motion: the trot (issue 3) steered along the route by
    `PathFollower` on the leg-inertial dead-reckoned pose (`LegInertialOdometry`).

    Everything the controller and the follower use is the A1's own: encoders, the simulated
    IMU, the a-priori route and the known start pose. Set up lazily at the simulation's
    first `after_step`, when the target's path exists.
    """

    name = "walking"

    def __init__(self, cfg: A1MotionConfig, locomotion_cfg: "LocomotionConfig | None" = None) -> None:
        from msotq.config.locomotion import LocomotionConfig
        from msotq.locomotion import Locomotion

        self.cfg = cfg
        self.locomotion = Locomotion.from_config(locomotion_cfg or LocomotionConfig())
        self.walking = WalkingMotion(self.locomotion)
        self.follower: PathFollower | None = None
        self.odometry: "LegInertialOdometry | None" = None
        self.log = MotionLog()
        self._every = 1
        self._n = 0
        self._dt_s = 0.002
        self._cmd = (0.0, 0.0, 0.0)

    @property
    def route(self) -> FollowRoute | None:
        return self.follower.route if self.follower is not None else None

    @property
    def falls(self) -> int:
        return sum(1 for e in self.locomotion.events if e.kind == "fall")

    def _setup(self, sim: "Simulation") -> None:
        from msotq.locomotion.odometry import LegInertialOdometry

        start = sim.spec.a1_start_xyyaw
        self.follower = PathFollower(self.cfg, follow_route(start, sim.target.path))
        self.odometry = LegInertialOdometry(start)
        self._dt_s = sim.dt_s
        self._every = max(1, int(round(sim.cfg.physics_rate_hz / self.cfg.follower_rate_hz)))
        place_on_feet(sim.client, sim.a1.body_id, sim.a1.foot_link_ids)
        ghost_pair(sim.client, sim.a1.body_id, sim.husky.body_id)

    def before_step(self, sim: "Simulation", t_s: float) -> None:
        assert self.follower is not None and self.odometry is not None
        if self._n % self._every == 0:
            cmd = self.follower.command(t_s, self.odometry.pose)
            self.locomotion.set_command(cmd)
            self._cmd = (cmd.v_mps, cmd.s_mps, cmd.omega_radps)
        self._n += 1
        self.walking.before_step(sim, t_s)
        state = self.locomotion.state
        if state is not None:
            self.odometry.update(self._dt_s, state)
        self.log.t_s.append(t_s + self._dt_s)
        self.log.est_xyyaw.append(self.odometry.pose)
        self.log.command.append(self._cmd)

    def after_step(self, sim: "Simulation", t_s: float) -> None:
        if self.follower is None:
            self._setup(sim)

    def evaluation(self, t_s: np.ndarray, T_world_base: np.ndarray) -> dict[str, float]:
        """Against ground truth (EVALUATION ONLY, never fed back): cross-track error of the true
        base to the route, and the dead-reckoning drift (estimated minus true position)."""
        out: dict[str, float] = {"falls": float(self.falls)}
        if self.follower is None or len(t_s) == 0:
            return out
        xy = T_world_base[:, :2, 3]
        every = max(1, len(t_s) // 2000)
        xte = cross_track_m(self.follower.route, xy[::every])
        out.update(cross_track_mean_m=float(xte.mean()), cross_track_rms_m=float(np.sqrt((xte**2).mean())),
                   cross_track_max_m=float(xte.max()))
        if self.log.t_s:
            lt = np.array(self.log.t_s)
            est = np.array(self.log.est_xyyaw)
            ex = np.interp(t_s, lt, est[:, 0])
            ey = np.interp(t_s, lt, est[:, 1])
            drift = np.hypot(ex - xy[:, 0], ey - xy[:, 1])
            yaw_true = np.unwrap(np.arctan2(T_world_base[:, 1, 0], T_world_base[:, 0, 0]))
            yaw_est = np.interp(t_s, lt, est[:, 2])
            yaw_err = (yaw_est - yaw_true + np.pi) % (2 * np.pi) - np.pi
            travelled = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())
            out.update(drift_final_m=float(drift[-1]), drift_max_m=float(drift.max()),
                       drift_final_percent_of_path=float(100.0 * drift[-1] / max(travelled, 1e-9)),
                       yaw_drift_final_deg=float(np.degrees(yaw_err[-1])),
                       route_progress_m=float(self.follower.s_m))
        return out

    def estimated_tum(self) -> tuple[np.ndarray, np.ndarray]:
        """(t, T_world_base estimates (N, 4, 4)): the dead-reckoned planar pose, z at 0."""
        t = np.array(self.log.t_s)
        est = np.array(self.log.est_xyyaw).reshape(-1, 3)
        T = np.tile(np.eye(4), (len(t), 1, 1))
        c, s = np.cos(est[:, 2]), np.sin(est[:, 2])
        T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
        T[:, 0, 3], T[:, 1, 3] = est[:, 0], est[:, 1]
        return t, T


def ghost_pair(client: int, body_a: int, body_b: int) -> None:
    """No contacts between two bodies (rays and rendering still see both).

    The target drives a fixed, kinematic route that sometimes doubles back through the A1
    following it; the follower has no obstacle avoidance, and a kinematic Husky would shove
    the walking A1 metres backwards. As in the kinematic recordings, it passes through."""
    import pybullet as pb

    links_a = range(-1, pb.getNumJoints(body_a, physicsClientId=client))
    links_b = list(range(-1, pb.getNumJoints(body_b, physicsClientId=client)))
    for la in links_a:
        for lb in links_b:
            pb.setCollisionFilterPair(body_a, body_b, la, lb, 0, physicsClientId=client)


def place_on_feet(client: int, body_id: int, foot_link_ids: tuple[int, ...]) -> None:
    """Set the A1's base down so that its lowest toe just touches the floor (z = 0): the
    model is loaded a little high, and a drop at t = 0 would spoil the IMU's rest at start."""
    import pybullet as pb

    pos, q = pb.getBasePositionAndOrientation(body_id, physicsClientId=client)
    toe_z = min(pb.getLinkState(body_id, f, computeForwardKinematics=1, physicsClientId=client)[4][2]
                for f in foot_link_ids)
    from msotq.locomotion.estimator import FOOT_RADIUS_M

    pb.resetBasePositionAndOrientation(body_id, [pos[0], pos[1], pos[2] - (toe_z - FOOT_RADIUS_M) + 1e-4], q,
                                       physicsClientId=client)


def make_base_motion(cfg: "MsotqConfig") -> "BaseMotion | None":
    """The A1 motion a recording uses: `cfg.sim.a1_motion.mode`. None = the simulation's
    default (the kinematic follower)."""
    if cfg.sim.a1_motion.mode == "walking":
        return WalkingFollower(cfg.sim.a1_motion, cfg.locomotion)
    return None
