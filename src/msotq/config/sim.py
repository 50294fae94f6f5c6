"""Simulator, world and sensor settings."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, model_validator

from msotq.config.base import Section

ScenarioName = Literal["default", "corridor", "blocks", "open", "crowd"]


class WorldConfig(Section):
    """The arena: walls, box obstacles and their textures."""

    scenario: ScenarioName = Field("default", description="World layout to build.")
    arena_size_m: float = Field(20.0, gt=4.0, description="Edge length of the square arena, m.")
    wall_height_m: float = Field(1.5, gt=0.2, description="Height of the arena walls, m.")
    wall_segment_m: float = Field(
        2.0, gt=0.2, description="Length of one wall segment, m; short segments keep textures from smearing.")
    n_blocks: int = Field(14, ge=0, description="Number of box obstacles in the arena.")
    texture_px: int = Field(256, ge=16, description="Edge length of a generated texture, px.")
    texture_variants: int = Field(
        12, ge=1, description="Number of distinct random textures shared by the bodies.")
    floor_tile_m: float = Field(
        1.0, gt=0.2, description="Edge of a floor tile, m; a tiled floor keeps its texture's detail.")
    block_size_m: tuple[float, float] = Field(
        (0.4, 1.6), description="Range (min, max) of a box obstacle's edge length, m.")
    block_height_m: tuple[float, float] = Field(
        (0.5, 1.4), description="Range (min, max) of a box obstacle's height, m.")
    start_clearance_m: float = Field(
        1.2, ge=0, description="Radius kept free of obstacles around the A1 and Husky starts, m.")
    texture_cache_dir: str = Field(
        "", description="Folder of cached textures; empty means ~/.cache/msotq/textures.")


class LidarConfig(Section):
    """The spinning LiDAR: beam pattern, range, noise and ray casting."""

    rate_hz: float = Field(10.0, gt=0, description="Sweep rate, Hz.")
    n_beams: int = Field(16, ge=1, description="Number of vertical beams (rings).")
    vertical_fov_deg: float = Field(30.0, gt=0, description="Vertical field of view, deg.")
    azimuth_steps: int = Field(1024, ge=8, description="Rays per ring and sweep.")
    time_slices: int = Field(
        50, ge=1, description="Slices a sweep is cast in, each at one physics tick's poses "
                              "(clamped to the ticks per sweep; 50 is every tick at 500 Hz).")
    min_range_m: float = Field(0.3, ge=0, description="Returns nearer than this are dropped, m.")
    max_range_m: float = Field(100.0, gt=0, description="Maximum range of a return, m.")
    range_noise_m: float = Field(0.02, ge=0, description="Standard deviation of the range noise, m.")
    ray_threads: int = Field(0, ge=0, description="rayTestBatch thread count; 0 uses all cores.")


class RgbdConfig(Section):
    """The RGB-D camera: image size, field of view and depth noise."""

    rate_hz: float = Field(30.0, gt=0, description="Frame rate, Hz.")
    width: int = Field(320, ge=16, description="Image width, px.")
    height: int = Field(240, ge=16, description="Image height, px.")
    hfov_deg: float = Field(87.0, gt=10, lt=170, description="Horizontal field of view, deg.")
    near_m: float = Field(0.1, gt=0, description="Near clipping plane, m.")
    far_m: float = Field(
        20.0, gt=0, description="Depth range, m: NaN beyond it (colour still renders to 60 m).")
    depth_noise_m: float = Field(
        0.01, ge=0, description="Depth noise standard deviation at 1 m, m; it grows with depth squared.")
    depth_by_rays: bool = Field(
        False, description="With sim.backend embree: depth and segmentation from one Embree ray per pixel "
                           "(colour stays the renderer's), else the renderer's.")


class StereoConfig(Section):
    """The stereo pair: rectified, same intrinsics on both cameras."""

    rate_hz: float = Field(10.0, gt=0, description="Frame rate, Hz.")
    baseline_m: float = Field(0.12, gt=0, description="Distance between the two cameras, m.")
    width: int = Field(320, ge=16, description="Image width, px.")
    height: int = Field(240, ge=16, description="Image height, px.")
    hfov_deg: float = Field(87.0, gt=10, lt=170, description="Horizontal field of view, deg.")


class ImuConfig(Section):
    """The IMU: BMI088-class noise densities, bias random walks of the order of Kalibr's MEMS defaults."""

    rate_hz: float = Field(200.0, ge=100, description="Sample rate, Hz.")
    gyro_noise_density: float = Field(2.4e-4, ge=0, description="Gyro white noise density, rad/s/sqrt(Hz).")
    accel_noise_density: float = Field(1.9e-3, ge=0, description="Accelerometer white noise density, m/s^2/sqrt(Hz).")
    gyro_bias_random_walk: float = Field(2.0e-5, ge=0, description="Gyro bias random walk, rad/s^2/sqrt(Hz).")
    accel_bias_random_walk: float = Field(
        3.0e-4, ge=0, description="Accelerometer bias random walk, m/s^3/sqrt(Hz).")


