"""Fusion factor-graph settings (GTSAM)."""

from __future__ import annotations

from pydantic import Field

from msotq.config.base import Section


class FusionConfig(Section):
    keyframe_period_s: float = Field(0.1, gt=0)  # one keyframe per LiDAR scan at 10 Hz
    smoother_lag_s: float = Field(3.0, gt=0)  # fixed lag keeps the cost per keyframe bounded
    # Per-keyframe between-factor sigmas: [rot rad, trans m]. They are floors; an odometry's
    # own covariance is used when it is larger.
    lio_sigma_rot_rad: float = Field(0.003, gt=0)
    lio_sigma_trans_m: float = Field(0.01, gt=0)
    vo_sigma_rot_rad: float = Field(0.006, gt=0)
    vo_sigma_trans_m: float = Field(0.03, gt=0)
    huber_k: float = Field(1.345, gt=0)  # Huber threshold in whitened units (95 % efficiency)
    # IMU noise (continuous-time densities) for preintegration: BMI088-class, inflated for
    # gait vibration, which a white-noise model does not capture.
    gyro_noise_density: float = Field(2.0e-3, gt=0)
    accel_noise_density: float = Field(2.0e-2, gt=0)
    gyro_bias_random_walk: float = Field(2.0e-5, gt=0)
    accel_bias_random_walk: float = Field(3.0e-4, gt=0)
    gravity_mps2: float = Field(9.81, gt=0)
    prior_sigma_rot_rad: float = Field(1e-3, gt=0)
    prior_sigma_trans_m: float = Field(1e-3, gt=0)
    prior_sigma_vel_mps: float = Field(0.1, gt=0)
    prior_sigma_accel_bias: float = Field(0.1, gt=0)
    prior_sigma_gyro_bias: float = Field(0.01, gt=0)
    # An odometry step that disagrees with the IMU-predicted step by more than this many
    # whitened units is reported unhealthy (its factor is still added, Huber-weighted).
    health_chi_threshold: float = Field(6.0, gt=0)
