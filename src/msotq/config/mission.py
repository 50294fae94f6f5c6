"""Closed-loop mission settings: stage rates, evaluation tolerances, the target-hiding fault."""

from __future__ import annotations

from pydantic import Field

from msotq.config.base import Section


class RecordConfig(Section):
    """What `--record` writes (the rerun `.rrd` and the MCAP bag of the run)."""

    bag_camera_rate_hz: float = Field(30.0, gt=0)  # RGB-D and stereo frames in the bag (≤ their sensor rates)
    rerun_lidar_voxel_m: float = Field(0.1, ge=0)  # sweeps thinned for the viewer; 0 = every point
    rerun_jpeg_quality: int = Field(75, ge=1, le=100)


class MissionConfig(Section):
    detect_rate_hz: float = Field(10.0, gt=0)  # detector runs on every k-th RGB-D frame
    # The detector (onnxruntime, which lets go of the GIL) runs on its own thread while the
    # SLAM stage digests the same tick's sensors; the target stage waits for its boxes. The
    # detections, and so the run, are the same bit for bit either way; on 2 cores the stack
    # takes less wall time (the second core) for a little more CPU: beside the SLAM stage the
    # detector took 0.072-0.081 CPU s per simulated s against 0.061-0.064 alone (docs/benchmarks.md).
    detector_thread: bool = True
    plan_rate_hz: float = Field(10.0, gt=0)  # planner + MPC; the paper's ≥ 10 Hz
    occupancy_rate_hz: float = Field(5.0, gt=0)  # OctoMap insertions (TROT-Q: 5 Hz)
    occupancy_refresh_period_s: float = Field(0.1, gt=0)  # the dense cache: incremental, cheap at the planner rate
    depth_to_occupancy: bool = True  # also insert depth points (below the LiDAR's lowest ring)
    depth_stride_px: int = Field(6, ge=1)  # subsample depth pixels for the OctoMap
    depth_occupancy_rate_hz: float = Field(5.0, gt=0)  # depth insertions (at most the detection rate)
    # The depth's rays stop here in the OctoMap (the LiDAR's go on to occupancy.max_range_m).
    # Its noise grows with depth squared (sim.rgbd.depth_noise_m, 1 cm at 1 m): 0.16 m at 4 m,
    # 0.64 m at 8 m, so far hits land several 0.1 m cells off; the LiDAR (2 cm) maps that far
    # anyway, and the depth is for what lies below its lowest ring, within ~2 m.
    depth_occupancy_max_range_m: float = Field(4.0, gt=0)
    # Points this close (in the plane) to the tracked target stay out of the OctoMap: the
    # Husky's half-diagonal (0.61 m) plus the track's error near the A1, where the camera
    # sees one face of it: within 1.5 m of the A1 it is 0.19 m at the median and 0.44 m at
    # the 95th percentile (the eight closed-loop runs of bench/results/
    # closed_loop_sweep300_7f45700.json, ground truth for evaluation only). At 0.75 m the
    # edge nearest the A1 went into the map: blocked cells 0.8 m from the track where the
    # ways aside pass (seed 5, a replay at 115 s: the A1 held still for 95 s beside the
    # waiting Husky), and the LiDAR follower reading the rest of the Husky as the fringe of
    # something mapped (seed 9 at 63.4 s, `perception.lidar_follow`).
    target_map_exclusion_radius_m: float = Field(1.1, ge=0)
    # ... but only up to the target's height plus this above the floor: higher points there
    # are not the target (the LiDAR follower's own rule, `perception.target.max_height_margin_m`)
    # and enter the map. The whole column was kept out before, and a block beside the Husky
    # stayed unmapped for as long as the track stayed near it: its faces read as something
    # moving, and the follower took them for the target once a block hid the Husky (closed-loop
    # seed 10 at 88a76d6, 2026-12-24, 40.7 s, a replay: a fix 0.6 m off on a 1 m block's lower
    # face, the Husky behind it). Together with `perception.lidar_follow.static_columns`. None:
    # every height, as before.
    target_map_exclusion_top_margin_m: float | None = Field(0.10, ge=0)
    # The map and the LiDAR follower take each sweep de-skewed to its end, by the LIO's own
    # IMU propagation (`LioOdometry.deskew`), as they put it in the world through the pose at
    # its end (`OccupancyMap.update_from_scan` assumes a de-skewed sweep). The trot pitches
    # the body by 2-3° at ~3 Hz, so a raw sweep is smeared by centimetres at a few metres:
    # the global map built from raw sweeps had a 70 mm median distance to the true surfaces
    # against 22 mm de-skewed (`bench.map_deskew`, seed 1, 60 s). False: the raw sweep.
    deskew_sweeps: bool = True
    log_rate_hz: float = Field(10.0, gt=0)
    tracked_tolerance_m: float = Field(1.0, gt=0)  # a track counts only within this of the truth
    slam_start_s: float = Field(0.3, ge=0)  # the A1 lands after ~0.2 s; the IMU initialises at rest
    # IMU only, this long, before the first sweep and stereo pair. The standing A1 vibrates
    # (accel std ~1.5 m/s²): levelling from 0.1 s of it (20 samples) left the world tilted
    # ~2° on seed 1, which a long run turns into tens of cm of height error far from the start.
    imu_init_s: float = Field(1.0, ge=0)
    # The A1 stands still, all four feet down, this long (the trot starts with the first
    # command): the IMU initialises meanwhile (slam_start_s + imu_init_s, within it).
    startup_s: float = Field(1.5, ge=0)
    # Fault: the target disappears from every sensor for a while (it "hides").
    target_hidden_start_s: float = -1.0
    target_hidden_duration_s: float = Field(0.0, ge=0)
    record: RecordConfig = RecordConfig()

    def target_hidden(self, t_s: float) -> bool:
        return self.target_hidden_start_s >= 0 and self.target_hidden_start_s <= t_s < (
            self.target_hidden_start_s + self.target_hidden_duration_s)
