"""The closed loop: simulator → sensors → fused SLAM → detection and tracking → occupancy
and the peacock planner → MPC → trot controller → simulator.

`Mission` owns the clock (the simulator's) and wires the stages; each stage sees only sensor
data and the other stages' estimates. Ground truth is logged beside them for `msotq.eval` alone.
"""

from __future__ import annotations

import itertools
import time
from collections import deque

import numpy as np

from msotq.config import MsotqConfig
from msotq.eval.report import RunLog, RunSummary
from msotq.locomotion.factory import make_locomotion
from msotq.locomotion.walking import WalkingMotion
from msotq.mission.detector_worker import DetectorWorker
from msotq.mission.ground_truth import GroundTruthMonitor
from msotq.mission.stack import build_stack
from msotq.mission.stage_clock import MOTOR_STAGE, RECORD_STAGE, STAGES, StageClock, TimedMotion
from msotq.planning.planner import pose_xyyaw
from msotq.sim.fault_injection import TargetHider
from msotq.sim.simulation import Simulation
from msotq.types import ImuBatch, ImuSample, PoseEstimate, TargetState, TrackStatus, VelocityCommand


class Mission:
    """One closed-loop run. `step()` advances one physics tick; `run()` the whole duration."""

    def __init__(self, cfg: MsotqConfig, seed: int, duration_s: float) -> None:
        self.cfg = cfg
        self.duration_s = duration_s
        # The A1 stands until it is given commands: the LIO and the fusion level their worlds
        # from the IMU meanwhile (`bench.imu_init`).
        self.locomotion = make_locomotion(cfg.locomotion, startup_settle_s=cfg.mission.startup_s)
        self.clock = StageClock(STAGES + (RECORD_STAGE, MOTOR_STAGE))
        self.motion = TimedMotion(WalkingMotion(self.locomotion), self.clock)
        self.sim = Simulation(cfg, seed, horizon_s=duration_s + 10.0, base_motion=self.motion)
        self.calibration = self.sim.calibration
        stack = build_stack(cfg, self.calibration)
        self.slam, self.detector, self.locator = stack.slam, stack.detector, stack.locator
        self.tracker, self.gate, self.planner, self.mpc = stack.tracker, stack.gate, stack.planner, stack.mpc
        self.slam.cpu_clock = self.clock.cpu_now  # its parts, without the detector's thread
        self.hider = TargetHider(self.sim.client, self.sim.husky.body_id, self.sim.embree_casters)
        self.ground_truth = GroundTruthMonitor(self.sim, self.hider, cfg.perception.target.max_range_m, cfg.mission)

        m = cfg.mission
        phys = cfg.sim.physics_rate_hz
        self._plan_every = max(1, round(phys / m.plan_rate_hz))
        self._log_every = max(1, round(phys / m.log_rate_hz))
        self._detect_period_s = 1.0 / m.detect_rate_hz
        self._occ_period_s = 1.0 / m.occupancy_rate_hz
        self._depth_occ_period_s = 1.0 / m.depth_occupancy_rate_hz
        self._imu_recent: deque[ImuSample] = deque(maxlen=int(2 * cfg.sim.imu.rate_hz))
        self._recent_scans: deque = deque(maxlen=8)
        self._last_detect_s = self._last_occ_s = self._last_depth_occ_s = self._last_refresh_s = -np.inf
        self._u_prev = np.zeros(3)
        self._pose: PoseEstimate | None = None
        self._pose_stamp_s: float | None = None
        self._t_now = 0.0
        self.target: TargetState | None = None
        self.keyframes: list[PoseEstimate] = []
        self.log = RunLog()
        self.events: list[dict] = []
        self._last_detected = False
        self._last_fix_source = ""  # what fed the tracker at the last detection tick ("" none)
        self._hidden_prev = False
        self._faults_prev = {"lidar dropout": False, "camera blackout": False}
        self.detector_worker = DetectorWorker(self.detector, self.clock) if m.detector_thread else None
        self._last_plan = None
        self.recorder = None  # `--record`: a msotq.eval.run_recording.RunRecorder, fed from the hooks below
        self.wall_s = float("nan")

    # -- the loop --------------------------------------------------------------------------
    def step(self) -> None:
        clock, m = self.clock, self.cfg.mission
        hidden = m.target_hidden(self.sim.t_s)
        if hidden != self._hidden_prev:
            self.hider.set_hidden(hidden)
            self.events.append({"t_s": self.sim.t_s, "event": "target hidden" if hidden else "target shown"})
            self._hidden_prev = hidden
        self._note_sensor_faults(self.sim.t_s)
        s = self.sim.step()
        self.ground_truth.tick(s, self._planner_mode(), self.events)  # evaluation: every physics tick
        t = s.t_s
        detect_due = s.rgbd is not None and t - self._last_detect_s >= self._detect_period_s - 1e-9
        if detect_due and self.detector_worker is not None:
            self.detector_worker.submit(s.rgbd.color)

        # SLAM starts once the A1 has landed and stands: the IMU initialisation wants rest.
        if t >= m.slam_start_s:
            with clock("slam"):
                for sample in s.imu:
                    self._imu_recent.append(sample)
                    self._on_keyframe(self.slam.feed(sample))
                # The first sweep and stereo pair wait imu_init_s, while the LIO and the fusion
                # level their worlds from the mean specific force.
                camera_lidar = t >= m.slam_start_s + m.imu_init_s
                if s.stereo is not None and camera_lidar:
                    self._on_keyframe(self.slam.feed(s.stereo))
                if s.lidar is not None and camera_lidar:
                    est = self.slam.feed(s.lidar)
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
        if t - self._last_refresh_s >= m.occupancy_refresh_period_s:
            # The planner's dense cache is rebuilt from the whole tree, at its own lower rate.
            self._last_refresh_s = t
            with clock("occupancy"):
                self.planner.occupancy.refresh()
        if s.tick % self._plan_every == 0:
            self._plan(t)
        if s.tick % self._log_every == 0:
            self._log(s)

    def _planner_mode(self) -> str:
        return self._last_plan.mode.value if self._last_plan is not None else "stop"

    def _note_sensor_faults(self, t: float) -> None:
        """Events for the injected sensor faults (the stages see only their effect)."""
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
        searching = self.gate.searching(self.target, est.stamp_s)
        if not (insert or searching):
            return
        scan = next((sc for sc in reversed(self._recent_scans) if abs(sc.end_stamp_s - est.stamp_s) < 1e-6), None)
        if scan is None:
            return
        exclusion = self.gate.exclusion(self.target, est)
        if searching:
            # Before the sweep enters the map: what it shows that the map did not hold moves.
            with self.clock("target"):
                found = self.gate.search(scan, est, self.calibration.T_base_lidar, self.target)
            if found is not None:
                exclusion = found
        if not insert:
            return
        self._last_occ_s = est.stamp_s
        with self.clock("occupancy"):
            self.planner.occupancy.update_from_scan(scan, est, self.calibration.T_base_lidar, refresh=False,
                                                    **exclusion)
            # Where the A1 stands is floor with its body's volume free: the LiDAR cannot see so near.
            self.planner.occupancy.update_from_footprint(est, refresh=False)

    def _detect(self, s) -> None:
        clock, cal = self.clock, self.calibration
        if self.detector_worker is not None and self.detector_worker.pending():
            dets = self.detector_worker.collect()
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
                meas = self.locator.process_all(dets, s.rgbd.depth, self.sim.rgbd.info, cal.T_base_cam_rgbd, pose,
                                                lidar=last_scan, T_base_lidar=cal.T_base_lidar,
                                                max_candidates=self.cfg.perception.tracker.camera_candidates,
                                                color=s.rgbd.color.pixels)
            self._last_detected = bool(meas)
            prev = self.target
            meas = self.gate.measurement(meas, prev, last_scan, pose, cal.T_base_lidar, s.t_s)
            self.target = self.tracker.update(s.t_s, meas, others=self.gate.others)
            self._last_fix_source = "" if meas is None else meas.source
            self.gate.track_updated(self.target)
            if (meas is not None and meas.source == "lidar search" and self.target.status is TrackStatus.VISIBLE
                    and prev is not None and prev.status is not TrackStatus.VISIBLE):
                self.events.append({"t_s": s.t_s, "event": "target found on LiDAR"})
        m = self.cfg.mission
        if m.depth_to_occupancy and pose is not None and s.t_s - self._last_depth_occ_s >= self._depth_occ_period_s - 1e-9:
            self._last_depth_occ_s = s.t_s
            with clock("occupancy"):
                self.planner.occupancy.update_from_depth(s.rgbd.depth, self.sim.rgbd.info, pose, cal.T_base_cam_rgbd,
                                                         m.depth_stride_px, refresh=False,
                                                         max_range_m=m.depth_occupancy_max_range_m,
                                                         **self.gate.exclusion(self.target, pose))

    def _plan(self, t: float) -> None:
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
        g, tgt = self.log, self.target
        g.t_s.append(s.t_s)
        g.est_T_world_base.append(np.array(self.pose.T_world_base) if self.pose is not None else np.full((4, 4), np.nan))
        g.gt_T_world_base.append(np.array(s.gt.T_world_base))
        g.est_target_xyz.append(np.array(tgt.position_world_m) if tgt is not None else np.full(3, np.nan))
        g.gt_target_xyz.append(np.array(s.gt.T_world_target[:3, 3]))
        g.track_status.append(tgt.status.value if tgt is not None else TrackStatus.LOST.value)
        g.detected.append(self._last_detected)
        g.visible_gt.append(self.ground_truth.target_visible())
        g.planner_mode.append(self._planner_mode())
        g.command.append(tuple(float(x) for x in self._u_prev))
        g.in_collision.append(self.ground_truth.in_collision_since_log())
        g.gt_actor_xy.append(self.sim.actors.positions_xy())
        g.fix_source.append(self._last_fix_source)
        st = self.slam.stats
        g.keyframes.append(int(st["keyframes"]))
        g.keyframes_without_lio.append(int(st["keyframes_without_lio"]))
        g.keyframes_without_vo.append(int(st["keyframes_without_vo"]))
        g.pose_age_s.append(s.t_s - self.keyframes[-1].stamp_s if self.keyframes else float("nan"))
        if self.recorder is not None:
            pose = self.pose
            with self.clock(RECORD_STAGE):
                self.recorder.state(s.t_s, pose, self.target, s.gt)

    def run(self, progress: bool = True) -> bool:
        """Run to the duration; returns False when interrupted (Ctrl-C): the log stays usable."""
        n_ticks = int(round(self.duration_s * self.cfg.sim.physics_rate_hz))
        wall_start = time.perf_counter()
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
            self.wall_s = time.perf_counter() - wall_start
        return True

    def summary(self) -> RunSummary:
        """What the report is computed from (`msotq.eval.report.write_outputs`)."""
        rec = self.recorder
        return RunSummary(
            cfg=self.cfg, seed=self.sim.seed, duration_s=float(self.sim.t_s), log=self.log, keyframes=self.keyframes,
            events=self.events, locomotion_events=self.locomotion.events,
            locomotion_stats=dict(vars(self.locomotion.stats)), lidar_fixes=int(self.gate.lidar_fixes),
            lidar_search_fixes=int(self.gate.lidar_search_fixes), safety=self.ground_truth.tally,
            actor_kinds=tuple(self.sim.actors.body_kinds[i] for i in self.sim.actors.body_ids),
            target_yielded_s=float(self.sim.target.yielded_s),
            slam_stats=dict(self.slam.stats), slam_health=self.slam.health, slam_cpu_s=dict(self.slam.cpu_s),
            stack_stages=STAGES, stage_wall_s=dict(self.clock.wall_s), stage_cpu_s=dict(self.clock.cpu_s),
            motor_cpu_s=self.clock.cpu_s[MOTOR_STAGE], record_cpu_s=self.clock.cpu_s[RECORD_STAGE],
            sim_cpu_s=dict(self.sim.timing_cpu_s), sim_wall_s=dict(self.sim.timing_s), wall_s=float(self.wall_s),
            map_points=self.slam.map_points(), write_octomap=self.planner.occupancy.write_bt,
            world_boxes=self.sim.spec.boxes, recorder_summary=rec.summary() if rec is not None else None,
            recorder_files=dict(rec.files) if rec is not None else {})

    def close(self) -> None:
        if self.detector_worker is not None:
            self.detector_worker.close()
        self.sim.close()