class TargetConfig(Section):
    """The Husky target: its route, speed limits and how it yields to the A1."""

    max_speed_mps: float = Field(1.0, gt=0, description="Top speed along the route, m/s.")
    route_waypoints: int = Field(12, ge=2, description="Waypoints of a seeded random route.")
    stop_probability: float = Field(0.2, ge=0, le=1, description="Chance of a stop at each waypoint.")
    stop_duration_s: tuple[float, float] = Field(
        (0.5, 2.5), description="Range (min, max) of a stop's duration, s.")
    start_distance_m: float = Field(3.0, gt=0, description="Distance from the A1 at the start, m.")
    max_accel_mps2: float = Field(1.5, gt=0, description="Acceleration limit, m/s^2.")
    max_yaw_rate_radps: float = Field(
        2.5, gt=0, description="Yaw rate limit, rad/s; high so that turns are abrupt (the Husky turns in place).")
    grid_resolution_m: float = Field(0.1, gt=0, description="Cell size of the route planner's grid, m.")
    inflation_m: float = Field(
        0.55, ge=0, description="Obstacle inflation of the route planner, m: the Husky's half diagonal plus a margin.")
    yield_distance_m: float = Field(
        1.0, ge=0, description="Base-to-base distance below which the Husky waits rather than close in on "
                               "or turn beside the A1, m (0.6 m half diagonal + 0.35 m A1 half length); "
                               "0 drives through.")
    scripted_waypoints_m: tuple[tuple[float, float], ...] = Field(
        (), description="Scripted route as world (x, y) waypoints, m; empty means a seeded random route.")
    profile: Literal["gentle", "fast"] = Field(
        "gentle", description="How the Husky drives: gentle (braking and turning in place at every corner) or "
                              "fast (cruising on a smoothed route with curvature-limited turns).")
    fast_speed_mps: tuple[float, float] = Field(
        (1.0, 1.3), description="Fast profile: range (min, max) of the cruise speed, drawn per leg, m/s.")
    fast_lateral_accel_mps2: float = Field(
        1.0, gt=0, description="Fast profile: cap on the centripetal acceleration v^2 * curvature, m/s^2.")
    fast_corner_margin_m: float = Field(
        0.4, ge=0, description="Fast profile: extra inflation of the route planner, m, room for the "
                               "smoothed corners to cut inside the planned ones.")
    fast_hide_probability: float = Field(
        0.5, ge=0, le=1, description="Fast profile: chance that a waypoint lies behind a box, seen from "
                                     "the previous one, so that the route passes out of sight.")


