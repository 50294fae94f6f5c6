"""The closed loop: simulator → sensors → fused SLAM → detection and tracking → occupancy
and the peacock planner → MPC → trot controller → simulator.

`Mission` owns the clock (the simulator's) and wires the stages; each stage sees only sensor
data and the other stages' estimates. Simulator ground truth is logged beside the estimates
for `msotq.eval` alone: the evaluation maps estimates into the simulator's world through
the A1's first pose (evo's `--align_origin`), which no stage ever sees.
"""

from __future__ import annotations

import itertools
import json
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from msotq.config import MsotqConfig, save_config
from msotq.eval.machine import cpu_facts
from msotq.types import ImuBatch, ImuSample, PoseEstimate, TargetState, TrackStatus, VelocityCommand

log = logging.getLogger(__name__)

STAGES = ("slam", "detector", "target", "occupancy", "planner", "mpc", "locomotion")
RECORD_STAGE = "record"  # `--record`'s writers: timed, but not part of the stack
# Between the trot controller's ticks the motors close its last command's PD on fresh
# encoder readings: on the A1 that is its motor drivers' firmware, not the robot's computer,
# so it is timed with the simulator (`sim_cpu_s_per_sim_s`), not the stack. So are the
# encoder reads and torque writes themselves (pybullet's getJointStates and
# setJointMotorControlArray): the simulator's sensor and actuator I/O, as its ray casts and
# renders are for the other sensors.
MOTOR_STAGE = "motor_drivers"


def mission_planning_config(cfg: MsotqConfig):
    """The planner's map in the fused world frame, whose origin is the base at start-up: the
    floor lies the trot's body height below it (a robot constant, not a measurement of the
    world), and the map must reach across the arena from wherever the A1 starts."""
    occ = cfg.planning.occupancy
    h = cfg.locomotion.gait.body_height_m
    reach = cfg.sim.world.arena_size_m + 2.0
    lo, hi = occ.bounds_min_m, occ.bounds_max_m
    res = occ.resolution_m

    def on_grid(z: float) -> float:  # the cache's cells must coincide with the OctoMap's keys
        return float(np.round(z / res) * res)

    occ = occ.model_copy(update={"ground_z_m": occ.ground_z_m - h,
                                 "bounds_min_m": (on_grid(min(lo[0], -reach)), on_grid(min(lo[1], -reach)), on_grid(lo[2] - h)),
                                 "bounds_max_m": (on_grid(max(hi[0], reach)), on_grid(max(hi[1], reach)), on_grid(hi[2] - h))})
    return cfg.planning.model_copy(update={"occupancy": occ})


class StageClock:
    """Wall and CPU seconds per stage. CPU is `process_time` (so the detector's ONNX threads
    count), the figure a shared machine does not inflate. A stage timed inside another (the
    OctoMap insertion a keyframe triggers, the pose a detection asks for) is charged to itself
    alone: the outer stage's clock pauses meanwhile."""

    def __init__(self, stages: tuple[str, ...]) -> None:
        self.wall_s = {k: 0.0 for k in stages}
        self.cpu_s = {k: 0.0 for k in stages}
        self._open: list[list] = []  # [stage, wall mark, cpu mark], innermost last
        # A worker thread's CPU clock, read while it has work in flight: process time minus
        # the worker's is the CPU of the stages on this thread, and the worker's own work is
        # charged to its stage by whoever collects it (`charge_cpu`).
        self._worker_cpu = None
        self._worker_cpu_s = 0.0

    def track_worker(self, cpu_clock) -> None:
        """Subtract `cpu_clock()` (a thread's CPU seconds) from the stages while it runs; None
        when its work is collected (its clock stands still until the next job)."""
        if self._worker_cpu is not None:
            self._worker_cpu_s = self._worker_cpu()
        self._worker_cpu = cpu_clock
        if cpu_clock is not None:
            self._worker_cpu_s = cpu_clock()

    def charge_cpu(self, stage: str, cpu_s: float) -> None:
        self.cpu_s[stage] += cpu_s

    def cpu_now(self) -> float:
        """CPU seconds of this thread's stages so far (process time less the worker's)."""
        if self._worker_cpu is not None:
            self._worker_cpu_s = self._worker_cpu()
        return time.process_time() - self._worker_cpu_s

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        self._switch(stage)
        try:
            yield
        finally:
            self._switch(None)

    def _switch(self, entering: str | None) -> None:
        w, c = time.perf_counter(), self.cpu_now()
        if self._open:
            top = self._open[-1]
            self.wall_s[top[0]] += w - top[1]
            self.cpu_s[top[0]] += c - top[2]
        if entering is None:
            self._open.pop()
            if self._open:
                self._open[-1][1:] = [w, c]
        else:
            self._open.append([entering, w, c])


class TimedMotion:
    """Wraps the A1's motion source to account its compute (the trot controller's ticks,
    "locomotion") apart from the simulator's physics, for the per-stage compute report. The
    rest of the A1's driver (the motors' PD between the controller's ticks, the encoder reads
    and torque writes) goes to MOTOR_STAGE."""

    def __init__(self, inner, clock: StageClock) -> None:
        self.inner = inner
        self.clock = clock
        self.target_waits_for_a1 = getattr(inner, "target_waits_for_a1", False)
        self._controller_timer = lambda: clock("locomotion")

    def before_step(self, sim, t_s: float) -> None:
        driver = getattr(self.inner, "driver", None)
        if driver is None:  # the first tick makes the driver
            with self.clock("locomotion"):
                self.inner.before_step(sim, t_s)
            if getattr(self.inner, "driver", None) is not None:
                self.inner.driver.controller_timer = self._controller_timer
            return
        with self.clock(MOTOR_STAGE):
            self.inner.before_step(sim, t_s)

    def after_step(self, sim, t_s: float) -> None:
        self.inner.after_step(sim, t_s)


