"""The walking A1 as the simulator's motion source: the trot controller drives its joints.

`WalkingMotion` takes its commands from its owner (the closed loop's MPC); `WalkingFollower` steers by `PathFollower`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from msotq.config import MsotqConfig
from msotq.config.locomotion import LocomotionConfig
from msotq.config.sim import A1MotionConfig
from msotq.errors import InputError
from msotq.locomotion.controller import Locomotion
from msotq.locomotion.driver import A1Driver
from msotq.locomotion.estimator import FOOT_RADIUS_M
from msotq.locomotion.factory import make_locomotion
from msotq.locomotion.odometry import LegInertialOdometry
from msotq.sim.a1_motion import FollowRoute, PathFollower, cross_track_m, follow_route, ghost_pair
from msotq.sim.simulation import BaseMotion, Simulation


class WalkingMotion:
    """The A1 walks under `locomotion`: before each physics step its driver reads the encoders
    and the newest simulated IMU sample and sends joint torques."""

    # The A1 goes where its owner sends it, so the Husky waits rather than run into it
    # (`sim.target.yield_distance_m`); the route followers keep their gap by the route's timing.
    target_waits_for_a1 = True

    def __init__(self, locomotion: Locomotion) -> None:
        self.locomotion = locomotion
        self.driver: A1Driver | None = None

    def before_step(self, sim: Simulation, t_s: float) -> None:
        if self.driver is None:
            self.driver = A1Driver(sim.client, sim.a1, self.locomotion)
        self.driver.apply(t_s, sim.latest_imu)

    def after_step(self, sim: Simulation, t_s: float) -> None:
        pass


@dataclass
class MotionLog:
    """The walking follower's own view, per physics tick: estimated pose and the command."""

    t_s: list[float] = field(default_factory=list)
    est_xyyaw: list[tuple[float, float, float]] = field(default_factory=list)
    command: list[tuple[float, float, float]] = field(default_factory=list)


class WalkingFollower:
    """Recordings' default A1 motion: the trot steered by `PathFollower` on the A1's own
    dead-reckoned pose; set up at the simulation's first `after_step`, once the route exists."""

    name = "walking"

    def __init__(self, cfg: A1MotionConfig, locomotion_cfg: LocomotionConfig | None = None) -> None:
        self.cfg = cfg
        self.locomotion = make_locomotion(locomotion_cfg or LocomotionConfig())
        self.walking = WalkingMotion(self.locomotion)
        self.follower: PathFollower | None = None
        self.odometry: LegInertialOdometry | None = None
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

    def _setup(self, sim: Simulation) -> None:
        start = sim.spec.a1_start_xyyaw
        self.follower = PathFollower(self.cfg, follow_route(start, sim.target.path))
        self.odometry = LegInertialOdometry(start)
        self._dt_s = sim.dt_s
        self._every = max(1, int(round(sim.cfg.physics_rate_hz / self.cfg.follower_rate_hz)))
        place_on_feet(sim.client, sim.a1.body_id, sim.a1.foot_link_ids)
        ghost_pair(sim.client, sim.a1.body_id, sim.husky.body_id)

    def before_step(self, sim: Simulation, t_s: float) -> None:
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

    def after_step(self, sim: Simulation, t_s: float) -> None:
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


def place_on_feet(client: int, body_id: int, foot_link_ids: tuple[int, ...]) -> None:
    """Set the A1's base down so that its lowest toe just touches the floor (z = 0): a drop
    from the model's loaded height would spoil the IMU's rest at start."""
    pos, q = pb.getBasePositionAndOrientation(body_id, physicsClientId=client)
    toe_z = min(pb.getLinkState(body_id, f, computeForwardKinematics=1, physicsClientId=client)[4][2]
                for f in foot_link_ids)
    pb.resetBasePositionAndOrientation(body_id, [pos[0], pos[1], pos[2] - (toe_z - FOOT_RADIUS_M) + 1e-4], q,
                                       physicsClientId=client)


def make_base_motion(cfg: MsotqConfig, sensors: frozenset[str] | None = None) -> BaseMotion | None:
    """The A1 motion `cfg.sim.a1_motion.mode` names for a recording of `sensors` (None: all);
    None means the simulation's default, the kinematic follower."""
    if cfg.sim.a1_motion.mode != "walking":
        return None
    if sensors is not None and "imu" not in sensors:
        raise InputError(f"sensors {sorted(sensors)}: the walking A1 (sim.a1_motion.mode = walking) "
                         f"needs the imu for its controller; add imu or use the kinematic motion")
    return WalkingFollower(cfg.sim.a1_motion, cfg.locomotion)
