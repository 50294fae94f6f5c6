"""Fusion factor-graph settings (GTSAM)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from msotq.config.base import Section

_LIO_SIGMAS = "docs/decisions/slam-fusion-lio-factors.md"
_VO_SIGMAS = "docs/decisions/slam-fusion-vo-factors.md"
_IMU_NOISE = "docs/decisions/slam-fusion-imu-noise.md"


class FusionConfig(Section):
    """The fixed-lag smoother: IMU preintegration with LIO and VO factors, health gating, priors."""

    keyframe_period_s: float = Field(0.1, gt=0, description="Time between keyframes, s: one per LiDAR scan at 10 Hz.")
    smoother_lag_s: float = Field(
        3.0, gt=0, description="Fixed lag of the smoother, s; it keeps the cost per keyframe bounded.")
    lio_factor: Literal["absolute", "between"] = Field(
        "absolute", description="How the LIO enters: 'absolute' (a pose factor through its world frame, for an "
                                "LIO whose map bounds its error) or 'between' (its steps, for a drifting "
                                "odometry); see msotq.slam.fusion.")
    lio_abs_sigma_rot_rad: float = Field(
        1.5e-3, gt=0, description="Rotation sigma floor of an absolute LIO pose factor, rad; the LIO's own "
                                  f"covariance is used when larger ({_LIO_SIGMAS}).")
    lio_abs_sigma_trans_m: float = Field(
        8.0e-3, gt=0, description="Translation sigma floor of an absolute LIO pose factor, m; its error is a "
                                  f"slow offset, so each factor carries less than its 1-3 mm ({_LIO_SIGMAS}).")
    lio_sigma_rot_rad: float = Field(
        0.003, gt=0, description="Rotation sigma floor of an LIO between factor per keyframe step, rad.")
    lio_sigma_trans_m: float = Field(
        0.01, gt=0, description="Translation sigma floor of an LIO between factor per keyframe step, m.")
    vo_sigma_rot_rad: float = Field(
        1.0e-3, gt=0, description=f"Rotation sigma of a VO between factor per keyframe step, rad ({_VO_SIGMAS}).")
    vo_sigma_trans_m: float = Field(
        1.5e-3, gt=0, description=f"Translation sigma of a VO between factor per keyframe step, m ({_VO_SIGMAS}).")
    vo_use_own_covariance: bool = Field(
        False, description="Weight the VO's steps by its own covariance (that of its pose against its window, "
                           f"not of its step) instead of the calibrated sigmas ({_VO_SIGMAS}).")
    huber_k: float = Field(
        1.345, gt=0, description="Huber threshold in whitened units (95 % efficiency).")
    gyro_noise_density: float = Field(
        5.0e-4, gt=0, description="Gyro noise density for preintegration, rad/s/sqrt(Hz): the sensor's plus "
                                  f"what gait vibration adds ({_IMU_NOISE}).")
    accel_noise_density: float = Field(
        1.0e-2, gt=0, description="Accelerometer noise density for preintegration, m/s^2/sqrt(Hz): the "
                                  f"sensor's plus what gait vibration adds ({_IMU_NOISE}).")
    gyro_bias_random_walk: float = Field(
        2.0e-5, gt=0, description="Gyro bias random walk, rad/s^2/sqrt(Hz).")
    accel_bias_random_walk: float = Field(
        1.0e-2, gt=0, description="Accelerometer bias random walk, m/s^3/sqrt(Hz): 30x the sensor's, so the "
                                  f"bias tracks the trot's slowly varying specific-force error ({_IMU_NOISE}).")
    gravity_mps2: float = Field(9.81, gt=0, description="Magnitude of gravity, m/s^2.")
    prior_sigma_rot_rad: float = Field(
        1e-3, gt=0, description="Initial rotation prior sigma, rad; roll/pitch at least the init batch's tilt spread.")
    prior_sigma_trans_m: float = Field(1e-3, gt=0, description="Initial position prior sigma, m.")
    prior_sigma_vel_mps: float = Field(0.1, gt=0, description="Initial velocity prior sigma, m/s.")
    prior_sigma_accel_bias: float = Field(0.1, gt=0, description="Initial accelerometer bias prior sigma, m/s^2.")
    prior_sigma_gyro_bias: float = Field(0.01, gt=0, description="Initial gyro bias prior sigma, rad/s.")
    health_chi_threshold: float = Field(
        6.0, gt=0, description="Whitened disagreement with the IMU prediction beyond which an odometry pose or "
                               "step is unhealthy and left out (unless every odometry disagrees).")
    gate_after_s: float = Field(
        2.0, ge=0, description="No health gating for this long after the start, s, while velocity and biases "
                               "are still unobserved.")
    lio_reanchor_keyframes: int = Field(
        5, ge=1, description="Keyframes in a row of disagreeing LIO poses with agreeing steps after which the "
                             "LIO's world frame counts as moved and is re-anchored.")
    lio_world_freeze_after_s: float | None = Field(
        6.0, ge=0, description="The LIO's world frame in the fused one is held fixed this long after it is "
                               f"anchored, s; None estimates it throughout ({_LIO_SIGMAS}).")