class TargetHider:
    """Fault injection: the target vanishes from every sensor (rendering and rays) for a while."""

    def __init__(self, client: int, body_id: int) -> None:
        import pybullet as pb

        self.client, self.body_id = client, body_id
        self.hidden = False
        self._rgba = {row[1]: row[7] for row in pb.getVisualShapeData(body_id, physicsClientId=client)}
        self._groups = {}
        for link in range(-1, pb.getNumJoints(body_id, physicsClientId=client)):
            self._groups[link] = None

    def set_hidden(self, hidden: bool) -> None:
        import pybullet as pb

        from msotq.sim.robots import ALL_GROUPS, TARGET_GROUP

        if hidden == self.hidden:
            return
        for link in self._groups:
            # Group 0 matches no ray mask; the Husky is moved kinematically, so physics is unaffected.
            pb.setCollisionFilterGroupMask(self.body_id, link, 0 if hidden else TARGET_GROUP, ALL_GROUPS,
                                           physicsClientId=self.client)
            rgba = self._rgba.get(link, (1, 1, 1, 1))
            pb.changeVisualShape(self.body_id, link, rgbaColor=[rgba[0], rgba[1], rgba[2], 0.0 if hidden else rgba[3]],
                                 physicsClientId=self.client)
        self.hidden = hidden


@dataclass
class MissionLog:
    """Time series at the log rate. `gt_*` and `visible_gt` are ground truth (evaluation only)."""

    t_s: list[float] = field(default_factory=list)
    est_T_world_base: list[np.ndarray] = field(default_factory=list)
    gt_T_world_base: list[np.ndarray] = field(default_factory=list)
    est_target_xyz: list[np.ndarray] = field(default_factory=list)
    gt_target_xyz: list[np.ndarray] = field(default_factory=list)
    track_status: list[str] = field(default_factory=list)
    detected: list[bool] = field(default_factory=list)
    visible_gt: list[bool] = field(default_factory=list)
    planner_mode: list[str] = field(default_factory=list)
    command: list[tuple[float, float, float]] = field(default_factory=list)
    in_collision: list[bool] = field(default_factory=list)
    # SLAM health: keyframes so far, those without a LiDAR / VO measurement, and how old the
    # keyframe is that the IMU propagates the pose from (seconds of dead reckoning).
    keyframes: list[int] = field(default_factory=list)
    keyframes_without_lio: list[int] = field(default_factory=list)
    keyframes_without_vo: list[int] = field(default_factory=list)
    pose_age_s: list[float] = field(default_factory=list)


@dataclass
class MissionResult:
    out_dir: Path
    report: dict
    files: dict[str, Path]
    interrupted: bool = False


