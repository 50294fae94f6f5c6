"""Simulated sensors (a spinning 16-beam LiDAR, an RGB-D camera, a stereo pair, an IMU) giving
`msotq.types` messages on the simulator's clock; `sensor_calibration` places them on the trunk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from msotq.calibration import R_BASE_OPTICAL, Calibration, T_base_mount
from msotq.config.sim import ImuConfig, LidarConfig, MountConfig, RgbdConfig, SimConfig, StereoConfig
from msotq.geometry.se3 import exp_so3, make_T
from msotq.sim.raycast import RayCaster
from msotq.sim.shading import RayShader
from msotq.types import CameraInfo, DepthImage, Image, ImuSample, LidarScan, StereoPair

GRAVITY_MPS2 = 9.81
# Far clipping plane of every render: colour (and stereo) images show the whole arena; the
# RGB-D depth is cut at its own `far_m` range. One value keeps a shared left render identical.
RENDER_FAR_M = 60.0


def fire_ticks(rate_hz: float, physics_rate_hz: float, tick: int) -> bool:
    """Whether a sensor at `rate_hz` fires at physics tick `tick`: the first tick at or after each
    k / rate_hz, to 1e-9, so that every third 30 Hz frame lands on a 10 Hz stereo tick."""
    k_now = np.floor(tick * rate_hz / physics_rate_hz + 1e-9)
    k_prev = np.floor((tick - 1) * rate_hz / physics_rate_hz + 1e-9) if tick > 0 else -1
    return bool(k_now > k_prev)


# ---------------------------------------------------------------- calibration

def camera_info(width: int, height: int, hfov_deg: float, frame_id: str) -> CameraInfo:
    """Square-pixel pinhole intrinsics of PyBullet's tiny renderer, whose principal point is at
    (W/2, H/2 - 1): it samples at pixel corners and flips rows (tested against ray casts)."""
    fx = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
    K = np.array([[fx, 0, width / 2], [0, fx, height / 2 - 1], [0, 0, 1.0]])
    return CameraInfo(width, height, K, np.zeros(5), frame_id)


def R_base_optical(pitch_down_rad: float = 0.0) -> np.ndarray:
    """Rotation of a forward-looking optical frame (z fwd, x right, y down) in the base frame."""
    # Pitching down is a rotation about the base's +y axis.
    return Rotation.from_rotvec([0.0, pitch_down_rad, 0.0]).as_matrix() @ R_BASE_OPTICAL


def sensor_calibration(cfg: SimConfig, T_base_imu_urdf: np.ndarray) -> Calibration:
    """Every sensor's extrinsics and intrinsics from the configured mounts (the IMU at the URDF's unless
    configured); stereo left is the RGB-D colour camera, the right `baseline_m` along its +x."""
    m: MountConfig = cfg.mounts
    T_base_lidar = make_T(np.eye(3), np.array(m.lidar_xyz_m))
    T_base_cam = T_base_mount(m.camera_xyz_m, m.camera_rpy_deg, R_BASE_OPTICAL)
    T_base_imu = T_base_imu_urdf if m.imu_from_urdf else T_base_mount(m.imu_xyz_m, m.imu_rpy_deg)
    T_cam_left_right = make_T(np.eye(3), np.array([cfg.stereo.baseline_m, 0.0, 0.0]))
    return Calibration(
        T_base_imu=T_base_imu,
        T_base_lidar=T_base_lidar,
        T_base_cam_left=T_base_cam,
        T_base_cam_right=T_base_cam @ T_cam_left_right,
        T_base_cam_rgbd=T_base_cam,
        cam_left=camera_info(cfg.stereo.width, cfg.stereo.height, cfg.stereo.hfov_deg, "cam_left"),
        cam_rgbd=camera_info(cfg.rgbd.width, cfg.rgbd.height, cfg.rgbd.hfov_deg, "cam_rgbd"),
        stereo_baseline_m=cfg.stereo.baseline_m,
        lidar_sweep_s=1.0 / cfg.lidar.rate_hz,
    )


# ---------------------------------------------------------------- LiDAR

def lidar_directions(n_beams: int, vertical_fov_deg: float, azimuth_steps: int) -> np.ndarray:
    """Unit ray directions (azimuth_steps, n_beams, 3) in the lidar frame; azimuth increases
    counter-clockwise from +x, beams from the lowest elevation up (ring 0 = lowest)."""
    el = np.radians(np.linspace(-vertical_fov_deg / 2, vertical_fov_deg / 2, n_beams))
    az = 2 * np.pi * np.arange(azimuth_steps) / azimuth_steps
    A, E = np.meshgrid(az, el, indexing="ij")
    return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1)


class Lidar:
    """A VLP-16-like spinning LiDAR: each azimuth slice of a sweep is cast at its own physics tick,
    pose and time, so a moving sensor's sweep is distorted as a real one's is."""

    def __init__(self, cfg: LidarConfig, physics_rate_hz: float, rng: np.random.Generator,
                 caster: RayCaster) -> None:
        self.cfg = cfg
        self.physics_rate_hz = physics_rate_hz
        self.rng = rng
        self.caster = caster
        self.dirs = lidar_directions(cfg.n_beams, cfg.vertical_fov_deg, cfg.azimuth_steps)
        self.ticks_per_sweep = max(1, int(round(physics_rate_hz / cfg.rate_hz)))
        n_slices = min(cfg.time_slices, self.ticks_per_sweep)
        cols = np.array_split(np.arange(cfg.azimuth_steps), n_slices)
        # Tick (within the sweep) at which each slice is cast, and its rays' span in the sweep's ray order.
        self.slice_ticks = {int(i * self.ticks_per_sweep // n_slices): c for i, c in enumerate(cols)}
        self._slice_rays = {k: (int(c[0]) * cfg.n_beams, (int(c[-1]) + 1) * cfg.n_beams)
                            for k, c in self.slice_ticks.items()}
        n = cfg.azimuth_steps * cfg.n_beams
        self._d_l = self.dirs.reshape(n, 3)
        self._ring = np.tile(np.arange(cfg.n_beams, dtype=np.uint16), cfg.azimuth_steps)
        # The sweep's raw hits, slice by slice: range, body id, cosine of incidence, time offset.
        self._range_m, self._body, self._cos_inc, self._t_s = np.zeros(n), np.zeros(n, np.int64), np.zeros(n), np.zeros(n)
        self._spans: list[tuple[int, int]] = []
        self._sweep_start_tick = 0
        self._lut_key: tuple[int, ...] = ()
        self._lut = np.zeros(0)

    @staticmethod
    def from_config(cfg: SimConfig, rng: np.random.Generator, caster: RayCaster) -> "Lidar":
        return Lidar(cfg.lidar, cfg.physics_rate_hz, rng, caster)

    def process(self, tick: int, T_world_lidar: np.ndarray, reflectivity: dict[int, float]) -> LidarScan | None:
        """Cast the slice due at `tick` (if any); return the sweep when its last slice is cast."""
        k = tick % self.ticks_per_sweep
        if k == 0:
            self._spans = []
            self._sweep_start_tick = tick
        span = self._slice_rays.get(k)
        if span is not None:
            self._cast(span, T_world_lidar, (tick - self._sweep_start_tick) / self.physics_rate_hz)
        if k == self.ticks_per_sweep - 1:
            return self._assemble(reflectivity)
        return None

    def _cast(self, span: tuple[int, int], T_world_lidar: np.ndarray, t_offset_s: float) -> None:
        a, b = span
        d_w = self._d_l[a:b] @ T_world_lidar[:3, :3].T
        hits = self.caster.cast(T_world_lidar[:3, 3], d_w, self.cfg.min_range_m, self.cfg.max_range_m)
        self._range_m[a:b] = hits.range_m
        self._body[a:b] = hits.body_id
        self._cos_inc[a:b] = np.abs(np.einsum("ij,ij->i", hits.normal_w, d_w))
        self._t_s[a:b] = t_offset_s
        self._spans.append(span)

    def _reflectivity_lut(self, reflectivity: dict[int, float], max_body: int) -> np.ndarray:
        """Reflectivity by body id (0.6 for bodies not listed), rebuilt only when the table changes."""
        key = (id(reflectivity), len(reflectivity))
        if key != self._lut_key or max_body >= len(self._lut):
            lut = np.full(max(max_body, max(reflectivity, default=0)) + 1, 0.6)
            lut[list(reflectivity)] = list(reflectivity.values())
            self._lut, self._lut_key = lut, key
        return self._lut

    def _assemble(self, reflectivity: dict[int, float]) -> LidarScan:
        """The sweep's points from its slices' hits: range noise (one draw per ray cast, in ray order),
        the range window, and intensity = reflectivity x cosine of incidence, in 0..255."""
        c = self.cfg
        stamp = self._sweep_start_tick / self.physics_rate_hz
        spans, self._spans = self._spans, []
        if not spans:
            return LidarScan(stamp, np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros(0))
        lo, hi = spans[0][0], spans[-1][1]
        rays = slice(lo, hi) if sum(b - a for a, b in spans) == hi - lo else np.concatenate(
            [np.arange(a, b) for a, b in spans])
        rng_m = self._range_m[rays] + self.rng.normal(0.0, c.range_noise_m, len(self._range_m[rays]))
        keep = (rng_m >= c.min_range_m) & (rng_m <= c.max_range_m)  # a miss (inf) is out of range
        idx = np.flatnonzero(keep) + lo if isinstance(rays, slice) else rays[keep]
        body = self._body[idx]
        refl = self._reflectivity_lut(reflectivity, int(body.max(initial=0)))[body]
        return LidarScan(stamp, self._d_l.take(idx, axis=0) * rng_m[keep, None], (255.0 * refl * self._cos_inc[idx]).astype(np.float32),
                         self._t_s[idx], self._ring[idx])


# ---------------------------------------------------------------- cameras

def view_matrix(T_world_cam: np.ndarray) -> list[float]:
    """PyBullet (OpenGL, column-major) view matrix of an optical frame z fwd, x right, y down."""
    # OpenGL's camera looks along -z with y up: flip the optical y and z axes.
    T_cam_gl = np.diag([1.0, -1.0, -1.0, 1.0])
    T_gl_world = np.linalg.inv(T_world_cam @ T_cam_gl)
    return T_gl_world.T.reshape(-1).tolist()


def projection_matrix(info: CameraInfo, near_m: float, far_m: float) -> list[float]:
    vfov_deg = np.degrees(2 * np.arctan((info.height / 2) / info.fy))
    import pybullet as pb

    return pb.computeProjectionMatrixFOV(vfov_deg, info.width / info.height, near_m, far_m)


def linear_depth_m(zbuffer: np.ndarray, near_m: float, far_m: float) -> np.ndarray:
    """Depth along the optical axis from OpenGL's non-linear [0, 1] z-buffer."""
    return far_m * near_m / (far_m - (far_m - near_m) * zbuffer)


