"""Fusion factor-graph settings (GTSAM)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from msotq.config.base import Section


class FusionConfig(Section):
    keyframe_period_s: float = Field(0.1, gt=0)  # one keyframe per LiDAR scan at 10 Hz
    smoother_lag_s: float = Field(3.0, gt=0)  # fixed lag keeps the cost per keyframe bounded
    # How the LIO enters: "absolute" (a pose factor through the LIO's world frame, for an LIO
    # that registers against its own map, so its error is bounded) or "between" (its steps,
    # for a drifting odometry). See msotq.slam.fusion.
    lio_factor: Literal["absolute", "between"] = "absolute"
    # Sigma floors [rot rad, trans m]; an odometry's own covariance is used when larger.
    # Absolute LIO: its measured per-scan error on the sim recordings is 1-3 mm and about
    # 1e-3 rad (roll/pitch); its IEKF posterior is about 2x optimistic in rotation. Its
    # position error is mostly a slow offset, correlated over many keyframes, so each pose
    # factor carries less than its 1-3 mm suggests: with W frozen, 3 / 4.5 / 6 / 8 / 11 mm gave
    # a worst smoothed fused/LIO RMSE over rec_s1..3 and walk_s1..3 of 0.77 / 0.75 / 0.73 /
    # 0.72 / 0.72 (rec_s1: 0.74 / 0.72 / 0.70 / 0.69 / 0.69; the online output 1.05 / 0.96 /
    # 0.89 / 0.88 / 0.90 at worst).
    lio_abs_sigma_rot_rad: float = Field(1.5e-3, gt=0)
    lio_abs_sigma_trans_m: float = Field(8.0e-3, gt=0)
    # Between factors per keyframe step (LIO in "between" mode, and the VO).
    lio_sigma_rot_rad: float = Field(0.003, gt=0)
    lio_sigma_trans_m: float = Field(0.01, gt=0)
    # VO: its measured step error between keyframes on the sim recordings is ~1 mm per axis and
    # 0.9-1.4e-3 rad in roll/pitch (3e-4 in yaw): its pose is interpolated from the 10 Hz frames
    # to the keyframe time, 2 ms away, which misses the gait vibration's roll/pitch there.
    vo_sigma_rot_rad: float = Field(1.0e-3, gt=0)
    vo_sigma_trans_m: float = Field(1.5e-3, gt=0)
    # The VO's own covariance is that of its pose against its window's landmarks, not of its
    # step (consecutive errors are correlated); weighting the steps by it lost 0.2-0.3 mm of
    # fused RMSE on rec_s1, so by default the steps get the calibrated sigmas above.
    vo_use_own_covariance: bool = False
    huber_k: float = Field(1.345, gt=0)  # Huber threshold in whitened units (95 % efficiency)
    # IMU noise (continuous-time densities) for preintegration. The sensor's own (BMI088-class,
    # sim.imu: 2.4e-4, 1.9e-3) plus what gait vibration adds: a keyframe time splits an IMU
    # sample, whose value is the mean over its period. Measured as the 0.1 s preintegration
    # error from the true state on rec_s1 (calibration, not part of the pipeline): 0.15-0.23
    # mrad roll/pitch, 0.3 mm vertical, i.e. ~5e-4 rad/s/sqrt(Hz) and ~1e-2 m/s^2/sqrt(Hz).
    gyro_noise_density: float = Field(5.0e-4, gt=0)
    accel_noise_density: float = Field(1.0e-2, gt=0)
    gyro_bias_random_walk: float = Field(2.0e-5, gt=0)
    # 30x the sensor's 3e-4: the gait adds a slowly varying specific-force error (on walk_s1 a
    # 0.017 m/s^2 mean vertical offset over 0.1 s intervals) that the bias state has to track.
    # Fused RMSE on rec_s1 / walk_s1 went 0.77 / 0.84 -> 0.70 / 0.68 of the LIO's with it.
    accel_bias_random_walk: float = Field(1.0e-2, gt=0)
    gravity_mps2: float = Field(9.81, gt=0)
    prior_sigma_rot_rad: float = Field(1e-3, gt=0)  # roll/pitch: at least the init batch's tilt spread
    prior_sigma_trans_m: float = Field(1e-3, gt=0)
    prior_sigma_vel_mps: float = Field(0.1, gt=0)
    prior_sigma_accel_bias: float = Field(0.1, gt=0)
    prior_sigma_gyro_bias: float = Field(0.01, gt=0)
    # An odometry pose or step that disagrees with the IMU prediction by more than this many
    # whitened units is reported unhealthy and left out (unless every odometry disagrees).
    health_chi_threshold: float = Field(6.0, gt=0)
    # No gating for this long after the start, while velocity and biases are still unobserved.
    gate_after_s: float = Field(2.0, ge=0)
    # The LIO's poses disagreeing this many keyframes in a row while its steps agree means its
    # world frame moved (it re-initialised): the fusion re-anchors it.
    lio_reanchor_keyframes: int = Field(5, ge=1)
    # W (the LIO's world frame in the fused one) is held fixed this long after it is anchored
    # (None: estimated throughout). Its tilt trades off against the accelerometer bias, which
    # tracks the trot's specific-force error, so a free W wandered 1-2 mrad and took every far
    # LIO position with it: walk_s2 fused/LIO RMSE 1.21 free, 0.65 / 0.65 / 0.66 frozen after
    # 3 / 6 / 10 s (msotq.slam.fusion).
    lio_world_freeze_after_s: float | None = Field(6.0, ge=0)