class Mission:
    """One closed-loop run. `step()` advances one physics tick; `run()` the whole duration."""

    def __init__(self, cfg: MsotqConfig, seed: int, duration_s: float) -> None:
        from msotq.control.mpc import VelocityMpc
        from msotq.locomotion.controller import Locomotion
        from msotq.perception.detector import Detector
        from msotq.perception.lidar_follow import LidarTargetFollower
        from msotq.perception.target_locator import TargetLocator
        from msotq.perception.tracker import TargetTracker
        from msotq.planning.planner import Planner
        from msotq.sim.a1_motion import WalkingMotion
        from msotq.sim.simulation import Simulation
        from msotq.slam.fused_driver import FusedDriver
        from msotq.slam.fusion import FusionGraph
        from msotq.slam.lio import LioOdometry
        from msotq.slam.lidar_driver import LidarOdometryDriver
        from msotq.slam.vo import StereoVO
        from msotq.slam.vo_driver import StereoOdometryDriver

        self.cfg = cfg
        self.duration_s = duration_s
        # The A1 stands, all four feet down, until it is given commands: the LIO and the
        # fusion level their worlds from the IMU meanwhile, and the trot in place shook it
        # (accel std 2.3 m/s², the world tilted 0.76°; standing 0.18 m/s² and 0.3°: bench.imu_init).
        self.locomotion = Locomotion.from_config(cfg.locomotion, startup_settle_s=cfg.mission.startup_s)
        self.clock = StageClock(STAGES + (RECORD_STAGE, MOTOR_STAGE))
        self.motion = TimedMotion(WalkingMotion(self.locomotion), self.clock)
        self.sim = Simulation(cfg, seed, horizon_s=duration_s + 10.0, base_motion=self.motion)
        cal = self.sim.calibration
        self.calibration = cal
        self.slam = FusedDriver(LidarOdometryDriver(LioOdometry.from_config(cfg.lio, cal, mode="lio")),
                                StereoOdometryDriver(StereoVO.from_config(cfg, cal, use_imu=True)),
                                FusionGraph.from_config(cfg.fusion, cal), cal.T_base_lidar, has_stereo=True)
        self.slam.cpu_clock = self.clock.cpu_now  # its parts, without the detector's thread
        self.detector = Detector.from_config(cfg)
        self.locator = TargetLocator.from_config(cfg)
        self.tracker = TargetTracker.from_config(cfg)
        self.lidar_follower = LidarTargetFollower.from_config(cfg) if cfg.perception.lidar_follow.enabled else None
        self.lidar_fixes = 0  # tracker updates that came from the LiDAR follower
        self.lidar_search_fixes = 0  # ... and from its search for a LOST track
        self._search_fix = None  # the search's fix from the last sweep, for the next tracker update
        self._cells_at_last_fix = None  # the occupancy cache when the track last had a fix (`_static_for_search`)
        self.planner = Planner.from_config(mission_planning_config(cfg))
        self.mpc = VelocityMpc.from_config(cfg.planning.mpc)
        self.hider = TargetHider(self.sim.client, self.sim.husky.body_id)
        self.obstacle_ids = frozenset(self.sim.bodies.wall_ids + self.sim.bodies.block_ids)
        self._wall_ids = frozenset(self.sim.bodies.wall_ids)

        m = cfg.mission
        phys = cfg.sim.physics_rate_hz
        self._plan_every = max(1, round(phys / m.plan_rate_hz))
        self._log_every = max(1, round(phys / m.log_rate_hz))
        self._detect_period_s = 1.0 / m.detect_rate_hz
        self._occ_period_s = 1.0 / m.occupancy_rate_hz
        self._depth_occ_period_s = 1.0 / m.depth_occupancy_rate_hz
        self._imu_recent: deque[ImuSample] = deque(maxlen=int(2 * cfg.sim.imu.rate_hz))
        self._recent_scans: deque = deque(maxlen=8)
        self._last_detect_s = -np.inf
        self._last_occ_s = -np.inf
        self._last_depth_occ_s = -np.inf
        self._last_refresh_s = -np.inf
        self._u_prev = np.zeros(3)
        self._pose: PoseEstimate | None = None
        self._pose_stamp_s: float | None = None
        self._t_now = 0.0
        self.target: TargetState | None = None
        self.keyframes: list[PoseEstimate] = []
        self.log = MissionLog()
        self.events: list[dict] = []
        self._last_detected = False
        self._collision_prev = False
        self.collisions = 0
        self._target_contact_prev = False
        self.target_contacts = 0  # the A1 touching the Husky: not an obstacle, but unsafe
        self._hidden_prev = False
        self._faults_prev = {"lidar dropout": False, "camera blackout": False}
        self._detect_pool = None
        self._detect_job = None  # the detector's future for this tick
        if m.detector_thread:
            self._detect_pool = ThreadPoolExecutor(1, thread_name_prefix="msotq-detector",
                                                   initializer=self._note_worker_clock)
            self._detect_pool.submit(int).result()  # started, and its CPU clock known
        self._last_plan = None
        self.recorder = None  # `--record`: a msotq.eval.run_recording.RunRecorder, fed from the hooks below

    # -- the loop --------------------------------------------------------------------------
    def step(self) -> None:
        clock = self.clock
        m = self.cfg.mission
        hidden = m.target_hidden(self.sim.t_s)
        if hidden != self._hidden_prev:
            self.hider.set_hidden(hidden)
            self.events.append({"t_s": self.sim.t_s, "event": "target hidden" if hidden else "target shown"})
            self._hidden_prev = hidden
        self._note_sensor_faults(self.sim.t_s)
        s = self.sim.step()
        t = s.t_s
        detect_due = s.rgbd is not None and t - self._last_detect_s >= self._detect_period_s - 1e-9
        if detect_due and self._detect_pool is not None:
            # The boxes depend on the image alone: found while the SLAM stage runs.
            self.clock.track_worker(self._worker_cpu_clock)
            self._detect_job = self._detect_pool.submit(self._detect_in_worker, s.rgbd.color)

        # SLAM starts once the A1 has landed and stands: the IMU initialisation wants rest.
        if t >= m.slam_start_s:
            with clock("slam"):
                for sample in s.imu:
                    self._imu_recent.append(sample)
                    self._on_keyframe(self.slam.feed(sample))
                # The first sweep and stereo pair wait imu_init_s: the LIO and the fusion level
                # their worlds from the mean specific force before their first keyframe.
                camera_lidar = t >= m.slam_start_s + m.imu_init_s
                if s.stereo is not None and camera_lidar:
                    self._on_keyframe(self.slam.feed(s.stereo))
                if s.lidar is not None and camera_lidar:
                    est = self.slam.feed(s.lidar)
                    # As the LIO has just de-skewed it (`mission.deskew_sweeps`).
                    self._recent_scans.append(self.slam.last_sweep if m.deskew_sweeps else s.lidar)
                    self._on_keyframe(est)
        self._pose_stamp_s = None  # the IMU-propagated pose is computed when a stage asks
        self._t_now = t
        if self.recorder is not None:
            pose = self.pose if s.lidar is not None else None
            with clock(RECORD_STAGE):
                self.recorder.sensors(s, pose)

        if detect_due:
            self._last_detect_s = t
            self._detect(s)

        if t - self._last_refresh_s >= self.cfg.mission.occupancy_refresh_period_s:
            # The planner's dense cache is rebuilt from the whole tree: slower than inserting,
            # so it runs at its own, lower rate.
            self._last_refresh_s = t
            with clock("occupancy"):
                self.planner.occupancy.refresh()
        if s.tick % self._plan_every == 0:
            self._plan(t)
        if s.tick % self._log_every == 0:
            self._log(s)

    def _note_sensor_faults(self, t: float) -> None:
        """Events for the injected sensor faults (the stages see only their effect: no sweeps,
        black frames)."""
        f = self.cfg.sim.faults
        for name, now in (("lidar dropout", f.lidar_out(t)), ("camera blackout", f.camera_out(t))):
            if now != self._faults_prev[name]:
                self.events.append({"t_s": t, "event": f"{name} {'start' if now else 'end'}"})
                self._faults_prev[name] = now

    @property
    def pose(self) -> PoseEstimate | None:
        """The fused pose now: the last keyframe propagated with the IMU (None before the first)."""
        if not self.slam.graph.initialised:
            return None
        if self._pose_stamp_s != self._t_now:
            with self.clock("slam"):
                t_kf = self.slam.graph.keyframe_stamp_s
                since = list(itertools.dropwhile(lambda x: x.stamp_s <= t_kf, self._imu_recent))
                self._pose = self.slam.graph.predict(self._t_now, ImuBatch.from_samples(since))
                self._pose_stamp_s = self._t_now
        return self._pose

    def _on_keyframe(self, est: PoseEstimate | None) -> None:
        if est is None:
            return
        self.keyframes.append(est)
        insert = est.stamp_s - self._last_occ_s >= self._occ_period_s - 1e-9
        searching = self._searching(est.stamp_s)
        if not (insert or searching):
            return
        scan = next((sc for sc in reversed(self._recent_scans) if abs(sc.end_stamp_s - est.stamp_s) < 1e-6), None)
        if scan is None:
            return
        exclusion = self._target_exclusion(est)
        if searching:
            # Before the sweep enters the map: what it shows that the map did not hold moves.
            with self.clock("target"):
                fix = self.lidar_follower.search(scan, est, self.calibration.T_base_lidar, self.target, est.stamp_s,
                                                 self._static_for_search(est))
            if fix is not None:
                self._search_fix = fix
                # A candidate's points stay out of the map, as a track's do: else the next
                # sweep finds them mapped and the candidate never gets its three fixes.
                exclusion = self._exclusion_around(fix.position_world_m[:2], est)
        if not insert:
            return
        self._last_occ_s = est.stamp_s
        with self.clock("occupancy"):
            # The map merges the ray ends per cell (`occupancy.merge_endpoints`).
            self.planner.occupancy.update_from_scan(scan, est, self.calibration.T_base_lidar, refresh=False,
                                                    **exclusion)
            # Where the A1 stands is floor with its body's volume free, whatever a scan from
            # afar left there: the LiDAR cannot see so near.
            self.planner.occupancy.update_from_footprint(est, refresh=False)

    def _static_test(self, pose: PoseEstimate, cells: np.ndarray | None = None
                     ) -> Callable[[np.ndarray], np.ndarray]:
        """Whether points lie in cells the OctoMap holds occupied, the floor's cells under `pose`
        aside (`lidar_follow.floor_cells_static`): the static world, for the LiDAR follower;
        with `cells`, an earlier copy of the cache, as the map held them then."""
        occ = self.planner.occupancy
        above_z_m = None
        if not self.cfg.perception.lidar_follow.floor_cells_static:
            t = self.cfg.perception.target
            above_z_m = float(pose.T_world_base[2, 3]) - t.base_height_m + t.ground_clearance_m
        return lambda points_world: occ.occupied_above(points_world, above_z_m, cells)

    def _static_for_search(self, pose: PoseEstimate) -> Callable[[np.ndarray], np.ndarray]:
        """The static world as it was when the track last had a fix. The map now will not do:
        while the track is LOST nothing keeps the target's points out of it, so once a sweep
        the search turned down has mapped it, a target that moves a few centimetres a sweep
        stays in its own 0.2 m cells and reads as static from then on."""
        return self._static_test(pose, self._cells_at_last_fix)

    def _searching(self, stamp_s: float) -> bool:
        """Whether the LiDAR looks for the target (`LidarTargetFollower.search`): for a track
        gone LOST, and for one PREDICTED without a fix for `lidar_follow.search_after_s`.
        Waiting for LOST wasted the time in which the prediction had drifted off: in eight of
        the ten losses of the runs at c6efeab (2026-12-23, seeds 1, 4, 5, 7, 9) the track was
        over 1 m off the Husky 1.2-7.1 s before it went LOST (their timelines, ground truth
        for evaluation only)."""
        tgt = self.target
        lf = self.cfg.perception.lidar_follow
        if self.lidar_follower is None or not lf.search_enabled or tgt is None \
                or not np.all(np.isfinite(tgt.position_world_m)):
            return False
        return tgt.status is TrackStatus.LOST or (
            tgt.status is TrackStatus.PREDICTED and stamp_s - tgt.last_seen_stamp_s >= lf.search_after_s)

    def _target_exclusion(self, pose: PoseEstimate) -> dict:
        """Keep the tracked target's own points out of the map (see `OccupancyMap.update`)."""
        tgt = self.target
        if tgt is None or tgt.status not in (TrackStatus.VISIBLE, TrackStatus.PREDICTED):
            return {}
        return self._exclusion_around(tgt.position_world_m[:2], pose)

    def _exclusion_around(self, xy_m: np.ndarray, pose: PoseEstimate) -> dict:
        """The map's exclusion zone around a target position: a disc, up to the target's
        height plus `mission.target_map_exclusion_top_margin_m` above the floor under `pose`."""
        m, t = self.cfg.mission, self.cfg.perception.target
        out = {"exclude_xy_m": xy_m, "exclude_radius_m": m.target_map_exclusion_radius_m}
        if m.target_map_exclusion_top_margin_m is not None:
            floor_z = float(pose.T_world_base[2, 3]) - t.base_height_m
            out["exclude_below_z_m"] = floor_z + t.target_height_m + m.target_map_exclusion_top_margin_m
        return out

    def _note_worker_clock(self) -> None:
        self._worker_clock_id = time.pthread_getcpuclockid(threading.get_ident())

    def _worker_cpu_clock(self) -> float:
        return time.clock_gettime(self._worker_clock_id)

    def _detect_in_worker(self, image) -> tuple[list, float]:
        c0 = time.thread_time()
        dets = self.detector.detect(image)
        return dets, time.thread_time() - c0

    def _detect(self, s) -> None:
        clock = self.clock
        if self._detect_job is not None:
            with clock("detector"):  # on this thread: the wait for the worker, if any
                dets, cpu_s = self._detect_job.result()
            self._detect_job = None
            clock.track_worker(None)
            clock.charge_cpu("detector", cpu_s)
        else:
            with clock("detector"):
                dets = self.detector.detect(s.rgbd.color)
        if self.recorder is not None:
            with clock(RECORD_STAGE):
                self.recorder.detections(s.t_s, s.rgbd.color.pixels, dets)
        pose = self.pose
        with clock("target"):
            meas = None
            last_scan = self._recent_scans[-1] if self._recent_scans else None
            if pose is not None and pose.valid:
                meas = self.locator.process(dets, s.rgbd.depth, self.sim.rgbd.info, self.calibration.T_base_cam_rgbd,
                                            pose, lidar=last_scan, T_base_lidar=self.calibration.T_base_lidar)
            self._last_detected = meas is not None
            prev = self.target
            if (meas is None and self.lidar_follower is not None and last_scan is not None and prev is not None
                    and pose is not None and prev.status in (TrackStatus.VISIBLE, TrackStatus.PREDICTED)):
                # Out of the camera's view but maybe not out of the LiDAR's: carry the track.
                meas = self.lidar_follower.process(last_scan, pose, self.calibration.T_base_lidar, prev, s.t_s,
                                                   self._static_test(pose))
                self.lidar_fixes += meas is not None
            if meas is None and self._search_fix is not None:
                meas = self._search_fix
                self.lidar_search_fixes += 1
            self._search_fix = None  # one sweep, one fix: a fix the camera beat is dropped
            self.target = self.tracker.update(s.t_s, meas)
            if self.target.status is TrackStatus.VISIBLE or self._cells_at_last_fix is None:
                # The track's own points were kept out of the map until now (`_target_exclusion`).
                self._cells_at_last_fix = self.planner.occupancy.cells.copy()
            if (meas is not None and meas.source == "lidar search" and self.target.status is TrackStatus.VISIBLE
                    and prev is not None and prev.status is not TrackStatus.VISIBLE):
                self.events.append({"t_s": s.t_s, "event": "target found on LiDAR"})
        m = self.cfg.mission
        if m.depth_to_occupancy and pose is not None and s.t_s - self._last_depth_occ_s >= self._depth_occ_period_s - 1e-9:
            self._last_depth_occ_s = s.t_s
            with clock("occupancy"):
                self.planner.occupancy.update_from_depth(s.rgbd.depth, self.sim.rgbd.info, pose,
                                                         self.calibration.T_base_cam_rgbd, m.depth_stride_px,
                                                         refresh=False, max_range_m=m.depth_occupancy_max_range_m,
                                                         **self._target_exclusion(pose))

    def _plan(self, t: float) -> None:
        from msotq.planning.planner import pose_xyyaw

        if t < self.cfg.mission.startup_s or self.pose is None:
            return
        pose = self.pose
        with self.clock("target"):
            target = self.target if self.target is not None else self.tracker.update(t, None)
        with self.clock("planner"):
            now = self.locomotion.command
            plan = self.planner.plan(pose, target, VelocityCommand(float(now[0]), float(now[1]), float(now[2]), t))
        if self._last_plan is None or plan.mode != self._last_plan.mode:
            self.events.append({"t_s": t, "event": f"planner {plan.mode.value}", "reason": plan.reason})
        self._last_plan = plan
        with self.clock("mpc"):
            cmd = self.mpc.solve(plan.reference, pose_xyyaw(pose.T_world_base), self._u_prev, t)
        self.locomotion.set_command(cmd)
        self._u_prev = np.array([cmd.v_mps, cmd.s_mps, cmd.omega_radps])
        if self.recorder is not None:
            with self.clock(RECORD_STAGE):
                self.recorder.plan(t, plan, self.planner.scored_library, pose_xyyaw(pose.T_world_base))

    def _log(self, s) -> None:
        import pybullet as pb

        g = self.log
        g.t_s.append(s.t_s)
        g.est_T_world_base.append(np.array(self.pose.T_world_base) if self.pose is not None else np.full((4, 4), np.nan))
        g.gt_T_world_base.append(np.array(s.gt.T_world_base))
        tgt = self.target
        g.est_target_xyz.append(np.array(tgt.position_world_m) if tgt is not None else np.full(3, np.nan))
        g.gt_target_xyz.append(np.array(s.gt.T_world_target[:3, 3]))
        g.track_status.append(tgt.status.value if tgt is not None else TrackStatus.LOST.value)
        g.detected.append(self._last_detected)
        g.visible_gt.append(self._target_visible_gt())
        g.planner_mode.append(self._last_plan.mode.value if self._last_plan is not None else "stop")
        g.command.append(tuple(float(x) for x in self._u_prev))
        contacts = pb.getContactPoints(bodyA=self.sim.a1.body_id, physicsClientId=self.sim.client)
        hits = [c for c in contacts if c[2] in self.obstacle_ids]
        hit = bool(hits)
        if hit and not self._collision_prev:
            self.collisions += 1
            # Which part of the A1 touched what, and in which planner mode: what a user needs
            # to tell a foot clipping a wall in a turn from the body walking into it.
            links = sorted({self._a1_link_name(c[3]) for c in hits})
            kinds = sorted({"wall" if c[2] in self._wall_ids else "block" for c in hits})
            self.events.append({"t_s": s.t_s, "event": "collision", "a1_links": links, "obstacles": kinds,
                                "planner_mode": g.planner_mode[-1]})
        self._collision_prev = hit
        touch = any(c[2] == self.sim.husky.body_id for c in contacts)
        if touch and not self._target_contact_prev:
            self.target_contacts += 1
            self.events.append({"t_s": s.t_s, "event": "target contact"})
        self._target_contact_prev = touch
        g.in_collision.append(hit)
        st = self.slam.stats
        g.keyframes.append(int(st["keyframes"]))
        g.keyframes_without_lio.append(int(st["keyframes_without_lio"]))
        g.keyframes_without_vo.append(int(st["keyframes_without_vo"]))
        g.pose_age_s.append(s.t_s - self.keyframes[-1].stamp_s if self.keyframes else float("nan"))
        if self.recorder is not None:
            pose = self.pose
            with self.clock(RECORD_STAGE):
                self.recorder.state(s.t_s, pose, self.target, s.gt)

    def _a1_link_name(self, link_index: int) -> str:
        import pybullet as pb

        if link_index < 0:
            return "trunk"
        return pb.getJointInfo(self.sim.a1.body_id, link_index, physicsClientId=self.sim.client)[12].decode()

    def _target_visible_gt(self) -> bool:
        """Ground truth for evaluation: the target is in the camera's view and not occluded
        (a ray from the camera reaches it). Used only for the visibility metric."""
        import pybullet as pb

        gt = self.sim.ground_truth()
        if self.hider.hidden:
            return False
        T_cam = gt.T_world_cam_rgbd
        p_cam = np.linalg.inv(T_cam) @ np.append(gt.T_world_target[:3, 3] + [0, 0, 0.15], 1.0)
        if p_cam[2] <= 0.3:
            return False
        info = self.sim.rgbd.info
        u = info.fx * p_cam[0] / p_cam[2] + info.cx
        v = info.fy * p_cam[1] / p_cam[2] + info.cy
        if not (0 <= u < info.width and 0 <= v < info.height) or p_cam[2] > self.cfg.perception.target.max_range_m:
            return False
        hit = pb.rayTest(T_cam[:3, 3].tolist(), (gt.T_world_target[:3, 3] + [0, 0, 0.15]).tolist(),
                         physicsClientId=self.sim.client)[0]
        return hit[0] == self.sim.husky.body_id

    def run(self, progress: bool = True) -> bool:
        """Run to the duration; returns False when interrupted (Ctrl-C): the log stays usable."""
        n_ticks = int(round(self.duration_s * self.cfg.sim.physics_rate_hz))
        self._wall_start = time.perf_counter()
        try:
            if progress:
                from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

                with Progress(TextColumn("track"), BarColumn(), TextColumn("{task.completed:.0f}/{task.total:.0f} s"),
                              TimeRemainingColumn()) as bar:
                    task = bar.add_task("track", total=self.duration_s)
                    for i in range(n_ticks):
                        self.step()
                        if i % 50 == 0:
                            bar.update(task, completed=self.sim.t_s)
            else:
                for _ in range(n_ticks):
                    self.step()
        except KeyboardInterrupt:
            self.events.append({"t_s": self.sim.t_s, "event": "interrupted"})
            return False
        finally:
            self.wall_s = time.perf_counter() - self._wall_start
        return True

    def close(self) -> None:
        if self._detect_pool is not None:
            self._detect_pool.shutdown(wait=True)
        self.sim.close()