def render(client: int, info: CameraInfo, T_world_cam: np.ndarray, near_m: float, far_m: float,
           segmentation: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """RGB (H, W, 3) uint8, depth (H, W) float64 metres (inf: nothing within far) and, if asked,
    the body-id segmentation (H, W) int32 (-1: background)."""
    import pybullet as pb

    flags = 0 if segmentation else pb.ER_NO_SEGMENTATION_MASK
    _, _, rgba, zbuf, seg = pb.getCameraImage(
        info.width, info.height, view_matrix(T_world_cam), projection_matrix(info, near_m, far_m),
        renderer=pb.ER_TINY_RENDERER, flags=flags, physicsClientId=client)
    rgb = np.asarray(rgba, np.uint8).reshape(info.height, info.width, 4)[:, :, :3]
    z = np.asarray(zbuf, np.float64).reshape(info.height, info.width)
    depth = linear_depth_m(z, near_m, far_m)
    depth[depth >= far_m * (1 - 1e-4)] = np.inf  # the cleared z-buffer (1.0): nothing within far
    seg_ids = np.asarray(seg, np.int32).reshape(info.height, info.width) if segmentation else None
    return np.ascontiguousarray(rgb), depth, seg_ids


@dataclass(frozen=True)
class RgbdFrame:
    """One RGB-D frame. `gt_segmentation` (PyBullet body id per pixel, -1 background) is simulator
    GROUND TRUTH: for detector labels and evaluation only, never for perception."""

    color: Image
    depth: DepthImage
    gt_segmentation: np.ndarray


def pixel_rays(info: CameraInfo) -> tuple[np.ndarray, np.ndarray]:
    """Unit rays (H * W, 3) in the optical frame through each pixel (row-major, at the pixel
    coordinates that `camera_info`'s K maps them to), and each ray's depth per unit range."""
    v, u = np.mgrid[0:info.height, 0:info.width]
    d = np.stack([(u - info.K[0, 2]) / info.fx, (v - info.K[1, 2]) / info.fy, np.ones(u.shape)], axis=-1).reshape(-1, 3)
    n = np.linalg.norm(d, axis=1)
    return d / n[:, None], 1.0 / n


def cast_depth(caster: RayCaster, info: CameraInfo, rays: tuple[np.ndarray, np.ndarray], T_world_cam: np.ndarray,
               near_m: float, far_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) along the optical axis (inf: nothing within `far_m`) and body-id segmentation
    (H, W) int32 (-1: background) from one ray per pixel, as `render` gives them."""
    depth, seg, _ = cast_image(caster, info, rays, T_world_cam, near_m, far_m)
    return depth, seg


def cast_image(caster: RayCaster, info: CameraInfo, rays: tuple[np.ndarray, np.ndarray], T_world_cam: np.ndarray,
               near_m: float, far_m: float, shader: RayShader | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """`cast_depth`'s depth and segmentation and, with `shader` (over an `EmbreeCaster`), the RGB (H, W, 3)
    uint8 of the same rays, shaded as the renderer shades (white beyond `far_m`)."""
    d_c, z_per_m = rays
    dirs_w, far_ray_m = d_c @ T_world_cam[:3, :3].T, far_m / z_per_m.min()
    if getattr(caster, "world_by_footprints", False):  # an EmbreeCaster told so (sim.camera_world_cast)
        hits = caster.cast_pinhole(T_world_cam, info.K, info.width, info.height, dirs_w, near_m,  # type: ignore
                                   far_ray_m, surface=shader is not None)
    elif shader is None:
        hits = caster.cast(T_world_cam[:3, 3], dirs_w, near_m, far_ray_m)
    else:
        hits = caster.cast(T_world_cam[:3, 3], dirs_w, near_m, far_ray_m, surface=True)  # type: ignore[call-arg]
    depth = hits.range_m * z_per_m
    out = ~(depth <= far_m)  # a miss (inf) too
    depth[out] = np.inf
    seg = hits.body_id.astype(np.int32)
    seg[out] = -1
    rgb = None if shader is None else shader.shade(hits, ~out).reshape(info.height, info.width, 3)
    return depth.reshape(info.height, info.width), seg.reshape(info.height, info.width), rgb


class RgbdCamera:
    """An RGB-D camera: colour and depth aligned (one optical frame), depth noise ~ z^2. Colour comes
    from the renderer, or with `shader` from `caster`'s rays; depth and segmentation from `caster`
    (one ray per pixel) if given, else from the renderer."""

    def __init__(self, cfg: RgbdConfig, rng: np.random.Generator, caster: RayCaster | None = None,
                 shader: RayShader | None = None) -> None:
        self.cfg = cfg
        self.rng = rng
        self.info = camera_info(cfg.width, cfg.height, cfg.hfov_deg, "cam_rgbd")
        self.caster = caster
        self.shader = shader if caster is not None else None
        self._rays = pixel_rays(self.info) if caster is not None else None

    @staticmethod
    def from_config(cfg: SimConfig, rng: np.random.Generator, caster: RayCaster | None = None,
                    shader: RayShader | None = None) -> "RgbdCamera":
        return RgbdCamera(cfg.rgbd, rng, caster, shader)

    def process(self, client: int, stamp_s: float, T_world_cam: np.ndarray, blackout: bool = False) -> RgbdFrame:
        c = self.cfg
        if self.caster is None:
            rgb, depth, seg = render(client, self.info, T_world_cam, c.near_m, RENDER_FAR_M)
        elif self.shader is not None:
            depth, seg, rgb = cast_image(self.caster, self.info, self._rays, T_world_cam, c.near_m, RENDER_FAR_M,
                                         self.shader)
        else:
            rgb, _, _ = render(client, self.info, T_world_cam, c.near_m, RENDER_FAR_M, segmentation=False)
            depth, seg = cast_depth(self.caster, self.info, self._rays, T_world_cam, c.near_m, RENDER_FAR_M)
        return self.from_render(stamp_s, rgb, depth, seg, blackout)

    def from_render(self, stamp_s: float, rgb: np.ndarray, depth: np.ndarray, seg: np.ndarray,
                    blackout: bool = False) -> RgbdFrame:
        c = self.cfg
        valid = np.isfinite(depth) & (depth <= c.far_m)
        noisy = np.full(depth.shape, np.nan)
        noisy[valid] = depth[valid] * (1.0 + self.rng.normal(0.0, 1.0, int(valid.sum())) * c.depth_noise_m * depth[valid])
        if blackout:
            rgb = np.zeros_like(rgb)
            noisy = np.full_like(noisy, np.nan)
        return RgbdFrame(Image(stamp_s, rgb, "cam_rgbd"), DepthImage(stamp_s, noisy.astype(np.float32), "cam_rgbd"),
                         seg)


def to_mono8(rgb: np.ndarray) -> np.ndarray:
    """ITU-R BT.601 luma, as OpenCV's RGB2GRAY."""
    g = rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114
    return np.clip(np.rint(g), 0, 255).astype(np.uint8)


class StereoCamera:
    """A rectified grey stereo pair: same intrinsics, parallel axes, right = left + B along x; drawn by
    the renderer, or by `caster`'s rays shaded by `shader` if both are given."""

    def __init__(self, cfg: StereoConfig, near_m: float = 0.1, far_m: float = RENDER_FAR_M,
                 caster: RayCaster | None = None, shader: RayShader | None = None) -> None:
        self.cfg = cfg
        self.near_m, self.far_m = near_m, far_m
        self.info_left = camera_info(cfg.width, cfg.height, cfg.hfov_deg, "cam_left")
        self.info_right = camera_info(cfg.width, cfg.height, cfg.hfov_deg, "cam_right")
        self.caster, self.shader = (caster, shader) if caster is not None and shader is not None else (None, None)
        self._rays = pixel_rays(self.info_left) if self.shader is not None else None

    @staticmethod
    def from_config(cfg: SimConfig, caster: RayCaster | None = None, shader: RayShader | None = None) -> "StereoCamera":
        return StereoCamera(cfg.stereo, cfg.rgbd.near_m, RENDER_FAR_M, caster, shader)

    def _colour(self, client: int, info: CameraInfo, T_world_cam: np.ndarray) -> np.ndarray:
        if self.shader is None:
            return render(client, info, T_world_cam, self.near_m, self.far_m, False)[0]
        return cast_image(self.caster, info, self._rays, T_world_cam, self.near_m, self.far_m, self.shader)[2]

    def shares_rgbd_render(self, rgbd: RgbdCamera) -> bool:
        return np.allclose(self.info_left.K, rgbd.info.K) and (self.info_left.width, self.info_left.height) == (
            rgbd.info.width, rgbd.info.height)

    def process(self, client: int, stamp_s: float, T_world_left: np.ndarray, T_world_right: np.ndarray,
                left_rgb: np.ndarray | None = None, blackout: bool = False) -> StereoPair:
        """Render the pair; `left_rgb` reuses an RGB-D render of the same pose and time."""
        if left_rgb is None:
            left_rgb = self._colour(client, self.info_left, T_world_left)
        right_rgb = self._colour(client, self.info_right, T_world_right)
        left, right = to_mono8(left_rgb), to_mono8(right_rgb)
        if blackout:
            left, right = np.zeros_like(left), np.zeros_like(right)
        return StereoPair(stamp_s, left, right)


# ---------------------------------------------------------------- IMU

@dataclass(frozen=True)
class ImuTruth:
    """IMU-frame state at one physics tick: pose in the world and the frame origin's velocity."""

    t_s: float
    R_world_imu: np.ndarray
    p_world_m: np.ndarray
    v_world_mps: np.ndarray


class Imu:
    """A BMI088-class IMU: each sample is the period's mean (f = R_imu_world (dv/dt − g), ω = log(R_{k−1}ᵀ R_k)
    / dt), plus white noise density·√rate and a bias random walk rw·√dt per sample."""

    def __init__(self, cfg: ImuConfig, rng: np.random.Generator, gravity_mps2: float = GRAVITY_MPS2) -> None:
        self.cfg = cfg
        self.rng = rng
        self.g_world = np.array([0.0, 0.0, -gravity_mps2])
        self.dt_s = 1.0 / cfg.rate_hz
        self._k = 0  # next sample index: time k * dt
        self._prev_tick: ImuTruth | None = None
        self._prev_sample: tuple[np.ndarray, np.ndarray] | None = None  # (R, v) at the last sample time
        self.gyro_bias = np.zeros(3)
        self.accel_bias = np.zeros(3)

    @staticmethod
    def from_config(cfg: SimConfig, rng: np.random.Generator) -> "Imu":
        return Imu(cfg.imu, rng)

    def process(self, state: ImuTruth) -> list[ImuSample]:
        """Feed one physics tick; return the samples whose times fall in (previous tick, this tick]."""
        out: list[ImuSample] = []
        prev = self._prev_tick
        self._prev_tick = state
        if prev is None:
            # The first tick: start the sample clock here.
            self._k = int(np.ceil(state.t_s * self.cfg.rate_hz - 1e-9))
            if abs(self._k * self.dt_s - state.t_s) < 1e-9:
                self._prev_sample = (state.R_world_imu, state.v_world_mps)
                self._k += 1
            return out
        while self._k * self.dt_s <= state.t_s + 1e-9:
            t_k = self._k * self.dt_s
            a = (t_k - prev.t_s) / (state.t_s - prev.t_s)
            R_k = _slerp(prev.R_world_imu, state.R_world_imu, a)
            v_k = (1 - a) * prev.v_world_mps + a * state.v_world_mps
            if self._prev_sample is not None:
                out.append(self._sample(t_k, *self._prev_sample, R_k, v_k))
            self._prev_sample = (R_k, v_k)
            self._k += 1
        return out

    def _sample(self, t_s: float, R0: np.ndarray, v0: np.ndarray, R1: np.ndarray, v1: np.ndarray) -> ImuSample:
        dt = self.dt_s
        w = log_so3_small(R0.T @ R1)
        gyro = w / dt
        R_mid = R0 @ exp_so3(0.5 * w)
        accel = R_mid.T @ ((v1 - v0) / dt - self.g_world)
        c = self.cfg
        self.gyro_bias = self.gyro_bias + self.rng.normal(0, c.gyro_bias_random_walk * np.sqrt(dt), 3)
        self.accel_bias = self.accel_bias + self.rng.normal(0, c.accel_bias_random_walk * np.sqrt(dt), 3)
        gyro = gyro + self.gyro_bias + self.rng.normal(0, c.gyro_noise_density * np.sqrt(c.rate_hz), 3)
        accel = accel + self.accel_bias + self.rng.normal(0, c.accel_noise_density * np.sqrt(c.rate_hz), 3)
        return ImuSample(t_s, gyro, accel)


def log_so3_small(R: np.ndarray) -> np.ndarray:
    """Rotation vector of R for angles below pi (no scipy: this runs at the IMU rate)."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(c))
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-6:
        return 0.5 * v  # first order: R ~ I + hat(w)
    return theta / (2.0 * np.sin(theta)) * v


def _slerp(R0: np.ndarray, R1: np.ndarray, a: float) -> np.ndarray:
    if a <= 0.0:
        return R0
    if a >= 1.0:
        return R1
    return R0 @ exp_so3(a * log_so3_small(R0.T @ R1))
