"""The stack's stages, built from the config and the robot's calibration: SLAM, detection and
tracking, the target gate, the planner and the MPC. Locomotion and the simulator are the
mission's own (the A1's body), built before the calibration exists."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msotq.calibration import Calibration
from msotq.config import MsotqConfig
from msotq.config.perception import TrackerConfig
from msotq.config.planning import PlanningConfig
from msotq.control.mpc import VelocityMpc
from msotq.perception.detector import Detector
from msotq.perception.lidar_follow import LidarTargetFollower
from msotq.perception.target_gate import AppearanceRules, MapExclusion, TargetGate
from msotq.perception.target_locator import TargetLocator
from msotq.perception.tracker import TargetTracker
from msotq.planning.planner import Planner
from msotq.slam.fused_driver import FusedDriver
from msotq.slam.fusion import FusionGraph
from msotq.slam.lidar_driver import LidarOdometryDriver
from msotq.slam.lio import LioOdometry
from msotq.slam.vo import StereoVO
from msotq.slam.vo_driver import StereoOdometryDriver
from msotq.types import LidarSpec


@dataclass
class Stack:
    slam: FusedDriver
    detector: Detector
    locator: TargetLocator
    tracker: TargetTracker
    gate: TargetGate
    planner: Planner
    mpc: VelocityMpc


def build_stack(cfg: MsotqConfig, calibration: Calibration) -> Stack:
    cal = calibration
    slam = FusedDriver(LidarOdometryDriver(LioOdometry.from_config(cfg.lio, cal, mode="lio")),
                       StereoOdometryDriver(StereoVO.from_config(cfg.vo, cal, use_imu=True)),
                       FusionGraph.from_config(cfg.fusion, cal), cal.T_base_lidar, has_stereo=True)
    detector = Detector.from_config(cfg.perception.detector)
    locator = TargetLocator.from_config(cfg.perception.target)
    tracker = TargetTracker.from_config(cfg.perception.tracker)
    lf, lidar = cfg.perception.lidar_follow, cfg.sim.lidar
    follower = (LidarTargetFollower.from_config(cfg.perception, LidarSpec(lidar.n_beams, lidar.vertical_fov_deg))
                if lf.enabled else None)
    planner = Planner.from_config(mission_planning_config(cfg))
    mpc = VelocityMpc.from_config(cfg.planning.mpc)
    m, t = cfg.mission, cfg.perception.target
    exclusion = MapExclusion(m.target_map_exclusion_radius_m, m.target_map_exclusion_top_margin_m,
                             t.base_height_m, t.target_height_m)
    gate = TargetGate(follower, planner.occupancy, exclusion, search_enabled=lf.search_enabled,
                      search_after_s=lf.search_after_s, floor_cells_static=lf.floor_cells_static,
                      ground_clearance_m=t.ground_clearance_m, identity=tracker,
                      appearance=appearance_rules(cfg.perception.tracker),
                      target_half_diagonal_m=0.5 * float(np.hypot(t.target_length_m, t.target_width_m)),
                      reach_radius_m=lf.gate_radius_m, reach_speed_mps=cfg.perception.tracker.max_speed_mps)
    return Stack(slam, detector, locator, tracker, gate, planner, mpc)


def appearance_rules(tr: TrackerConfig) -> AppearanceRules:
    """The gate's colour rules from the tracker's section."""
    return AppearanceRules(tr.appearance_min_similarity, tr.appearance_margin, tr.appearance_learn_fixes,
                           tr.appearance_rate)


def mission_planning_config(cfg: MsotqConfig) -> PlanningConfig:
    """The planner's map in the fused world frame, whose origin is the base at start-up: the
    floor lies the trot's body height below it, and the map reaches across the arena."""
    occ = cfg.planning.occupancy
    h = cfg.locomotion.gait.body_height_m
    reach = cfg.sim.world.arena_size_m + 2.0
    lo, hi = occ.bounds_min_m, occ.bounds_max_m
    res = occ.resolution_m

    def on_grid(z: float) -> float:  # the cache's cells must coincide with the OctoMap's keys
        return float(np.round(z / res) * res)

    occ = occ.model_copy(update={
        "ground_z_m": occ.ground_z_m - h,
        "bounds_min_m": (on_grid(min(lo[0], -reach)), on_grid(min(lo[1], -reach)), on_grid(lo[2] - h)),
        "bounds_max_m": (on_grid(max(hi[0], reach)), on_grid(max(hi[1], reach)), on_grid(hi[2] - h))})
    return cfg.planning.model_copy(update={"occupancy": occ})