class ActorsConfig(Section):
    """Moving actors beside the target: pedestrians (PyBullet's humanoid) and a look-alike Husky."""

    n_pedestrians: int = Field(0, ge=0, le=6, description="Number of walking pedestrians.")
    update_rate_hz: float = Field(
        100.0, gt=0, description="Rate the actors are moved at, Hz (at most the physics rate): 1.5 cm "
                                 "steps at 1.5 m/s, a fifth of the cost of every 500 Hz tick.")
    pedestrian_speed_mps: tuple[float, float] = Field(
        (0.8, 1.5), description="Range (min, max) of a pedestrian's walking speed, drawn per leg, m/s.")
    pedestrian_accel_mps2: float = Field(1.0, gt=0, description="Pedestrians' acceleration limit, m/s^2.")
    pedestrian_yaw_rate_radps: float = Field(
        2.0, gt=0, description="Pedestrians' turning rate at a corner (they turn standing), rad/s.")
    pedestrian_height_m: float = Field(1.75, gt=0.5, le=2.2, description="Pedestrians' standing height, m.")
    pedestrian_stride_m: float = Field(
        1.3, gt=0.2, description="Length of one gait cycle (two steps), m: the swing's phase advances with distance.")
    pedestrian_clearance_m: float = Field(
        0.45, ge=0, description="Pedestrians' route planner inflation, m: a shoulder half width plus a margin.")
    stop_probability: float = Field(
        0.3, ge=0, le=1, description="Chance that an actor stops at each waypoint of its route.")
    stop_duration_s: tuple[float, float] = Field(
        (1.0, 4.0), description="Range (min, max) of an actor's stop, s.")
    crossing_fraction: float = Field(
        0.5, ge=0, le=1, description="Fraction of a pedestrian's waypoints drawn near the target's route "
                                     "(the A1's likely path) rather than anywhere free.")
    distractor: bool = Field(False, description="Add a second Husky, same model and colour, on its own route.")
    distractor_speed_mps: tuple[float, float] = Field(
        (0.3, 1.0), description="Range (min, max) of the distractor's cruise speed, drawn per leg, m/s.")
    distractor_near_target_fraction: float = Field(
        0.5, ge=0, le=1, description="Fraction of the distractor's waypoints drawn near the target's route, "
                                     "so that it passes near the target and between it and the A1.")
    start_clearance_m: float = Field(
        2.0, ge=0, description="Distance kept between the actors' routes and the A1's start, m.")
    start_separation_m: float = Field(
        1.5, ge=0, description="Least distance between an actor's start and the target's or another actor's, m.")
    scripted_routes_m: tuple[tuple[tuple[float, float], ...], ...] = Field(
        (), description="Scripted routes as world (x, y) waypoints, m, one per actor in order (pedestrians, "
                        "then the distractor), each starting at its first point; actors beyond them are seeded.")


class MountConfig(Section):
    """Sensor mounts on the A1 trunk (base frame: x forward, y left, z up); a rotation is roll, pitch, yaw
    about the base's fixed x, y, z axes, applied in that order."""

    lidar_xyz_m: tuple[float, float, float] = Field(
        (0.05, 0.0, 0.13), description="LiDAR position in the base frame, m: on top of the trunk.")
    camera_xyz_m: tuple[float, float, float] = Field(
        (0.20, 0.0, 0.04), description="T_base_cam_left's translation (the stereo left and RGB-D camera), m: "
                                       "the face of the trunk.")
    camera_rpy_deg: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="T_base_cam_left's rotation from a forward-looking optical frame (z forward, "
                                     "x right, y down), deg; positive pitch looks down.")
    imu_from_urdf: bool = Field(
        True, description="Place the IMU at the A1 URDF's imu_link; false places it at imu_xyz_m, imu_rpy_deg.")
    imu_xyz_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="T_base_imu's translation when imu_from_urdf is false, m.")
    imu_rpy_deg: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="T_base_imu's rotation from the base axes when imu_from_urdf is false, deg.")


class A1MotionConfig(Section):
    """How recordings move the A1: `walking` (the trot, steered by pure pursuit on its dead-reckoned
    pose) or `kinematic` (the base set along the route each tick, with synthetic gait vibration)."""

    mode: Literal["walking", "kinematic"] = Field("walking", description="How the A1 moves in a recording.")
    follower_rate_hz: float = Field(
        20.0, ge=10, le=50, description="Path follower's command rate, Hz (the required 10-50 Hz).")
    lookahead_m: float = Field(0.5, gt=0.05, description="Pure pursuit's lookahead along the route, m.")
    turn_in_place_rad: float = Field(
        0.8, gt=0, description="Heading error beyond which the follower stops and turns in place, rad.")
    max_lateral_accel_mps2: float = Field(
        0.4, gt=0, description="Follower's cap on v·ω (centripetal), m/s^2; below the locomotion layer's "
                               "own |v|·|ω| cap so that its clipping never bends the path.")
    speed_mps: float = Field(0.5, gt=0, description="Follower's forward speed, m/s.")
    max_yaw_rate_radps: float = Field(
        1.0, gt=0, description="Follower's yaw rate limit, rad/s: the trot's comfortable turn rate.")
    follow_distance_m: float = Field(3.0, gt=0, description="Distance kept behind the target along its path, m.")
    bounce_m: float = Field(
        0.01, ge=0, description="Kinematic mode: trot bounce amplitude at twice the stride rate, m.")
    stride_hz: float = Field(1.0, gt=0, description="Kinematic mode: gait cycle rate, Hz; the bounce is at 2x.")
    roll_pitch_deg: float = Field(1.5, ge=0, description="Kinematic mode: roll and pitch sway amplitude, deg.")
    vibration_m: float = Field(
        0.002, ge=0, description="Kinematic mode: high-frequency foot-strike vibration amplitude, m.")
    vibration_deg: float = Field(
        0.3, ge=0, description="Kinematic mode: foot-strike vibration amplitude in rotation, deg.")


