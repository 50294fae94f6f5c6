"""LiDAR-inertial odometry settings (FAST-LIO2 defaults from REFERENCES.md where they apply)."""

from __future__ import annotations

from pydantic import Field

from msotq.config.base import Section


class LioConfig(Section):
    # Preprocessing
    min_range_m: float = Field(0.5, ge=0)  # drops returns from the robot's own legs
    max_range_m: float = Field(60.0, gt=0)
    # Every 8th point: FAST-LIO2 keeps every 4th of a Velodyne's; on our 16 x 1024 sweeps 8
    # gives the same APE as 4 (60 s sim runs) at half the de-skew and insert cost.
    point_decimation: int = Field(8, ge=1)
    scan_downsample_m: float = Field(0.5, gt=0)  # registration points (FAST-LIO2's default)
    # The map is much finer than the registration scan: with 0.2-0.5 m map voxels a 16-beam
    # scan's 5-neighbour planes straddle edges and bias the residuals (a slow drift: 10x the
    # APE of 0.1 m on a 60 s sim run).
    map_downsample_m: float = Field(0.1, gt=0)
    deskew: bool = True
    # Plane fit and residual acceptance
    n_neighbours: int = Field(5, ge=3)
    max_neighbour_sq_dist_m2: float = Field(5.0, gt=0)
    plane_threshold_m: float = Field(0.1, gt=0)
    point_noise_m2: float = Field(0.001, gt=0)  # measurement variance of one point-to-plane residual
    # Iterated update
    max_iterations: int = Field(4, ge=1)
    convergence_threshold: float = Field(0.001, gt=0)  # on each pose component of the correction, rad / m
    # Core backend, LIO mode: a point that moved less than this since its last kNN search in the
    # update keeps its neighbours (0: only where they provably stay the nearest; LO mode uses 0,
    # as its constant-velocity prior is off by centimetres). 0.02 m gave the same
    # APE as 0 on the three 60 s sim runs, with one kNN search per point and scan instead of ~1.6.
    reuse_neighbours_m: float = Field(0.02, ge=0)
    # IMU noise (FAST-LIO's convention: per-sample variances, scaled by dt^2 in Q)
    acc_cov: float = Field(0.1, gt=0)
    gyr_cov: float = Field(0.1, gt=0)
    bias_acc_cov: float = Field(1e-4, gt=0)
    bias_gyr_cov: float = Field(1e-4, gt=0)
    init_imu_samples: int = Field(20, ge=10)  # at rest, for gravity direction and gyro bias
    gravity_mps2: float = Field(9.81, gt=0)
    max_imu_gap_s: float = Field(0.5, gt=0)  # longer gaps are reported; the filter coasts on velocity
    # LiDAR-only mode: constant velocity prior, its per-scan random-walk std
    lo_rot_std_rad: float = Field(0.05, gt=0)
    lo_trans_std_m: float = Field(0.1, gt=0)
    # Map management: points beyond this from the robot are removed so memory stays bounded
    map_radius_m: float = Field(100.0, gt=0)
    min_points_for_update: int = Field(20, ge=6)
