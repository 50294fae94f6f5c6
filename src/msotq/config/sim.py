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
    texture_px: int = Field(256, ge=16)
    texture_variants: int = Field(12, ge=1)  # distinct random textures shared by the bodies
    floor_tile_m: float = Field(1.0, gt=0.2)  # floor drawn as tiles so its texture keeps detail
    block_size_m: tuple[float, float] = (0.4, 1.6)  # edge length range of box obstacles
    block_height_m: tuple[float, float] = (0.5, 1.4)
    start_clearance_m: float = Field(1.2, ge=0)  # kept free around the A1 and Husky starts
    texture_cache_dir: str = ""  # empty: ~/.cache/msotq/textures


class LidarConfig(Section):
    rate_hz: float = Field(10.0, gt=0)
    n_beams: int = Field(16, ge=1)
    vertical_fov_deg: float = Field(30.0, gt=0)
    azimuth_steps: int = Field(1024, ge=8)
    # The sweep is cast in this many slices, each at one physics tick with the sensor pose and
    # the world of that tick (clamped to the ticks per sweep); 50 = every tick at 500 Hz.
    time_slices: int = Field(50, ge=1)
    min_range_m: float = Field(0.3, ge=0)
    max_range_m: float = Field(100.0, gt=0)
    range_noise_m: float = Field(0.02, ge=0)
    ray_threads: int = Field(0, ge=0)  # rayTestBatch numThreads; 0 = all cores


class RgbdConfig(Section):
    rate_hz: float = Field(30.0, gt=0)
    width: int = Field(320, ge=16)
    height: int = Field(240, ge=16)
    hfov_deg: float = Field(87.0, gt=10, lt=170)
    near_m: float = Field(0.1, gt=0)
    far_m: float = Field(20.0, gt=0)  # depth range: NaN beyond (colour renders to 60 m)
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
    stop_duration_s: tuple[float, float] = (0.5, 2.5)
    start_distance_m: float = Field(3.0, gt=0)
    max_accel_mps2: float = Field(1.5, gt=0)
    max_yaw_rate_radps: float = Field(2.5, gt=0)  # abrupt turns: the Husky turns in place
    grid_resolution_m: float = Field(0.1, gt=0)
    inflation_m: float = Field(0.55, ge=0)  # Husky half diagonal plus a margin
    # The Husky waits rather than close in on (or turn beside) the A1 nearer than this, base
    # to base: its 0.6 m half diagonal plus the A1's 0.35 m half length. 0 drives through.
    yield_distance_m: float = Field(1.0, ge=0)
    # Scripted route: world (x, y) waypoints; empty = a seeded random route.
    scripted_waypoints_m: tuple[tuple[float, float], ...] = ()


class MountConfig(Section):
    """Sensor mounts on the A1 trunk (base frame: x forward, y left, z up)."""

    lidar_xyz_m: tuple[float, float, float] = (0.05, 0.0, 0.13)  # on top of the trunk
    camera_xyz_m: tuple[float, float, float] = (0.20, 0.0, 0.04)  # the face of the trunk
    camera_pitch_deg: float = 0.0  # positive looks down
    imu_from_urdf: bool = True  # the A1's imu_link


class A1MotionConfig(Section):
    """How recordings move the A1: `walking` (the trot of issue 3, steered along the route by a
    pure-pursuit follower on the robot's own dead-reckoned pose) or `kinematic` (the base set
    along the route each tick, with synthetic gait vibration)."""

    mode: Literal["walking", "kinematic"] = "walking"
    follower_rate_hz: float = Field(20.0, ge=10, le=50)  # the command rate: 10-50 Hz
    lookahead_m: float = Field(0.5, gt=0.05)  # pure pursuit's lookahead along the route
    turn_in_place_rad: float = Field(0.8, gt=0)  # heading error beyond which it stops and turns
    # Curvature speed limit of the follower: v²·κ = v·ω at most this (centripetal), below the
    # locomotion layer's own |v|·|ω| cap so that its clipping never bends the path.
    max_lateral_accel_mps2: float = Field(0.4, gt=0)
    speed_mps: float = Field(0.5, gt=0)
    max_yaw_rate_radps: float = Field(1.0, gt=0)  # the trot's own comfortable turn rate
    follow_distance_m: float = Field(3.0, gt=0)  # along the target's path
    bounce_m: float = Field(0.01, ge=0)  # trot bounce at twice the stride rate
    stride_hz: float = Field(1.0, gt=0)  # one gait cycle; the bounce is at 2x
    roll_pitch_deg: float = Field(1.5, ge=0)
    vibration_m: float = Field(0.002, ge=0)  # high-frequency foot-strike content
    vibration_deg: float = Field(0.3, ge=0)


class FaultConfig(Section):
    """Injected sensor faults; start < 0 disables one."""

    lidar_dropout_start_s: float = -1.0
    lidar_dropout_duration_s: float = Field(0.0, ge=0)
    camera_blackout_start_s: float = -1.0
    camera_blackout_duration_s: float = Field(0.0, ge=0)

    def lidar_out(self, t_s: float) -> bool:
        return _within(t_s, self.lidar_dropout_start_s, self.lidar_dropout_duration_s)

    def camera_out(self, t_s: float) -> bool:
        return _within(t_s, self.camera_blackout_start_s, self.camera_blackout_duration_s)


def _within(t_s: float, start_s: float, duration_s: float) -> bool:
    """start <= t < start + duration, robust to tick times like 150 * 0.002 != 0.3."""
    eps = 1e-9
    return start_s >= 0 and start_s - eps <= t_s < start_s + duration_s - eps


class SimConfig(Section):
    physics_rate_hz: float = Field(500.0, ge=500)
    world: WorldConfig = WorldConfig()
    lidar: LidarConfig = LidarConfig()
    rgbd: RgbdConfig = RgbdConfig()
    stereo: StereoConfig = StereoConfig()
    imu: ImuConfig = ImuConfig()
    target: TargetConfig = TargetConfig()
    mounts: MountConfig = MountConfig()
    a1_motion: A1MotionConfig = A1MotionConfig()
    faults: FaultConfig = FaultConfig()
