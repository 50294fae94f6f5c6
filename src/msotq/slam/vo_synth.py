"""Synthetic rectified stereo sequences with exact depth, poses and a matching IMU.

For the VO's tests and benchmark: a textured room (floor, walls, boxes as rectangles) is
ray-cast per pixel in NumPy and textured with `cv2.remap`, so every pixel's depth is known.
The camera rig walks a smooth loop with a gait-like bob and sway; the IMU is differentiated
from the same trajectory. This is evaluation scaffolding: nothing in the VO imports it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from msotq.calibration import Calibration
from msotq.geometry.se3 import exp_so3, inv_se3, log_so3, make_T
from msotq.types import CameraInfo, ImuBatch, StereoPair

# Camera optical frame (z forward, x right, y down) in a base frame (x forward, y left, z up).
R_BASE_CAM = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
GRAVITY_MPS2 = 9.81


@dataclass(frozen=True)
class Rect:
    """A textured rectangle: corner + s*u + t*v for s in [0, su], t in [0, tv] (metres)."""

    corner: np.ndarray
    u: np.ndarray
    v: np.ndarray
    su: float
    tv: float
    tex_offset: tuple[float, float]


def _texture(rng: np.random.Generator, size_px: int = 1024) -> np.ndarray:
    """Blob-and-block texture: corners at several scales for FAST, smooth enough for KLT."""
    coarse = rng.integers(0, 256, (size_px // 32, size_px // 32), dtype=np.uint8)
    img = cv2.resize(coarse, (size_px, size_px), interpolation=cv2.INTER_NEAREST).astype(np.float32) * 0.5
    fine = cv2.resize(rng.integers(0, 256, (size_px // 8, size_px // 8), dtype=np.uint8),
                      (size_px, size_px), interpolation=cv2.INTER_LINEAR).astype(np.float32) * 0.3
    img += fine
    for _ in range(size_px // 4):
        c = (int(rng.integers(0, size_px)), int(rng.integers(0, size_px)))
        col = float(rng.integers(0, 256))
        if rng.random() < 0.5:
            cv2.circle(img, c, int(rng.integers(3, 20)), col, -1)
        else:
            w, h = rng.integers(4, 30, 2)
            cv2.rectangle(img, c, (c[0] + int(w), c[1] + int(h)), col, -1)
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    return np.clip(img, 0, 255).astype(np.uint8)


def room_scene(rng: np.random.Generator, half_size_m: float = 5.0, wall_height_m: float = 2.5,
               n_boxes: int = 8) -> list[Rect]:
    """Floor, four walls and `n_boxes` boxes (their vertical faces) in a square room."""
    h = half_size_m
    ex, ey, ez = np.eye(3)
    rects = [Rect(np.array([-h, -h, 0.0]), ex, ey, 2 * h, 2 * h, (0, 0))]
    for corner, u in (((-h, -h, 0), ex), ((h, -h, 0), ey), ((h, h, 0), -ex), ((-h, h, 0), -ey)):
        rects.append(Rect(np.array(corner, float), u, ez, 2 * h, wall_height_m, tuple(rng.random(2) * 5)))
    for _ in range(n_boxes):
        c = rng.uniform(-h + 0.6, h - 0.6, 2)
        while abs(np.linalg.norm(c) - 3.0) < 1.0:  # keep the 3 m walking loop clear
            c = rng.uniform(-h + 0.6, h - 0.6, 2)
        s = rng.uniform(0.3, 0.8)
        z = rng.uniform(0.4, 1.2)
        x0, y0 = c - s / 2
        for corner, u in (((x0, y0, 0), ex), ((x0 + s, y0, 0), ey), ((x0 + s, y0 + s, 0), -ex),
                          ((x0, y0 + s, 0), -ey)):
            rects.append(Rect(np.array(corner, float), u, ez, s, z, tuple(rng.random(2) * 5)))
        rects.append(Rect(np.array([x0, y0, z]), ex, ey, s, s, tuple(rng.random(2) * 5)))
    return rects


class StereoRenderer:
    """Renders the left/right grey images and the left depth of a scene from a camera pose."""

    def __init__(self, rects: list[Rect], cam: CameraInfo, baseline_m: float, seed: int = 0,
                 texels_per_m: float = 120.0, supersample: int = 2, noise_sigma: float = 1.0) -> None:
        rng = np.random.default_rng(seed)
        self.rects = rects
        self.cam = cam
        self.baseline_m = baseline_m
        self.texture = _texture(rng)
        self.texels_per_m = texels_per_m
        self.supersample = supersample
        self.noise_sigma = noise_sigma
        self._rng = rng
        s = supersample
        w, h = cam.width * s, cam.height * s
        u, v = np.meshgrid((np.arange(w) + 0.5) / s - 0.5, (np.arange(h) + 0.5) / s - 0.5)
        self._rays_cam = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], -1).astype(np.float32)

    def _cast(self, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest hit along each pixel ray; the rectangles are axis-aligned, so each plane
        test is one division per ray."""
        R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
        d = (self._rays_cam.reshape(-1, 3) @ R.T.astype(np.float32)).T.copy()  # (3, N)
        best_t = np.full(d.shape[1], np.inf, dtype=np.float32)
        tex_xy = np.zeros((2, d.shape[1]), dtype=np.float32)
        for r in self.rects:
            ia, ib = int(np.argmax(np.abs(r.u))), int(np.argmax(np.abs(r.v)))
            k = 3 - ia - ib
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.float32(r.corner[k] - o[k]) / d[k]
            ok = (t > 1e-3) & (t < best_t)
            idx = np.flatnonzero(ok)
            if len(idx) == 0:
                continue
            ti = t[idx]
            a = (o[ia] - r.corner[ia] + ti * d[ia, idx]) * np.float32(r.u[ia])
            b = (o[ib] - r.corner[ib] + ti * d[ib, idx]) * np.float32(r.v[ib])
            inside = (a >= 0) & (a <= r.su) & (b >= 0) & (b <= r.tv)
            idx = idx[inside]
            best_t[idx] = ti[inside]
            tex_xy[0, idx] = (a[inside] + r.tex_offset[0]) * self.texels_per_m
            tex_xy[1, idx] = (b[inside] + r.tex_offset[1]) * self.texels_per_m
        return best_t, tex_xy.T

    def render_view(self, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grey image (uint8) and depth along the optical axis (float32, inf where empty)."""
        s = self.supersample
        h, w = self.cam.height * s, self.cam.width * s
        t, tex = self._cast(T_world_cam)
        mx = tex[:, 0].reshape(h, w).astype(np.float32)
        my = tex[:, 1].reshape(h, w).astype(np.float32)
        img = cv2.remap(self.texture, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        img = np.where(np.isfinite(t.reshape(h, w)), img, 0).astype(np.uint8)
        depth = t.reshape(h, w).astype(np.float32)  # rays have unit z, so t is the depth
        if s > 1:
            img = cv2.resize(img, (self.cam.width, self.cam.height), interpolation=cv2.INTER_AREA)
            depth = depth[s // 2::s, s // 2::s]
        if self.noise_sigma > 0:
            noisy = img.astype(np.float32) + self._rng.normal(0, self.noise_sigma, img.shape)
            img = np.clip(noisy, 0, 255).astype(np.uint8)
        return img, depth

    def render_pair(self, stamp_s: float, T_world_camleft: np.ndarray) -> tuple[StereoPair, np.ndarray]:
        T_left_right = make_T(np.eye(3), np.array([self.baseline_m, 0.0, 0.0]))
        left, depth = self.render_view(T_world_camleft)
        right, _ = self.render_view(T_world_camleft @ T_left_right)
        return StereoPair(stamp_s, left, right), depth


def pinhole(width: int, height: int, hfov_deg: float) -> CameraInfo:
    f = width / 2 / np.tan(np.radians(hfov_deg) / 2)
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    return CameraInfo(width, height, K, frame_id="cam_left")


def rig_calibration(cam: CameraInfo, baseline_m: float) -> Calibration:
    """A1-like rig: cameras 0.25 m ahead of and 0.05 m above the base, IMU tilted a little."""
    T_base_cam_left = make_T(R_BASE_CAM, np.array([0.25, baseline_m / 2, 0.05]))
    T_base_cam_right = T_base_cam_left @ make_T(np.eye(3), np.array([baseline_m, 0, 0]))
    T_base_imu = make_T(exp_so3(np.array([0.0, 0.02, 0.01])), np.array([-0.02, 0.0, 0.03]))
    return Calibration(T_base_imu=T_base_imu, T_base_cam_left=T_base_cam_left,
                       T_base_cam_right=T_base_cam_right, cam_left=cam, stereo_baseline_m=baseline_m)


def walking_pose(t_s: float, radius_m: float = 3.0, speed_mps: float = 0.5,
                 height_m: float = 0.3) -> np.ndarray:
    """T_world_base on a circular walk with a trot-like bob (4 Hz) and sway (2 Hz)."""
    w = speed_mps / radius_m
    a = w * t_s
    p = np.array([radius_m * np.cos(a), radius_m * np.sin(a), height_m + 0.01 * np.sin(2 * np.pi * 4 * t_s)])
    yaw = a + np.pi / 2
    roll = np.radians(1.5) * np.sin(2 * np.pi * 2 * t_s)
    pitch = np.radians(1.0) * np.sin(2 * np.pi * 4 * t_s + 0.5)
    R = exp_so3(np.array([0, 0, yaw])) @ exp_so3(np.array([0, pitch, 0])) @ exp_so3(np.array([roll, 0, 0]))
    return make_T(R, p)


def synth_imu(pose_fn, calib: Calibration, t0_s: float, t1_s: float, rate_hz: float = 200.0,
              gyro_noise: float = 2.4e-4, gyro_bias: np.ndarray | None = None,
              seed: int = 0) -> ImuBatch:
    """IMU differentiated from `pose_fn(t) -> T_world_base`, in the imu frame, with noise."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    t = np.arange(t0_s, t1_s + 1e-9, dt)
    bias = np.zeros(3) if gyro_bias is None else np.asarray(gyro_bias, float)
    h = 1e-4
    gyro, acc = [], []
    for ti in t:
        T0 = pose_fn(ti - h) @ calib.T_base_imu
        T1 = pose_fn(ti + h) @ calib.T_base_imu
        Tm = pose_fn(ti) @ calib.T_base_imu
        gyro.append(log_so3(T0[:3, :3].T @ T1[:3, :3]) / (2 * h))
        a_world = (T1[:3, 3] - 2 * Tm[:3, 3] + T0[:3, 3]) / h**2
        acc.append(Tm[:3, :3].T @ (a_world + np.array([0, 0, GRAVITY_MPS2])))
    gyro = np.array(gyro) + bias + rng.normal(0, gyro_noise * np.sqrt(rate_hz), (len(t), 3))
    acc = np.array(acc) + rng.normal(0, 1.9e-3 * np.sqrt(rate_hz), (len(t), 3))
    return ImuBatch(t, gyro, acc)


@dataclass(frozen=True)
class SynthSequence:
    calibration: Calibration
    pairs: list[StereoPair]
    depths: list[np.ndarray]
    gt_T_world_base: list[np.ndarray]
    imu: ImuBatch


def make_sequence(n_frames: int = 30, rate_hz: float = 10.0, width: int = 320, height: int = 240,
                  hfov_deg: float = 87.0, baseline_m: float = 0.12, seed: int = 0,
                  black_frames: tuple[int, int] | None = None, speed_mps: float = 0.5,
                  gyro_bias: np.ndarray | None = None, supersample: int = 2,
                  pose_fn: Callable[[float], np.ndarray] | None = None) -> SynthSequence:
    """A walking sequence (or `pose_fn(t) -> T_world_base`); frames in [black_frames[0], black_frames[1])
    are all black."""
    rng = np.random.default_rng(seed)
    cam = pinhole(width, height, hfov_deg)
    calib = rig_calibration(cam, baseline_m)
    renderer = StereoRenderer(room_scene(rng), cam, baseline_m, seed=seed, supersample=supersample)

    def pose(t: float) -> np.ndarray:
        return walking_pose(t, speed_mps=speed_mps) if pose_fn is None else pose_fn(t)

    pairs, depths, gts = [], [], []
    for i in range(n_frames):
        t = i / rate_hz
        T_wb = pose(t)
        pair, depth = renderer.render_pair(t, T_wb @ calib.T_base_cam_left)
        if black_frames is not None and black_frames[0] <= i < black_frames[1]:
            z = np.zeros_like(pair.left)
            pair = StereoPair(t, z, z)
        pairs.append(pair)
        depths.append(depth)
        gts.append(T_wb)
    imu = synth_imu(pose, calib, -0.05, (n_frames - 1) / rate_hz, gyro_bias=gyro_bias, seed=seed)
    return SynthSequence(calib, pairs, depths, gts, imu)


def relative_T(T_a: np.ndarray, T_b: np.ndarray) -> np.ndarray:
    """T_a^-1 T_b."""
    return inv_se3(T_a) @ T_b