def code_version() -> dict:
    """The package version and, from a git checkout, its commit (with "+dirty" for uncommitted
    changes), so that a report says which code made it: a sweep runs for hours while the code
    moves on."""
    import subprocess

    import msotq

    out = {"msotq": msotq.__version__, "git_commit": None}
    here = Path(msotq.__file__).resolve().parent
    try:
        top = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True, cwd=here,
                             timeout=5, check=False).stdout.strip()
        # Only our own checkout: an installed copy inside some other repository (a venv in a
        # user's project) must not report that repository's commit.
        if not top or (Path(top) / "src" / "msotq").resolve() != here:
            return out
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=here,
                                timeout=5, check=False)
        if commit.returncode == 0 and commit.stdout.strip():
            dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "."],
                                   capture_output=True, text=True, cwd=here, timeout=5, check=False)
            out["git_commit"] = commit.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        pass  # not a checkout (an installed wheel), or no git: the version alone
    return out


def write_outputs(mission: Mission, out_dir: Path, interrupted: bool = False) -> MissionResult:
    """Report, figures, trajectories, maps and config of a (possibly interrupted) run."""
    from msotq.eval import report_figures
    from msotq.eval.ape import ape
    from msotq.eval.map_accuracy import map_accuracy
    from msotq.eval.tracking import tracked_mask, tracking_metrics
    from msotq.types import Trajectory
    from msotq.io.pcd import write_pcd
    from msotq.io.tum import write_tum

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {"config.yaml": save_config(mission.cfg, out)}
    g = mission.log
    t = np.asarray(g.t_s)
    report: dict = {"scenario": mission.cfg.sim.world.scenario, "seed": mission.sim.seed,
                    "duration_s": float(mission.sim.t_s), "interrupted": interrupted, "code": code_version(),
                    "machine": cpu_facts()}
    if len(t) < 2:
        report["error"] = "run too short to evaluate"
        (out / "report.json").write_text(json.dumps(report, indent=1))
        files["report.json"] = out / "report.json"
        return MissionResult(out, report, files, interrupted)

    gt_T = np.stack(g.gt_T_world_base)
    est_T = np.stack(g.est_T_world_base)
    have = np.isfinite(est_T[:, 0, 0])
    # Evaluation frame: estimates mapped into the simulator's world through the first pose's
    # position and yaw. Both worlds are gravity-aligned, so only those four degrees of freedom
    # differ (as in 4-DoF VIO evaluation); anchoring the full first pose also carried its
    # roll/pitch error (1.9° on seed 1) into a tilt of the whole run: 0.45 m of apparent
    # height error 12 m from the start, where the estimate itself stayed level.
    i0 = int(np.argmax(have))
    T_sim_est = anchor_yaw_translation(gt_T[i0], est_T[i0]) if have.any() else np.eye(4)
    est_in_sim = np.einsum("ij,njk->nik", T_sim_est, np.where(have[:, None, None], est_T, np.eye(4)))
    tgt_est = np.stack(g.est_target_xyz)
    tgt_est_sim = tgt_est @ T_sim_est[:3, :3].T + T_sim_est[:3, 3]
    tgt_gt = np.stack(g.gt_target_xyz)
    claimed = np.isin(np.asarray(g.track_status), [TrackStatus.VISIBLE.value, TrackStatus.PREDICTED.value])
    tracked = tracked_mask(claimed, tgt_est_sim[:, :2], tgt_gt[:, :2], mission.cfg.mission.tracked_tolerance_m)
    metrics = tracking_metrics(t, tracked, np.asarray(g.visible_gt), gt_T[:, :2, 3], tgt_gt[:, :2])
    report["tracking"] = metrics.to_dict()
    report["detected_fraction"] = float(np.mean(g.detected))
    # Tracker updates the LiDAR follower gave while the camera had no fix (at the detection rate).
    report["lidar_follow_fixes"] = int(mission.lidar_fixes)
    report["lidar_search_fixes"] = int(mission.lidar_search_fixes)
    falls = [e for e in mission.locomotion.events if e.kind == "fall"]
    report["safety"] = {"collisions": mission.collisions, "falls": len(falls),
                        "time_in_collision_s": float(np.sum(g.in_collision) / mission.cfg.mission.log_rate_hz),
                        "target_contacts": mission.target_contacts,
                        "target_yielded_s": float(mission.sim.target.yielded_s)}
    kf = mission.keyframes
    files_traj = {}
    if kf:
        est_traj = Trajectory(np.array([k.stamp_s for k in kf]), np.stack([k.T_world_base for k in kf]))
        files_traj["robot_est.tum"] = write_tum(out / "robot_est.tum", est_traj)
    gt_traj = Trajectory(t, gt_T)
    files_traj["robot_gt.tum"] = write_tum(out / "robot_gt.tum", gt_traj)
    ok_t = np.isfinite(tgt_est_sim[:, 0])
    if ok_t.any():
        files_traj["target_est.tum"] = write_tum(out / "target_est.tum", Trajectory(t[ok_t], _positions_to_poses(tgt_est[ok_t])))
    files_traj["target_gt.tum"] = write_tum(out / "target_gt.tum", Trajectory(t, _positions_to_poses(tgt_gt)))
    files.update(files_traj)
    if kf and len(kf) >= 3:
        try:
            a = ape(gt_traj, est_traj, align=True, max_time_diff_s=0.5 / mission.cfg.mission.log_rate_hz)
            report["slam_ape_m"] = a.to_dict()
        except Exception as e:  # noqa: BLE001 - a report is still written without the APE
            report["slam_ape_m"] = {"error": str(e)}
    report["slam"] = {k: v for k, v in mission.slam.stats.items()}
    report["slam"]["health_bad"] = {src: int(sum(1 for h in mission.slam.health if h.source == src and not h.ok))
                                    for src in ("lio", "vo")}
    sim_t = max(mission.sim.t_s, 1e-9)
    for key, spent in (("compute_s_per_sim_s", mission.clock.wall_s), ("compute_cpu_s_per_sim_s", mission.clock.cpu_s)):
        report[key] = {k: spent[k] / sim_t for k in STAGES}
        report[key]["stack_total"] = sum(spent[k] for k in STAGES) / sim_t
    # The slam stage's parts (`FusedDriver.cpu_s`): the LIO, the VO, the GTSAM graph and the
    # map's scan downsampling; the stage's remainder is the driver's buffering and the IMU
    # propagation of the pose that the other stages ask for.
    report["slam_cpu_s_per_sim_s"] = {k: v / sim_t for k, v in mission.slam.cpu_s.items()}
    report["sim_cpu_s_per_sim_s"] = {k: v / sim_t for k, v in mission.sim.timing_cpu_s.items()}
    # Part of the simulator's "motion" (which times all of the A1's before-step hook).
    report["sim_cpu_s_per_sim_s"][MOTOR_STAGE] = mission.clock.cpu_s[MOTOR_STAGE] / sim_t
    report["sim_s_per_sim_s"] = {k: v / sim_t for k, v in mission.sim.timing_s.items()}
    if mission.recorder is not None:
        report["record"] = {"cpu_s_per_sim_s": mission.clock.cpu_s[RECORD_STAGE] / sim_t, **mission.recorder.summary()}
        files.update(mission.recorder.files)
    report["wall_s"] = float(getattr(mission, "wall_s", float("nan")))
    report["real_time_factor"] = sim_t / report["wall_s"] if report["wall_s"] > 0 else float("nan")
    from msotq.eval.faults import configured_faults, fault_report

    position_error = np.where(have, np.linalg.norm(est_in_sim[:, :3, 3] - gt_T[:, :3, 3], axis=1), np.nan)
    est_xyz_sim = np.where(have[:, None], est_in_sim[:, :3, 3], np.nan)
    files["timeline.csv"] = write_timeline(out / "timeline.csv", g, est_xyz_sim, tgt_est_sim, tracked, position_error)
    report["faults"] = [fault_report(w, t, tracked, np.asarray(g.detected), g.track_status, g.planner_mode, position_error,
                                     np.asarray(g.keyframes), np.asarray(g.keyframes_without_lio), np.asarray(g.pose_age_s))
                        for w in configured_faults(mission.cfg)]
    report["events"] = sorted(mission.events + [{"t_s": e.stamp_s, "event": e.kind, "detail": e.detail}
                                                for e in mission.locomotion.events], key=lambda e: e["t_s"])
    report["locomotion_command_stats"] = {k: v for k, v in vars(mission.locomotion.stats).items()}

    pts = mission.slam.map_points()
    if pts is not None and len(pts):
        files["map.pcd"] = write_pcd(out / "map.pcd", pts)
    try:
        files["octomap.bt"] = mission.planner.occupancy.write_bt(out / "octomap.bt")
    except Exception as e:  # noqa: BLE001
        report["octomap_error"] = str(e)

    obstacles = [(b.center_m[:2], b.half_extents_m[:2], b.yaw_rad) for b in mission.sim.spec.boxes]
    files["top_view.png"] = report_figures.top_view(out / "top_view.png", gt_T[:, :2, 3], tgt_gt[:, :2], obstacles,
                                             est_in_sim[have, :2, 3], title="A1 following the target")
    if pts is not None and len(pts):
        map_sim = pts @ T_sim_est[:3, :3].T + T_sim_est[:3, 3]
        report["map_accuracy"] = map_accuracy(map_sim, mission.sim.spec.boxes)  # evaluation: the true world
        files["map.png"] = report_figures.map_with_trajectories(out / "map.png", map_sim, est_in_sim[have, :3, 3], gt_T[:, :3, 3])
    dist = np.linalg.norm(gt_T[:, :2, 3] - tgt_gt[:, :2], axis=1)
    files["distance.png"] = report_figures.distance_and_visibility(out / "distance.png", t, dist, np.asarray(g.visible_gt),
                                                           mission.cfg.planning.scoring.following_distance_m)
    if isinstance(report.get("slam_ape_m"), dict) and "rmse" in report["slam_ape_m"]:
        files["ape.png"] = report_figures.ape_table(out / "ape.png", {"fused": report["slam_ape_m"]})
    (out / "report.json").write_text(json.dumps(report, indent=1, default=_jsonable))
    files["report.json"] = out / "report.json"
    (out / "report.md").write_text(report_markdown(report))
    files["report.md"] = out / "report.md"
    return MissionResult(out, report, files, interrupted)


