"""Closed-loop mission settings: stage rates, evaluation tolerances and thresholds, the target-hiding fault."""

from __future__ import annotations

from pydantic import Field

from msotq.config.base import Section


class RecordConfig(Section):
    """What `--record` writes (the rerun `.rrd` and the MCAP bag of the run)."""

    bag_camera_rate_hz: float = Field(
        30.0, gt=0, description="Rate of RGB-D and stereo frames in the bag, Hz (at most their sensor rates).")
    rerun_lidar_voxel_m: float = Field(
        0.1, ge=0, description="Voxel size sweeps are thinned to for the viewer, m; 0 keeps every point.")
    rerun_jpeg_quality: int = Field(75, ge=1, le=100, description="JPEG quality of camera images in the .rrd, 1-100.")


class MissionConfig(Section):
    """The closed loop: stage rates, map inputs, start-up, evaluation tolerance and the target-hiding fault."""

    detect_rate_hz: float = Field(
        10.0, gt=0, description="Detector rate, Hz; it runs on every k-th RGB-D frame.")
    detector_thread: bool = Field(
        True, description="Run the detector on its own thread beside the SLAM stage: the same detections bit "
                          "for bit, less wall time on 2 cores (docs/decisions/mission-detector-thread.md).")
    plan_rate_hz: float = Field(10.0, gt=0, description="Planner and MPC rate, Hz (the paper's >= 10 Hz).")
    occupancy_rate_hz: float = Field(5.0, gt=0, description="OctoMap LiDAR insertion rate, Hz (TROT-Q: 5 Hz).")
    occupancy_refresh_period_s: float = Field(
        0.1, gt=0, description="Refresh period of the dense occupancy cache, s; incremental, cheap at the planner rate.")
    depth_to_occupancy: bool = Field(
        True, description="Also insert depth points into the OctoMap (below the LiDAR's lowest ring).")
    depth_stride_px: int = Field(6, ge=1, description="Depth pixels are subsampled by this stride for the OctoMap, px.")
    depth_occupancy_rate_hz: float = Field(
        5.0, gt=0, description="Depth insertion rate, Hz (at most the detection rate).")
    depth_occupancy_max_range_m: float = Field(
        4.0, gt=0, description="Depth rays stop here in the OctoMap, m: depth noise grows with depth squared "
                               "(0.16 m at 4 m, 0.64 m at 8 m), and the LiDAR maps farther anyway.")
    target_map_exclusion_radius_m: float = Field(
        1.1, ge=0, description="Points this close to the tracked target in the plane stay out of the OctoMap, m: "
                               "the Husky's 0.61 m half-diagonal plus the track's error near the A1 "
                               "(docs/decisions/mission-target-map-exclusion.md).")
    target_map_exclusion_top_margin_m: float | None = Field(
        0.10, ge=0, description="The exclusion reaches only this far above the target's height, m; higher points "
                                "are not the target and enter the map; None excludes every height "
                                "(docs/decisions/mission-target-map-exclusion.md).")
    deskew_sweeps: bool = Field(
        True, description="The map and the LiDAR follower take each sweep de-skewed to its end by the LIO's "
                          "IMU propagation; false takes the raw sweep (docs/decisions/mission-deskewed-map.md).")
    log_rate_hz: float = Field(10.0, gt=0, description="Rate of the timeline log, Hz.")
    tracked_tolerance_m: float = Field(
        0.5, gt=0, description="A claimed track counts as tracked only within this of the true target, m; "
                               "within this of an actor instead it is an identity switch.")
    tracked_loose_tolerance_m: float = Field(
        1.0, gt=0, description="The looser tolerance of the secondary tracked figure, m.")
    fall_tilt_rad: float = Field(
        0.7, gt=0, description="Ground truth: the trunk rolled or pitched past this has fallen, rad.")
    fall_trunk_height_m: float = Field(
        0.15, ge=0, description="Ground truth: the trunk's origin below this height has fallen, m.")
    fall_recovery_s: float = Field(
        1.0, gt=0, description="Ground truth: a fall ends once the trunk has been upright this long, s, so a "
                               "trunk rocking about the thresholds on the floor is one fall.")
    clearance_rate_hz: float = Field(
        50.0, gt=0, description="Rate of the true minimum-clearance check, Hz (contacts are checked every tick).")
    clearance_range_m: float = Field(
        1.0, gt=0, description="Clearances are measured up to this, m; a run reports this when nothing came closer.")
    slam_start_s: float = Field(
        0.3, ge=0, description="Time SLAM starts, s: the A1 lands after ~0.2 s, and the IMU initialises at rest.")
    imu_init_s: float = Field(
        1.0, ge=0, description="IMU-only time before the first sweep and stereo pair, s; the standing A1 "
                               "vibrates, so levelling needs more than 0.1 s (docs/decisions/mission-startup.md).")
    startup_s: float = Field(
        1.5, ge=0, description="The A1 stands still, all four feet down, this long before the trot starts, s; "
                               "slam_start_s + imu_init_s lies within it.")
    target_hidden_start_s: float = Field(
        -1.0, description="Fault: time the target disappears from every sensor, s; negative disables it.")
    target_hidden_duration_s: float = Field(0.0, ge=0, description="Fault: how long the target stays hidden, s.")
    record: RecordConfig = Field(RecordConfig(), description="What `--record` writes.")

    def target_hidden(self, t_s: float) -> bool:
        return self.target_hidden_start_s >= 0 and self.target_hidden_start_s <= t_s < (
            self.target_hidden_start_s + self.target_hidden_duration_s)