class FaultConfig(Section):
    """Injected sensor faults; start < 0 disables one."""

    lidar_dropout_start_s: float = Field(-1.0, description="Time the LiDAR drops out, s; negative disables it.")
    lidar_dropout_duration_s: float = Field(0.0, ge=0, description="Length of the LiDAR dropout, s.")
    camera_blackout_start_s: float = Field(
        -1.0, description="Time the cameras black out, s; negative disables it.")
    camera_blackout_duration_s: float = Field(0.0, ge=0, description="Length of the camera blackout, s.")

    def lidar_out(self, t_s: float) -> bool:
        return _within(t_s, self.lidar_dropout_start_s, self.lidar_dropout_duration_s)

    def camera_out(self, t_s: float) -> bool:
        return _within(t_s, self.camera_blackout_start_s, self.camera_blackout_duration_s)


def _within(t_s: float, start_s: float, duration_s: float) -> bool:
    """start <= t < start + duration, robust to tick times like 150 * 0.002 != 0.3."""
    eps = 1e-9
    return start_s >= 0 and start_s - eps <= t_s < start_s + duration_s - eps


class SimConfig(Section):
    """The simulator: physics rate, world, sensors, target, mounts and faults."""

    physics_rate_hz: float = Field(500.0, ge=500, description="Physics step rate, Hz.")
    backend: Literal["pybullet", "embree"] = Field(
        "embree", description="LiDAR ray caster: Embree over PyBullet's collision shapes, or PyBullet's "
                              "rayTestBatch (the reference; docs/decisions/sim-backend-default.md).")
    camera_colour: Literal["renderer", "rays"] = Field(
        "rays", description="What draws the cameras' colour: PyBullet's tiny renderer, or (with backend "
                                "embree) one Embree ray per pixel shaded as it shades, which also gives the RGB-D "
                                "depth and mask (docs/decisions/sim-colour-by-rays.md).")
    camera_world_cast: Literal["footprints", "embree"] = Field(
        "footprints", description="With the cameras on Embree rays: how their rays meet the static world (floor, "
                                  "walls, blocks), by walking each triangle's screen footprint in the C++ core "
                                  "(the same first hits; the cameras take 0.63x the CPU) or by Embree per ray (the "
                                  "reference). Moving bodies stay on Embree (docs/decisions/sim-camera-footprints.md).")
    world: WorldConfig = Field(WorldConfig(), description="The arena and its obstacles.")
    lidar: LidarConfig = Field(LidarConfig(), description="The LiDAR.")
    rgbd: RgbdConfig = Field(RgbdConfig(), description="The RGB-D camera.")
    stereo: StereoConfig = Field(StereoConfig(), description="The stereo pair.")
    imu: ImuConfig = Field(ImuConfig(), description="The IMU.")
    target: TargetConfig = Field(TargetConfig(), description="The Husky target.")
    actors: ActorsConfig = Field(ActorsConfig(), description="Pedestrians and a look-alike robot.")
    mounts: MountConfig = Field(MountConfig(), description="Sensor mounts on the A1.")
    a1_motion: A1MotionConfig = Field(A1MotionConfig(), description="How recordings move the A1.")
    faults: FaultConfig = Field(FaultConfig(), description="Injected sensor faults.")

    @model_validator(mode="before")
    @classmethod
    def _scenario_presets(cls, data: Any) -> Any:
        """A scenario's presets (SCENARIO_PRESETS) in place of settings left at their defaults (a dumped
        config holds every default), under any other value given."""
        if not isinstance(data, dict):
            return data
        world = data.get("world")
        name = world.get("scenario") if isinstance(world, dict) else getattr(world, "scenario", None)
        preset = SCENARIO_PRESETS.get(name) if isinstance(name, str) else None
        if not preset:
            return data
        out = dict(data)
        for section, values in preset.items():
            given = out.get(section, {})
            if isinstance(given, dict):  # a section given as a model is taken as it is
                fields = cls.model_fields[section].annotation.model_fields
                out[section] = {**given, **{k: v for k, v in values.items()
                                            if k not in given or given[k] == fields[k].default}}
        return out


# What a scenario implies beyond its layout, under any setting given explicitly.
SCENARIO_PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "crowd": {"actors": {"n_pedestrians": 4, "distractor": True}, "target": {"profile": "fast"}},
}
