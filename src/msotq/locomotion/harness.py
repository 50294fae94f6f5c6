"""A minimal walking world for the locomotion tests and benchmarks: a plane (optionally with bumps),
the A1 at 500 Hz and a finite-difference IMU on its imu link; ground truth is for evaluation only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb
import pybullet_data

from msotq.config.locomotion import LocomotionConfig
from msotq.locomotion.controller import Locomotion
from msotq.locomotion.driver import A1Driver
from msotq.locomotion.factory import make_locomotion
from msotq.sim.robots import A1_IMU_LINK_ID, RobotHandle, load_a1
from msotq.types import ImuSample

PHYSICS_DT_S = 0.002


class LinkImu:
    """IMU from a link's world state: gyro = R^T ω, accel = R^T (dv/dt − g), plus noise."""

    def __init__(self, client: int, body_id: int, link_id: int, rng: np.random.Generator,
                 rate_hz: float = 200.0, gyro_noise_radps: float = 0.005,
                 accel_noise_mps2: float = 0.05) -> None:
        self.client, self.body_id, self.link_id = client, body_id, link_id
        self.rng = rng
        self.period_s = 1.0 / rate_hz
        self.gyro_noise = gyro_noise_radps
        self.accel_noise = accel_noise_mps2
        self._v_prev: np.ndarray | None = None
        self._t_prev = 0.0
        self._t_next = 0.0
        self.latest: ImuSample | None = None

    def _link_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.link_id < 0:
            _, orn = pb.getBasePositionAndOrientation(self.body_id, physicsClientId=self.client)
            v, w = pb.getBaseVelocity(self.body_id, physicsClientId=self.client)
        else:
            st = pb.getLinkState(self.body_id, self.link_id, computeLinkVelocity=1,
                                 physicsClientId=self.client)
            orn, v, w = st[5], st[6], st[7]
        R = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return R, np.array(v), np.array(w)

    def sample(self, t_s: float) -> ImuSample | None:
        """Call every physics tick; returns a new sample at the IMU rate, else None."""
        R, v, w = self._link_state()
        if self._v_prev is None:
            self._v_prev, self._t_prev = v, t_s
        if t_s + 1e-9 < self._t_next:
            return None
        dt = max(t_s - self._t_prev, 1e-6)
        a_world = (v - self._v_prev) / dt if t_s > self._t_prev else np.zeros(3)
        self._v_prev, self._t_prev = v, t_s
        self._t_next = t_s + self.period_s
        f = R.T @ (a_world - np.array([0.0, 0.0, -9.81]))
        gyro = R.T @ w + self.rng.normal(0.0, self.gyro_noise, 3)
        accel = f + self.rng.normal(0.0, self.accel_noise, 3)
        self.latest = ImuSample(t_s, gyro, accel)
        return self.latest


@dataclass
class WalkWorld:
    client: int
    robot: RobotHandle
    controller: Locomotion
    driver: A1Driver
    imu: LinkImu
    t_s: float = 0.0

    def step(self) -> None:
        imu = self.imu.sample(self.t_s)
        self.driver.apply(self.t_s, imu)
        pb.stepSimulation(physicsClientId=self.client)
        self.t_s += PHYSICS_DT_S

    def run(self, duration_s: float) -> None:
        for _ in range(int(round(duration_s / PHYSICS_DT_S))):
            self.step()

    # ground truth, for evaluation only
    def base_pose(self) -> tuple[np.ndarray, float, float, float]:
        pos, orn = pb.getBasePositionAndOrientation(self.robot.body_id, physicsClientId=self.client)
        r, p, y = pb.getEulerFromQuaternion(orn)
        return np.array(pos), r, p, y

    def base_velocity_body(self) -> tuple[np.ndarray, float]:
        """(vx, vy) in the heading frame and yaw rate, ground truth."""
        v, w = pb.getBaseVelocity(self.robot.body_id, physicsClientId=self.client)
        _, _, _, yaw = self.base_pose()
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1]]), float(w[2])

    def push(self, force_world_n: tuple[float, float, float]) -> None:
        """Apply an external force at the base COM for this tick (call before step)."""
        pos, _ = pb.getBasePositionAndOrientation(self.robot.body_id, physicsClientId=self.client)
        pb.applyExternalForce(self.robot.body_id, -1, force_world_n, pos, pb.WORLD_FRAME,
                              physicsClientId=self.client)

    def close(self) -> None:
        pb.disconnect(self.client)


def add_bumps(client: int, rng: np.random.Generator, height_range_m: tuple[float, float],
              extent_m: float = 6.0, n: int = 60) -> None:
    """Flat-topped boxes on the floor: bumps to walk over (ground-truth world geometry)."""
    for _ in range(n):
        h = rng.uniform(*height_range_m)
        half = [rng.uniform(0.05, 0.2), rng.uniform(0.05, 0.2), h / 2]
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=client)
        x, y = rng.uniform(0.3, extent_m), rng.uniform(-1.0, 1.0)
        pb.createMultiBody(0, shape, -1, [x, y, h / 2], pb.getQuaternionFromEuler(
            [0, 0, rng.uniform(0, math.pi)]), physicsClientId=client)


def make_walk_world(controller: Locomotion | None = None, seed: int = 0,
                    bumps_m: tuple[float, float] | None = None) -> WalkWorld:
    client = pb.connect(pb.DIRECT)
    pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
    pb.setGravity(0, 0, -9.81, physicsClientId=client)
    pb.setPhysicsEngineParameter(fixedTimeStep=PHYSICS_DT_S, physicsClientId=client)
    pb.loadURDF("plane.urdf", physicsClientId=client)
    rng = np.random.default_rng(seed)
    if bumps_m is not None:
        add_bumps(client, rng, bumps_m)
    robot = load_a1(client)
    ctrl = controller or make_locomotion(LocomotionConfig())
    driver = A1Driver(client, robot, ctrl)
    imu = LinkImu(client, robot.body_id, A1_IMU_LINK_ID, rng)
    return WalkWorld(client, robot, ctrl, driver, imu)