def anchor_yaw_translation(T_sim_base: np.ndarray, T_est_base: np.ndarray) -> np.ndarray:
    """T_sim_est that maps the estimate's gravity-aligned world into the simulator's: the yaw
    and position of one pose pair, no roll or pitch."""
    def yaw(T: np.ndarray) -> float:
        return float(np.arctan2(T[1, 0], T[0, 0]))

    dyaw = yaw(T_sim_base) - yaw(T_est_base)
    c, s = np.cos(dyaw), np.sin(dyaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = T_sim_base[:3, 3] - T[:3, :3] @ T_est_base[:3, 3]
    return T


def write_timeline(path: Path, g: MissionLog, est_xyz_sim: np.ndarray, tgt_est_sim: np.ndarray, tracked: np.ndarray,
                   position_error_m: np.ndarray) -> Path:
    """The logged time series, one row per log tick, estimates in the simulator's world
    (the evaluation frame): what the report's figures and fault entries were computed from."""
    import csv

    gt = np.stack(g.gt_T_world_base)[:, :3, 3]
    tgt_gt = np.stack(g.gt_target_xyz)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "est_x_m", "est_y_m", "est_z_m", "gt_x_m", "gt_y_m", "gt_z_m", "pose_error_m",
                    "target_est_x_m", "target_est_y_m", "target_gt_x_m", "target_gt_y_m", "track_status", "tracked",
                    "detected", "visible_gt", "planner_mode", "v_mps", "s_mps", "omega_radps", "in_collision",
                    "keyframes", "keyframes_without_lio", "keyframes_without_vo", "pose_age_s"])
        for i, t in enumerate(g.t_s):
            w.writerow([f"{t:.3f}", *(f"{x:.4f}" for x in est_xyz_sim[i]), *(f"{x:.4f}" for x in gt[i]),
                        f"{position_error_m[i]:.4f}", *(f"{x:.4f}" for x in tgt_est_sim[i, :2]),
                        *(f"{x:.4f}" for x in tgt_gt[i, :2]), g.track_status[i], int(tracked[i]), int(g.detected[i]),
                        int(g.visible_gt[i]), g.planner_mode[i], *(f"{x:.3f}" for x in g.command[i]),
                        int(g.in_collision[i]), g.keyframes[i], g.keyframes_without_lio[i], g.keyframes_without_vo[i],
                        f"{g.pose_age_s[i]:.3f}"])
    return path


