"""The simulation: one PyBullet DIRECT client at the physics rate with the world, the A1, the Husky,
the sensors and the clock; the A1's motion source is injected (`BaseMotion`), kinematic by default.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pybullet as pb

from msotq.calibration import Calibration
from msotq.config import MsotqConfig
from msotq.config.sim import SimConfig
from msotq.errors import SimError
from msotq.sim.a1_motion import KinematicFollower
from msotq.sim.actors import Actors
from msotq.sim.raycast import EmbreeCaster, PybulletCaster, RayCaster
from msotq.sim.robots import A1_IMU_LINK_ID, SENSOR_RAY_MASK, RobotHandle, load_a1, load_husky
from msotq.sim.sensors import GRAVITY_MPS2, Imu, ImuTruth, Lidar, RgbdCamera, RgbdFrame, StereoCamera, fire_ticks, sensor_calibration
from msotq.sim.shading import RayShader, atlas_rgb
from msotq.sim.target_motion import TargetMotion, target_path
from msotq.sim.world_spec import WorldBodies, WorldSpec, build_world_spec, spawn_world
from msotq.types import ImuSample, LidarScan, StereoPair

ALL_SENSORS = frozenset({"lidar", "rgbd", "stereo", "imu"})
TARGET_REFLECTIVITY = 0.85
ACTOR_REFLECTIVITY = {"pedestrian": 0.45, "distractor": TARGET_REFLECTIVITY}  # the look-alike's is the target's


class BaseMotion(Protocol):
    """What moves the A1's base: the walking controller or a scripted motion."""

    def before_step(self, sim: "Simulation", t_s: float) -> None:
        """Called with the current time, before the physics step from t to t + dt."""

    def after_step(self, sim: "Simulation", t_s: float) -> None:
        """Called with the new time, after the physics step."""


@dataclass(frozen=True)
class GroundTruth:
    """Simulator ground truth at one physics tick: for evaluation only, never for estimation."""

    t_s: float
    T_world_base: np.ndarray
    T_world_imu: np.ndarray
    T_world_lidar: np.ndarray
    T_world_cam_left: np.ndarray
    T_world_cam_right: np.ndarray
    T_world_cam_rgbd: np.ndarray
    T_world_target: np.ndarray
    v_world_base_mps: np.ndarray  # linear velocity of the base origin
    v_world_imu_mps: np.ndarray  # linear velocity of the imu frame's origin


@dataclass(frozen=True)
class SimStep:
    """What fired at one physics tick. `gt` is ground truth (evaluation only)."""

    tick: int
    t_s: float
    imu: tuple[ImuSample, ...]
    lidar: LidarScan | None
    rgbd: RgbdFrame | None
    stereo: StereoPair | None
    gt: GroundTruth


