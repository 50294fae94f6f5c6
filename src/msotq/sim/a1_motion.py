"""How the A1's base moves: a pluggable strategy.

`BaseMotion` is the hook: the simulation calls `before_step` just before each physics step
(a walking gait applies its joint torques here) and `after_step` just after it (a kinematic
motion overrides the base state here). `WalkingMotion` plugs in the gait of issue 3.
`KinematicFollower` is the stand-in used until the gait drives the A1: it moves the base along a smoothed copy of the target's path,
a few metres behind it, with trot-like bounce, roll/pitch sway and foot-strike vibration,
and swings the legs for looks. It sets the base velocity to the exact derivative of the
pose it sets, so that the IMU (which reads the simulated velocity) sees a consistent motion.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np
from scipy.ndimage import gaussian_filter1d

from msotq.config.sim import A1MotionConfig
from msotq.sim.robots import A1_JOINT_IDS, A1_STAND_HEIGHT_M, A1_STAND_POSE_RAD
from msotq.sim.sensors import log_so3_small
from msotq.sim.target import TimedPath

if TYPE_CHECKING:
    from msotq.sim.world_sim import Simulation


class BaseMotion(Protocol):
    def before_step(self, sim: "Simulation", t_s: float) -> None:
        """Called with the current time, before the physics step from t to t + dt."""

    def after_step(self, sim: "Simulation", t_s: float) -> None:
        """Called with the new time, after the physics step."""


class WalkingMotion:
    """The A1 walks under `msotq.locomotion` (issue 3): every tick, before the physics step,
    its driver reads the encoders and the newest simulated IMU sample and sends joint torques.
    Whoever owns the mission sets the velocity command on `locomotion` (`set_command`)."""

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


class KinematicFollower:
    """Kinematic A1 base motion: follow the target's path `follow_distance_m` behind it."""

    PATH_STEP_M = 0.05
    SMOOTH_SIGMA_M = 0.35  # rounds the route's corners so that the IMU never sees a step

    def __init__(self, cfg: A1MotionConfig, start_xyyaw: tuple[float, float, float], target_path: TimedPath,
                 physics_rate_hz: float, horizon_s: float, accel_mps2: float = 0.5) -> None:
        self.cfg = cfg
        start = np.array(start_xyyaw[:2])
        raw = np.vstack([start, target_path.xy_m])
        pts = resample_polyline(raw, self.PATH_STEP_M)
        sm = gaussian_filter1d(pts, self.SMOOTH_SIGMA_M / self.PATH_STEP_M, axis=0, mode="nearest")
        sm[0] = start
        self.path_xy = sm
        self.path_s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(sm, axis=0), axis=1))])
        tangent = np.gradient(sm, axis=0)
        self.path_yaw = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
        self.path_yaw[0] = start_xyyaw[2]
        # Arc length of the target along the A1's path: the lead-in plus the target's own.
        lead_in = float(np.linalg.norm(target_path.xy_m[0] - start))
        dt = 1.0 / physics_rate_hz
        n = int(np.ceil(horizon_s * physics_rate_hz)) + 2
        self.t_s = np.arange(n) * dt
        s_target = lead_in + np.interp(self.t_s, target_path.t_s, target_path.s_m)
        s = np.zeros(n)
        v = np.zeros(n)
        for k in range(1, n):
            gap = s_target[k - 1] - cfg.follow_distance_m - s[k - 1]
            v_des = float(np.clip(gap, 0.0, cfg.speed_mps))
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
