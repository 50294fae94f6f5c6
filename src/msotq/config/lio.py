"""LiDAR-inertial odometry settings (FAST-LIO2 defaults from REFERENCES.md where they apply)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from pydantic import Field

from msotq.config.base import Section

Auto = Literal["auto"]
PositiveM = Annotated[float, Field(gt=0)]
PositiveInt = Annotated[int, Field(ge=1)]


class LoopClosureConfig(Section):
    """The LO back end: Scan Context loop candidates, ICP verification and a GTSAM pose graph."""

    enabled: bool = Field(False, description="Close loops over the LO's scans after the run (trajectory_smoothed.tum).")
    rings: int = Field(20, ge=2, description="Scan Context rings (Kim & Kim 2018).")
    sectors: int = Field(60, ge=4, description="Scan Context sectors over 360 degrees.")
    max_radius_m: float = Field(80.0, gt=0, description="Scan Context's outer radius, m.")
    min_index_gap: int = Field(30, ge=1, description="Scans between a query and its loop candidates.")
    loop_radius_m: float = Field(10.0, gt=0, description="A revisit lies this near by odometry, plus the drift allowance, m.")
    drift_per_m: float = Field(0.1, ge=0, description="Odometry drift allowed per metre of path between a loop's scans.")
    candidates: int = Field(10, ge=1, description="Candidates per query by ring-key distance, then Scan Context's.")
    max_descriptor_distance: float = Field(
        0.3, gt=0, le=1, description="Largest Scan Context distance (1 - mean column cosine) of a candidate.")
    icp_voxel_m: float = Field(1.0, gt=0, description="Voxel of the verification ICP's points, m.")
    icp_start_correspondence_m: float = Field(5.0, gt=0, description="The ICP's first correspondence distance, m.")
    inlier_distance_m: float = Field(0.5, gt=0, description="A verified point lies this near its match, m.")
    min_fitness: float = Field(0.5, gt=0, le=1, description="Fewest inlier fraction of a loop after ICP.")
    odom_trans_std_per_m: float = Field(0.02, gt=0, description="Odometry edge translation std per metre of step.")
    odom_rot_std_per_m: float = Field(0.001, gt=0, description="Odometry edge rotation std per metre of step, rad/m.")
    loop_trans_std_m: float = Field(0.1, gt=0, description="Loop edge translation std, m.")
    loop_rot_std_rad: float = Field(0.01, gt=0, description="Loop edge rotation std, rad.")


class LioConfig(Section):
    """The LIO: preprocessing, point-to-plane IEKF update, IMU noise and map management."""

    # Preprocessing
    min_range_m: float = Field(
        0.5, ge=0, description="Returns nearer than this are dropped, m: they are the robot's own legs.")
    max_range_m: float = Field(60.0, gt=0, description="Returns farther than this are dropped, m.")
    point_decimation: int = Field(
        8, ge=1, description="Keep every n-th point of a sweep; on 16 x 1024 sweeps 8 gives the APE of 4 "
                             "at half the cost (docs/decisions/slam-lio-point-budget.md).")
    scan_downsample_m: float = Field(
        0.5, gt=0, description="Voxel size of the registration points, m (FAST-LIO2's default).")
    map_downsample_m: float = Field(
        0.1, gt=0, description="Voxel size of the map, m; much finer than the scan, so that planes fit to "
                               "a 16-beam scan do not straddle edges (docs/decisions/slam-lio-point-budget.md).")
    deskew: bool = Field(True, description="Undistort each sweep by IMU propagation before registration.")
    # Plane fit and residual acceptance
    n_neighbours: int = Field(5, ge=3, description="Map neighbours a plane is fitted to.")
    max_neighbour_sq_dist_m2: float = Field(
        5.0, gt=0, description="Largest squared distance of a plane neighbour, m^2.")
    plane_threshold_m: float = Field(
        0.1, gt=0, description="Largest distance of a neighbour from its fitted plane, m.")
    point_noise_m2: float = Field(
        0.001, gt=0, description="Measurement variance of one point-to-plane residual, m^2.")
    # Iterated update
    max_iterations: int = Field(4, ge=1, description="Iterations of the IEKF update per sweep.")
    convergence_threshold: float = Field(
        0.001, gt=0, description="Convergence bound on each pose component of the correction, rad or m.")
    reuse_neighbours_m: float = Field(
        0.02, ge=0, description="Core backend, LIO mode: a point that moved less than this since its last "
                                "kNN search keeps its neighbours, m (0: only where they provably stay "
                                "nearest; docs/decisions/slam-lio-point-budget.md).")
    # IMU noise (FAST-LIO's convention: per-sample variances, scaled by dt^2 in Q)
    acc_cov: float = Field(0.1, gt=0, description="Accelerometer noise variance per sample, (m/s^2)^2.")
    gyr_cov: float = Field(0.1, gt=0, description="Gyro noise variance per sample, (rad/s)^2.")
    bias_acc_cov: float = Field(1e-4, gt=0, description="Accelerometer bias random-walk variance per sample, (m/s^2)^2.")
    bias_gyr_cov: float = Field(1e-4, gt=0, description="Gyro bias random-walk variance per sample, (rad/s)^2.")
    init_imu_samples: int = Field(
        20, ge=10, description="IMU samples at rest for the gravity direction and gyro bias.")
    gravity_mps2: float = Field(9.81, gt=0, description="Magnitude of gravity, m/s^2.")
    max_imu_gap_s: float = Field(
        0.5, gt=0, description="Longer IMU gaps are reported, s; the filter coasts on velocity.")
    # LiDAR-only mode: constant-velocity prior
    lo_rot_std_rad: float = Field(
        0.05, gt=0, description="LiDAR-only mode: per-scan random-walk std of the rotation prior, rad.")
    lo_trans_std_m: float = Field(
        0.1, gt=0, description="LiDAR-only mode: per-scan random-walk std of the translation prior, m.")
    lo_motion_prior: Literal["per_scan", "per_second"] = Field(
        "per_scan", description="LiDAR-only mode: the prior repeats the last step (KISS-ICP's model; keyframes) or the "
                                "last velocity over the new interval (docs/decisions/slam-lo-prior.md).")
    lo_restarts: Literal["off", "on"] = Field(
        "on", description="LiDAR-only mode: a registration that moves far from its prior, or priors that disagree, "
                          "is redone from the other starts, the lowest robust cost kept (docs/decisions/slam-lo-restarts.md).")
    lo_search_radius_m: float = Field(
        60.0, gt=0, description="LiDAR-only mode: the restarts' correlative search reaches at most this far, and "
                                "scores the scan points within it, m (docs/decisions/slam-lo-restarts.md).")
    lo_search_yaw_deg: float = Field(
        10.0, ge=0, description="LiDAR-only mode: the correlative search tries yaws within this of the prior's, deg.")
    lo_search_yaw_step_deg: float = Field(
        2.5, gt=0, description="LiDAR-only mode: the correlative search's yaw step, deg.")
    lo_global_start: Literal["off", "on"] = Field(
        "on", description="LiDAR-only mode: the restarts also start from a global registration of the scan onto the "
                          "last scan (FPFH features and RANSAC), which needs no prior: steps of 10 m or more lie "
                          "beyond the search about the prior (docs/decisions/slam-lo-global-start.md).")
    lo_global_margin: float = Field(
        0.2, ge=0, lt=1, description="LiDAR-only mode: the global start wins only with a robust cost this fraction "
                                     "below the other starts' best (docs/decisions/slam-lo-global-start.md).")
    lo_global_voxel_per_scan_voxel: float = Field(
        0.6, gt=0, description="LiDAR-only mode: the global registration's voxel, as a multiple of the scan's "
                               "registration voxel; its normals use 2 and its features 5 of these voxels. Coarser "
                               "voxels leave too few features (docs/decisions/slam-lo-global-start.md).")
    lo_max_range_m: PositiveM | Auto = Field(
        "auto", description="LiDAR-only mode: returns farther than this are dropped, m; auto: 3 x each scan's "
                            "90th-percentile range (docs/decisions/slam-lo-auto-scale.md).")
    lo_point_decimation: PositiveInt | Auto = Field(
        "auto", description="LiDAR-only mode: keep every n-th point of a sweep; auto: 1, the voxel grid thins.")
    lo_scan_downsample_m: PositiveM | Auto = Field(
        "auto", description="LiDAR-only mode: voxel size of the registration points, m; auto: scan_voxel_per_range "
                            "x the first scan's median range (docs/decisions/slam-lo-auto-scale.md).")
    lo_map_downsample_m: PositiveM | Auto = Field(
        "auto", description="LiDAR-only mode: voxel size of the map, m; auto: a fifth of the registration voxel, so "
                            "that 5-neighbour planes do not straddle edges.")
    scan_voxel_per_range: float = Field(
        0.15, gt=0, le=1, description="LiDAR-only mode: the auto registration voxel per metre of median range "
                                      "(docs/decisions/slam-lo-auto-scale.md).")
    lo_initial_threshold_m: float = Field(
        2.0, gt=0, description="LiDAR-only mode: motion-prior error assumed before any is observed, m "
                               "(KISS-ICP's initial_threshold).")
    lo_min_motion_m: float = Field(
        0.1, ge=0, description="LiDAR-only mode: a scan whose prior was off by less than this does not update the "
                               "adaptive threshold, m (KISS-ICP's min_motion_th).")
    lo_max_iterations: int = Field(
        30, ge=1, description="LiDAR-only mode: iterations of the update per sweep (docs/decisions/slam-lo-adaptive.md).")
    lo_convergence_threshold: float = Field(
        1e-4, gt=0, description="LiDAR-only mode: convergence bound on each pose component of a step, rad or m.")
    lo_refine_sigma_per_voxel: float = Field(
        0.5, gt=0, description="LiDAR-only mode: where the adaptive sigma is wider, a second stage refines at this "
                               "x the registration voxel as sigma (docs/decisions/slam-lo-adaptive.md).")
    lo_final_voxel_m: PositiveM | Literal["auto", "off"] = Field(
        "auto", description="LiDAR-only mode: a last stage registers the scan downsampled at this voxel from the "
                            "tight stage's result, m; auto: the map voxel (docs/decisions/slam-lo-adaptive.md).")
    adaptive_threshold: Literal["lo", "all", "off"] = Field(
        "lo", description="Where correspondences are gated at 3 sigma of the observed prior error and weighted by a "
                          "Geman-McClure kernel of scale sigma: the LiDAR-only mode, both modes, or neither.")
    degeneracy_min_eigenvalue: float = Field(
        0.02, gt=0, lt=1, description="A scan is degenerate when the least eigenvalue of its normalised 6 x 6 "
                                      "information is below this (one plane: 0; docs/decisions/slam-lo-adaptive.md).")
    loop_closure: LoopClosureConfig = Field(LoopClosureConfig(), description="LiDAR-only mode: loop closure back end.")
    # Map management
    map_radius_m: float = Field(
        100.0, gt=0, description="Map points beyond this from the robot are removed so memory stays bounded, m.")
    min_points_for_update: int = Field(
        20, ge=6, description="Fewest matched points for a sweep to update the state.")

    def point_settings(self, mode: str) -> PointSettings:
        """The preprocessing and map fields `mode` reads: the plain ones in "lio", the `lo_*` ones in "lo"."""
        if mode == "lo":
            return PointSettings(self.lo_max_range_m, self.lo_point_decimation, self.lo_scan_downsample_m,
                                 self.lo_map_downsample_m)
        return PointSettings(self.max_range_m, self.point_decimation, self.scan_downsample_m, self.map_downsample_m)


@dataclass(frozen=True)
class PointSettings:
    """One mode's preprocessing and map fields ("auto" or a value)."""

    max_range_m: float | str
    point_decimation: int | str
    scan_downsample_m: float | str
    map_downsample_m: float | str