@contextlib.contextmanager
def _quiet_c_stdout() -> Iterator[None]:
    """Silence what C code writes to the process's stdout (file descriptor 1) meanwhile."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no usable descriptor 1: nothing to silence
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def _T(pos: object, quat_xyzw: object) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.array(pb.getMatrixFromQuaternion(quat_xyzw)).reshape(3, 3)
    T[:3, 3] = pos
    return T


class Simulation:
    def __init__(self, cfg: MsotqConfig | SimConfig, seed: int, horizon_s: float = 600.0,
                 base_motion: BaseMotion | None = None, sensors: frozenset[str] = ALL_SENSORS) -> None:
        self.cfg: SimConfig = cfg.sim if isinstance(cfg, MsotqConfig) else cfg
        c = self.cfg
        unknown = set(sensors) - ALL_SENSORS
        if unknown:
            raise ValueError(f"Simulation: unknown sensors {sorted(unknown)}; expected a subset of {sorted(ALL_SENSORS)}")
        self.sensors = frozenset(sensors)
        self.seed = seed
        self.horizon_s = horizon_s
        # Independent streams, so that switching a sensor off does not change the others' noise; a new
        # stream goes last, which leaves the earlier ones as they were.
        ss = np.random.SeedSequence([seed, 20261213])
        r_world, r_target, r_lidar, r_rgbd, r_imu, r_actors = (np.random.default_rng(s) for s in ss.spawn(6))
        self.client = pb.connect(pb.DIRECT)
        if self.client < 0:
            raise SimError("PyBullet: cannot open a DIRECT client")
        self.dt_s = 1.0 / c.physics_rate_hz
        pb.setGravity(0, 0, -GRAVITY_MPS2, physicsClientId=self.client)
        pb.setTimeStep(self.dt_s, physicsClientId=self.client)
        self.spec: WorldSpec = build_world_spec(c.world, seed)
        self.bodies: WorldBodies = spawn_world(self.client, self.spec, r_world, c.world.texture_px,
                                               c.world.texture_variants, c.world.texture_cache_dir or None)
        with _quiet_c_stdout():  # husky.urdf makes Bullet print a warning per link lacking inertia
            self.husky: RobotHandle = load_husky(self.client, self.spec.husky_start_xyyaw[:2],
                                                 self.spec.husky_start_xyyaw[2])
        husky_height_m = self._settled_husky_height()  # before the A1 exists: it would sag meanwhile
        self.a1: RobotHandle = load_a1(self.client, self.spec.a1_start_xyyaw[:2], self.spec.a1_start_xyyaw[2])
        self.bodies.reflectivity[self.husky.body_id] = TARGET_REFLECTIVITY
        # The cameras never see the A1's own body, yet the renderer spends ~100 ms a frame on its
        # meshes: hide them (alpha 0). Rays use collision shapes and are unaffected.
        for link in range(-1, pb.getNumJoints(self.a1.body_id, physicsClientId=self.client)):
            pb.changeVisualShape(self.a1.body_id, link, rgbaColor=[1, 1, 1, 0], physicsClientId=self.client)
        self.bodies.reflectivity[self.a1.body_id] = 0.5

        path, route = target_path(self.spec, c.target, r_target, horizon_s)
        self.base_motion: BaseMotion = base_motion or KinematicFollower(
            c.a1_motion, self.spec.a1_start_xyyaw, path, c.physics_rate_hz, horizon_s)
        yield_m = c.target.yield_distance_m if getattr(self.base_motion, "target_waits_for_a1", False) else 0.0
        self.target = TargetMotion(path, route, husky_height_m, yield_distance_m=yield_m)
        with _quiet_c_stdout():  # the humanoid's URDF makes Bullet print a warning per spherical joint
            self.actors = Actors(self.client, self.spec, c.actors, c.target, route, husky_height_m, r_actors, horizon_s,
                                 self.bodies.floor_id)
        for b, kind in self.actors.body_kinds.items():
            self.bodies.reflectivity[b] = ACTOR_REFLECTIVITY[kind]

        # The A1's imu_link, fixed to the trunk, read off the model once: the IMU's mount unless configured.
        base_pos, base_q = pb.getBasePositionAndOrientation(self.a1.body_id, physicsClientId=self.client)
        ls = pb.getLinkState(self.a1.body_id, A1_IMU_LINK_ID, computeForwardKinematics=1, physicsClientId=self.client)
        T_base_imu_urdf = np.linalg.inv(_T(base_pos, base_q)) @ _T(ls[4], ls[5])
        self.calibration: Calibration = sensor_calibration(c, T_base_imu_urdf)
        self._imu_at_urdf_link = c.mounts.imu_from_urdf

        self.lidar = Lidar.from_config(c, r_lidar, self._ray_caster())
        camera_caster = self._camera_caster()
        shader = self.colour_shader(camera_caster) if camera_caster is not None and c.camera_colour == "rays" else None
        self.rgbd = RgbdCamera.from_config(c, r_rgbd, camera_caster, shader)
        # The Embree casters, which a hidden target must be taken out of (Bullet's follow its flags).
        self.embree_casters = tuple(x for x in (self.lidar.caster, self.rgbd.caster) if isinstance(x, EmbreeCaster))
        self.stereo = StereoCamera.from_config(c, camera_caster, shader)
        self.imu = Imu.from_config(c, r_imu)
        self.tick = 0
        self.latest_imu: ImuSample | None = None  # the newest IMU sample of the current tick, if any
        # Time spent per component (wall and process CPU; the CPU includes ray-cast threads).
        self.timing_s: dict[str, float] = {k: 0.0 for k in ("physics", "motion", "lidar", "rgbd", "stereo", "imu", "gt")}
        self._actors_due_s = 0.0  # simulated time the actors have still to be moved on by
        if self.actors.body_ids:
            self.timing_s["actors"] = 0.0
        self.timing_cpu_s: dict[str, float] = dict(self.timing_s)
        self._lap_wall = self._lap_cpu = 0.0

        self.target.apply(self.client, self.husky.body_id, self.husky.joint_ids)
        self.base_motion.after_step(self, 0.0)

    def _ray_caster(self) -> RayCaster:
        """The LiDAR's caster: the world and the Husky (its rays leave out the A1, as SENSOR_RAY_MASK does)."""
        if self.cfg.backend == "pybullet":
            return PybulletCaster(self.client, SENSOR_RAY_MASK, self.cfg.lidar.ray_threads)
        b = self.bodies
        return EmbreeCaster.from_collision_shapes(self.client, [b.floor_id, *b.wall_ids, *b.block_ids],
                                                  [self.husky.body_id, *self.actors.body_ids], reach_m=self.actors.reach_m,
                                                  plane_half_size_m=self.spec.arena_size_m + self.cfg.lidar.max_range_m)

    def _camera_caster(self) -> EmbreeCaster | None:
        """The cameras' caster (None: the renderer's): on Embree, what the renderer draws, the floor's and
        boxes' visual meshes and the Husky's (the A1 is drawn transparent), for depth and mask, and colour."""
        if self.cfg.backend == "pybullet" or not (self.cfg.rgbd.depth_by_rays or self.cfg.camera_colour == "rays"):
            return None
        caster = self.visual_caster()
        caster.world_by_footprints = self.cfg.camera_world_cast == "footprints"
        return caster

    def visual_caster(self) -> EmbreeCaster:
        """An Embree caster over what the renderer draws."""
        return EmbreeCaster.from_visual_shapes(
            self.client, [(t, b) for (t, _), b in zip(self.bodies.mesh_triangles, self.bodies.mesh_ids)],
            [self.husky.body_id, *self.actors.body_ids], self.actors.reach_m)

    def colour_shader(self, caster: EmbreeCaster) -> RayShader:
        """The tiny renderer's shading of `caster`'s hits (a `visual_caster`): atlas texels and URDF colours."""
        meshes = dict(zip(self.bodies.mesh_ids, self.bodies.mesh_triangles))
        return RayShader.from_caster(self.client, caster, meshes, atlas_rgb(self.bodies.atlas_path))

    @property
    def t_s(self) -> float:
        return self.tick * self.dt_s

    def _settled_husky_height(self) -> float:
        """Let the Husky settle on its wheels once, to find the height of its base at rest."""
        for _ in range(300):
            pb.stepSimulation(physicsClientId=self.client)
        z = pb.getBasePositionAndOrientation(self.husky.body_id, physicsClientId=self.client)[0][2]
        return float(z)

    def ground_truth(self) -> GroundTruth:
        body, cl = self.a1.body_id, self.client
        pos, q = pb.getBasePositionAndOrientation(body, physicsClientId=cl)
        T_wb = _T(pos, q)
        cal = self.calibration
        v_base, w_base = (np.array(v) for v in pb.getBaseVelocity(body, physicsClientId=cl))
        if self._imu_at_urdf_link:
            ls = pb.getLinkState(body, A1_IMU_LINK_ID, computeLinkVelocity=1, computeForwardKinematics=1,
                                 physicsClientId=cl)
            v_imu = np.array(ls[6])
        else:  # a point fixed to the trunk: v + ω × r
            v_imu = v_base + np.cross(w_base, T_wb[:3, :3] @ cal.T_base_imu[:3, 3])
        return GroundTruth(self.t_s, T_wb, T_wb @ cal.T_base_imu, T_wb @ cal.T_base_lidar, T_wb @ cal.T_base_cam_left,
                           T_wb @ cal.T_base_cam_right, T_wb @ cal.T_base_cam_rgbd, self.target.pose(),
                           v_base, v_imu)

    @staticmethod
    def imu_truth(gt: GroundTruth) -> ImuTruth:
        """The IMU model's input at one tick: the imu frame's pose and velocity."""
        return ImuTruth(gt.t_s, gt.T_world_imu[:3, :3], gt.T_world_imu[:3, 3], gt.v_world_imu_mps)

    def step(self) -> SimStep:
        """Sense the current tick, then advance the physics one tick."""
        c, n, t = self.cfg, self.tick, self.t_s
        lap = self._lap
        lap(None)
        gt = self.ground_truth()
        lap("gt")
        imu: tuple[ImuSample, ...] = ()
        self.latest_imu = None
        if "imu" in self.sensors:
            imu = tuple(self.imu.process(self.imu_truth(gt)))
            self.latest_imu = imu[-1] if imu else None
            lap("imu")
        scan = None
        if "lidar" in self.sensors:
            scan = self.lidar.process(n, gt.T_world_lidar, self.bodies.reflectivity)
            if scan is not None and (c.faults.lidar_out(scan.stamp_s) or c.faults.lidar_out(scan.end_stamp_s)):
                scan = None
            lap("lidar")
        rgbd = None
        blackout = c.faults.camera_out(t)
        if "rgbd" in self.sensors and fire_ticks(c.rgbd.rate_hz, c.physics_rate_hz, n):
            rgbd = self.rgbd.process(self.client, t, gt.T_world_cam_rgbd, blackout)
            lap("rgbd")
        stereo = None
        if "stereo" in self.sensors and fire_ticks(c.stereo.rate_hz, c.physics_rate_hz, n):
            left = None
            if rgbd is not None and self.stereo.shares_rgbd_render(self.rgbd) and not blackout:
                left = np.asarray(rgbd.color.pixels)  # same optical frame and time: reuse the render
            stereo = self.stereo.process(self.client, t, gt.T_world_cam_left, gt.T_world_cam_right, left, blackout)
            lap("stereo")

        self.base_motion.before_step(self, t)
        lap("motion")
        pb.stepSimulation(physicsClientId=self.client)
        lap("physics")
        self.tick += 1
        a1_xy = None  # only a Husky that waits for the A1 needs to know where it is
        if self.target.yield_distance_m > 0.0:
            a1_xy = np.asarray(pb.getBasePositionAndOrientation(self.a1.body_id, physicsClientId=self.client)[0][:2])
        if self.actors.body_ids:  # the target also waits rather than drive into an actor
            near_a1 = [(a1_xy, self.target.yield_distance_m)] if a1_xy is not None else []
            waited = self.target.waiting and self.target.blocked_by >= len(near_a1)  # for an actor
            self.target.advance_among(self.dt_s, near_a1 + self.actors.keep_clear(self.dt_s, waited))
        else:
            self.target.advance(self.dt_s, a1_xy)
        self.target.apply(self.client, self.husky.body_id, self.husky.joint_ids)
        self.base_motion.after_step(self, self.t_s)
        lap("motion")
        if self.actors.body_ids:
            self._actors_due_s += self.dt_s
            if fire_ticks(c.actors.update_rate_hz, c.physics_rate_hz, self.tick):
                if a1_xy is None:
                    a1_xy = np.asarray(pb.getBasePositionAndOrientation(self.a1.body_id, physicsClientId=self.client)[0][:2])
                self.actors.advance(self._actors_due_s, a1_xy, self.target.pose()[:2, 3])
                self.actors.apply()
                self._actors_due_s = 0.0
            lap("actors")
        return SimStep(n, t, imu, scan, rgbd, stereo, gt)

    def _lap(self, name: str | None) -> None:
        """Charge the wall and CPU time since the last lap to `name` (None: start the laps)."""
        w, p = time.perf_counter(), time.process_time()
        if name is not None:
            self.timing_s[name] += w - self._lap_wall
            self.timing_cpu_s[name] += p - self._lap_cpu
        self._lap_wall, self._lap_cpu = w, p

    def close(self) -> None:
        if self.client >= 0:
            pb.disconnect(physicsClientId=self.client)
            self.client = -1

    def __enter__(self) -> "Simulation":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