def _positions_to_poses(xyz: np.ndarray) -> np.ndarray:
    T = np.tile(np.eye(4), (len(xyz), 1, 1))
    T[:, :3, 3] = xyz
    return T


def _jsonable(o: object) -> object:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _cell(v) -> str:
    if isinstance(v, float):
        return f"{v:.3f}"
    if isinstance(v, (list, tuple)):  # e.g. each reacquisition's time
        return ", ".join(f"{x:.1f}" for x in v) or "–"
    return str(v)


def report_markdown(r: dict) -> str:
    lines = [f"# MSOT-Q run: scenario `{r['scenario']}`, seed {r['seed']}", "",
             f"Simulated {r['duration_s']:.1f} s" + (" (interrupted)" if r.get("interrupted") else "") + ".", ""]
    tr = r.get("tracking", {})
    if tr:
        lines += ["## Tracking", "", "| metric | value |", "|---|---|"]
        lines += [f"| {k} | {_cell(v)} |" for k, v in tr.items()]
        lines += [f"| detected_fraction | {r.get('detected_fraction', float('nan')):.3f} |", ""]
    if "safety" in r:
        sf = r["safety"]
        lines += ["## Safety", "", f"collisions: {sf['collisions']}, falls: {sf['falls']}, "
                  f"contacts with the target: {sf.get('target_contacts', 'n/a')}, "
                  f"the target waited for the A1: {sf.get('target_yielded_s', float('nan')):.1f} s", ""]
    ape = r.get("slam_ape_m", {})
    if "rmse" in ape:
        lines += ["## SLAM APE (fused, aligned) [m]", "", "| MEAN | MEDIAN | MIN | RMSE | MAX |", "|---|---|---|---|---|",
                  f"| {ape['mean']:.3f} | {ape['median']:.3f} | {ape['min']:.3f} | {ape['rmse']:.3f} | {ape['max']:.3f} |", ""]
    acc = r.get("map_accuracy", {})
    if acc.get("n_points"):
        lines += ["## Map (`map.pcd`) against the true surfaces [m]", "",
                  f"| points | median | p90 | p95 | within {acc['within_m']:.2f} m |", "|---|---|---|---|---|",
                  f"| {acc['n_points']} | {acc['median_m']:.3f} | {acc['p90_m']:.3f} | {acc['p95_m']:.3f} | "
                  f"{100 * acc['within_fraction']:.1f} % |", ""]
    comp = r.get("compute_s_per_sim_s", {})
    if comp:
        cpu = r.get("compute_cpu_s_per_sim_s", {})
        lines += ["## Compute (s per simulated s)", "", "| stage | CPU s/s | wall s/s |", "|---|---|---|"]
        lines += [f"| {k} | {cpu.get(k, float('nan')):.3f} | {v:.3f} |" for k, v in comp.items()]
        lines += [f"| slam: {k} | {v:.3f} | |" for k, v in r.get("slam_cpu_s_per_sim_s", {}).items()]
        lines += ["", f"Real-time factor (whole run incl. simulator): {r.get('real_time_factor', float('nan')):.2f}", ""]
    faults = r.get("faults", [])
    if faults:
        lines += ["## Faults", "", "| fault | start [s] | end [s] | tracked during | tracked again after [s] | "
                  "max dead reckoning [s] | max pose error during / after [m] | recovered |", "|---|---|---|---|---|---|---|---|"]
        for f in faults:
            if "slam" not in f:
                lines.append(f"| {f['fault']} | {f['start_s']:.1f} | {f['end_s']:.1f} | {f.get('note', '')} | | | | no |")
                continue
            sl = f["slam"]
            lines.append(f"| {f['fault']} | {f['start_s']:.1f} | {f['end_s']:.1f} | {100 * f['tracked_during_fraction']:.0f}% | "
                         f"{f['tracked_again_after_end_s']:.1f} | {sl['max_dead_reckoning_s']:.1f} | "
                         f"{sl['position_error_max_during_m']:.2f} / {sl['position_error_max_after_m']:.2f} | "
                         f"{'yes' if f['recovered'] else 'no'} |")
        lines += [""] + [f"- {f['fault']}: {f['what_the_stack_did']}" for f in faults if "what_the_stack_did" in f] + [""]
    ev = r.get("events", [])
    if ev:
        lines += ["## Events", ""] + [f"- {e.get('t_s', float('nan')):.2f} s: {e.get('event')}{_event_detail(e)}"
                                      for e in ev[:100]]
    return "\n".join(lines) + "\n"


def _event_detail(e: dict) -> str:
    if e.get("event") == "collision" and "a1_links" in e:
        return f" ({', '.join(e['a1_links'])} on a {'/'.join(e['obstacles'])}, in {e['planner_mode']})"
    return ""


def run_mission(cfg: MsotqConfig, seed: int, duration_s: float, out_dir: str | Path, progress: bool = True,
                record: bool = False) -> MissionResult:
    """Build, run and report one closed-loop mission; on Ctrl-C the report covers what ran.
    `record` also writes the rerun `.rrd` and the MCAP bag (`msotq.eval.run_recording`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    save_config(cfg, out)
    mission = Mission(cfg, seed, duration_s)
    try:
        if record:
            from msotq.eval.run_recording import RunRecorder

            mission.recorder = RunRecorder(out, cfg, mission.calibration)
        completed = mission.run(progress=progress)
        if mission.recorder is not None:
            mission.recorder.close()
        return write_outputs(mission, out, interrupted=not completed)
    finally:
        if mission.recorder is not None:
            mission.recorder.close()
        mission.close()
