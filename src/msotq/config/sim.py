"""Simulator, world and sensor settings."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from msotq.config.base import Section

ScenarioName = Literal["default", "corridor", "blocks", "open"]


class WorldConfig(Section):
    scenario: ScenarioName = "default"
    arena_size_m: float = Field(20.0, gt=4.0)
    wall_height_m: float = Field(1.5, gt=0.2)
    wall_segment_m: float = Field(2.0, gt=0.2)  # short segments keep textures from smearing
    n_blocks: int = Field(14, ge=0)
    texture_px: int = Field(128, ge=16)


class LidarConfig(Section):
    rate_hz: float = Field(10.0, gt=0)
    n_beams: int = Field(16, ge=1)
    vertical_fov_deg: float = Field(30.0, gt=0)
    azimuth_steps: int = Field(1024, ge=8)
    time_slices: int = Field(16, ge=1)  # rays cast per slice; the body moves between slices
    min_range_m: float = Field(0.3, ge=0)
    max_range_m: float = Field(100.0, gt=0)
    range_noise_m: float = Field(0.02, ge=0)


class RgbdConfig(Section):
    rate_hz: float = Field(30.0, gt=0)
    width: int = Field(320, ge=16)
    height: int = Field(240, ge=16)
    hfov_deg: float = Field(87.0, gt=10, lt=170)
    near_m: float = Field(0.1, gt=0)
    far_m: float = Field(20.0, gt=0)
    depth_noise_m: float = Field(0.01, ge=0)  # at 1 m; grows with depth squared


class StereoConfig(Section):
    rate_hz: float = Field(10.0, gt=0)
    baseline_m: float = Field(0.12, gt=0)
    width: int = Field(320, ge=16)
    height: int = Field(240, ge=16)
    hfov_deg: float = Field(87.0, gt=10, lt=170)


class ImuConfig(Section):
    rate_hz: float = Field(200.0, ge=100)
    # BMI088-class figures (datasheet noise densities; bias random walks of the same order
    # as Kalibr's defaults for MEMS IMUs).
    gyro_noise_density: float = Field(2.4e-4, ge=0)  # rad/s/sqrt(Hz)
    accel_noise_density: float = Field(1.9e-3, ge=0)  # m/s^2/sqrt(Hz)
    gyro_bias_random_walk: float = Field(2.0e-5, ge=0)  # rad/s^2/sqrt(Hz)
    accel_bias_random_walk: float = Field(3.0e-4, ge=0)  # m/s^3/sqrt(Hz)


class TargetConfig(Section):
    max_speed_mps: float = Field(1.0, gt=0)
    route_waypoints: int = Field(12, ge=2)
    stop_probability: float = Field(0.2, ge=0, le=1)
    start_distance_m: float = Field(3.0, gt=0)


class SimConfig(Section):
    physics_rate_hz: float = Field(500.0, ge=500)
    world: WorldConfig = WorldConfig()
    lidar: LidarConfig = LidarConfig()
    rgbd: RgbdConfig = RgbdConfig()
    stereo: StereoConfig = StereoConfig()
    imu: ImuConfig = ImuConfig()
    target: TargetConfig = TargetConfig()
