"""Synthetic LiDAR + IMU data for the LIO tests: a room of boxes, a ray caster, and an
analytic trajectory whose IMU readings follow from its derivatives.

The lidar and imu frames coincide with the base here unless a test passes extrinsics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from msotq.types import ImuBatch, LidarScan

GRAVITY = np.array([0.0, 0.0, -9.81])


def room_boxes() -> np.ndarray:
    """(B, 2, 3) axis-aligned boxes (min, max): floor, four 1.5 m walls of a 12 x 8 m room, blocks."""
    boxes = [
        [[-6.0, -4.0, -0.2], [6.0, 4.0, 0.0]],  # floor
        [[-6.2, -4.0, 0.0], [-6.0, 4.0, 1.5]],
        [[6.0, -4.0, 0.0], [6.2, 4.0, 1.5]],
        [[-6.0, -4.2, 0.0], [6.0, -4.0, 1.5]],
        [[-6.0, 4.0, 0.0], [6.0, 4.2, 1.5]],
        [[1.0, 1.5, 0.0], [1.8, 2.3, 0.9]],
        [[-2.5, -2.0, 0.0], [-1.7, -1.0, 1.2]],
        [[3.0, -2.8, 0.0], [3.6, -1.6, 0.6]],
        [[-4.0, 1.8, 0.0], [-3.2, 3.0, 1.0]],
        [[-0.5, -3.2, 0.0], [0.3, -2.6, 0.8]],
    ]
    return np.array(boxes, dtype=np.float64)


def ray_cast(origins: np.ndarray, dirs: np.ndarray, boxes: np.ndarray, max_range_m: float = 50.0) -> np.ndarray:
    """Range along each unit ray to the first box surface (slab method); inf for a miss."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs  # (N, 3)
        t0 = (boxes[None, :, 0, :] - origins[:, None, :]) * inv[:, None, :]
        t1 = (boxes[None, :, 1, :] - origins[:, None, :]) * inv[:, None, :]
    t_near = np.nanmax(np.minimum(t0, t1), axis=2)
    t_far = np.nanmin(np.maximum(t0, t1), axis=2)
    hit = (t_near <= t_far) & (t_near > 1e-6)
    t = np.where(hit, t_near, np.inf).min(axis=1)
    return np.where(t <= max_range_m, t, np.inf)


def sample_box_surfaces(boxes: np.ndarray, spacing_m: float = 0.05) -> np.ndarray:
    """Dense points on every box face: a known map for the update tests."""
    out = []
    for lo, hi in boxes:
        for axis in range(3):
            others = [a for a in range(3) if a != axis]
            u = np.arange(lo[others[0]], hi[others[0]] + 1e-9, spacing_m)
            v = np.arange(lo[others[1]], hi[others[1]] + 1e-9, spacing_m)
            U, V = np.meshgrid(u, v, indexing="ij")
            for c in (lo[axis], hi[axis]):
                P = np.zeros((U.size, 3))
                P[:, others[0]], P[:, others[1]], P[:, axis] = U.ravel(), V.ravel(), c
                out.append(P)
    return np.vstack(out)


@dataclass(frozen=True)
class Motion:
    """T_world_body(t): start at rest at (0, 0, 0.4), then a smooth loop with a trot-like
    bounce (4 Hz in z, roll and pitch) after `rest_s`."""

    rest_s: float = 1.0
    speed_scale: float = 1.0
    bounce_m: float = 0.01
    sway_rad: float = 0.02

    def _s(self, t):
        """Eased time: s = 0 at rest, velocity ramps up smoothly (C2)."""
        tau = np.maximum(np.asarray(t, dtype=np.float64) - self.rest_s, 0.0)
        ramp = 2.0
        return np.where(tau < ramp, tau**3 / ramp**2 - tau**4 / (2 * ramp**3), tau - ramp / 2)

    def position(self, t):
        s = self._s(t) * self.speed_scale
        on = (np.asarray(t) > self.rest_s).astype(float)
        return np.stack([2.5 * np.sin(0.25 * s), 1.5 * np.sin(0.5 * s),
                         0.4 + on * self.bounce_m * np.sin(2 * np.pi * 4.0 * (np.asarray(t) - self.rest_s))
                         * np.minimum(np.maximum(np.asarray(t) - self.rest_s, 0), 1.0)], axis=-1)

    def rpy(self, t):
        s = self._s(t) * self.speed_scale
        tt = np.maximum(np.asarray(t) - self.rest_s, 0.0)
        env = np.minimum(tt, 1.0)
        return np.stack([self.sway_rad * env * np.sin(2 * np.pi * 4.0 * tt),
                         self.sway_rad * env * np.cos(2 * np.pi * 2.0 * tt),
                         0.6 * np.sin(0.3 * s)], axis=-1)

    def R(self, t) -> np.ndarray:
        return Rotation.from_euler("xyz", self.rpy(t)).as_matrix()

    def T(self, t: float) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R(t)
        T[:3, 3] = self.position(t)
        return T

    def imu(self, t: np.ndarray, h: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
        """Ideal gyro (body rate) and accelerometer (specific force, body frame) at times t,
        by central differences of the analytic motion (error O(h²), ~1e-7 here)."""
        Rm, Rp, R0 = self.R(t - h), self.R(t + h), self.R(t)
        gyro = Rotation.from_matrix(np.einsum("nji,njk->nik", Rm, Rp)).as_rotvec() / (2 * h)
        acc_w = (self.position(t + h) - 2 * self.position(t) + self.position(t - h)) / h**2
        acc = np.einsum("nji,nj->ni", R0, acc_w - GRAVITY)
        return gyro, acc


def make_imu(motion: Motion, t0: float, t1: float, rate_hz: float = 200.0, rng: np.random.Generator | None = None,
             gyro_std: float = 3.4e-3, acc_std: float = 2.7e-2, gyro_bias=None, acc_bias=None) -> ImuBatch:
    """IMU at `rate_hz`; noise std per sample from the sim's BMI088-class densities at 200 Hz."""
    t = np.arange(t0, t1 + 1e-9, 1.0 / rate_hz)
    gyro, acc = motion.imu(t)
    if rng is not None:
        gyro = gyro + rng.normal(0, gyro_std, gyro.shape)
        acc = acc + rng.normal(0, acc_std, acc.shape)
    if gyro_bias is not None:
        gyro = gyro + gyro_bias
    if acc_bias is not None:
        acc = acc + acc_bias
    return ImuBatch(t, gyro, acc)


def lidar_rays(n_beams: int = 16, n_azimuth: int = 360, vfov_deg: float = 30.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit ray directions in the lidar frame, their ring, and their azimuth index (time order)."""
    elev = np.deg2rad(np.linspace(-vfov_deg / 2, vfov_deg / 2, n_beams))
    az = np.linspace(0, 2 * np.pi, n_azimuth, endpoint=False)
    A, E = np.meshgrid(az, elev, indexing="ij")  # azimuth-major: time order
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
    ring = np.tile(np.arange(n_beams), n_azimuth)
    az_idx = np.repeat(np.arange(n_azimuth), n_beams)
    return d, ring, az_idx


def make_scan(motion: Motion, t_start: float, boxes: np.ndarray, sweep_s: float = 0.1, n_azimuth: int = 360,
              n_beams: int = 16, T_body_lidar: np.ndarray | None = None, range_noise_m: float = 0.0,
              rng: np.random.Generator | None = None, moving: bool = True) -> tuple[LidarScan, np.ndarray]:
    """One rotating sweep: each azimuth column is cast from the body pose at its own time
    (`moving=False` casts every ray from the start pose). Returns the scan (lidar frame)
    and the per-point times (absolute)."""
    T_bl = np.eye(4) if T_body_lidar is None else T_body_lidar
    d_l, ring, az_idx = lidar_rays(n_beams, n_azimuth)
    offs = az_idx * (sweep_s / n_azimuth)
    times = t_start + offs
    col_t = t_start + np.arange(n_azimuth) * (sweep_s / n_azimuth) if moving else np.full(n_azimuth, t_start)
    R_col = motion.R(col_t)  # one pose per azimuth column, shared by its beams
    Rw = (R_col @ T_bl[:3, :3])[az_idx]
    pw = (motion.position(col_t) + np.einsum("nij,j->ni", R_col, T_bl[:3, 3]))[az_idx]
    dirs_w = np.einsum("nij,nj->ni", Rw, d_l)
    r = ray_cast(pw, dirs_w, boxes)
    ok = np.isfinite(r)
    if rng is not None and range_noise_m > 0:
        r = r + rng.normal(0, range_noise_m, r.shape)
    pts = d_l[ok] * r[ok, None]
    scan = LidarScan(t_start, pts, np.ones(int(ok.sum()), np.float32), offs[ok], ring[ok].astype(np.uint16))
    return scan, times[ok]


def yard_boxes() -> np.ndarray:
    """(B, 2, 3) boxes: a 40 m floor and 60 blocks 0.5-2 m wide and 0.5-3 m tall around the origin."""
    rng = np.random.default_rng(7)
    boxes = [[[-20.0, -20.0, -0.2], [20.0, 20.0, 0.0]]]
    for c in rng.uniform(-15, 15, (60, 2)):
        if np.hypot(*c) < 3.0:
            continue
        w, h = rng.uniform(0.5, 2.0, 2), rng.uniform(0.5, 3.0)
        boxes.append([[c[0] - w[0], c[1] - w[1], 0.0], [c[0] + w[0], c[1] + w[1], h]])
    return np.array(boxes)


_YARD = yard_boxes()


def narrow_scan(T_world_sensor: np.ndarray, stamp_s: float) -> LidarScan:
    """A static 70 x 40 degree scan (Livox Avia-like field of view) of the yard, in the sensor frame."""
    az, el = np.meshgrid(np.radians(np.linspace(-35, 35, 140)), np.radians(np.linspace(-20, 20, 40)))
    d = np.c_[(np.cos(el) * np.cos(az)).ravel(), (np.cos(el) * np.sin(az)).ravel(), np.sin(el).ravel()]
    dirs_w = d @ T_world_sensor[:3, :3].T
    r = ray_cast(np.repeat(T_world_sensor[None, :3, 3], d.shape[0], axis=0), dirs_w, _YARD)
    ok = np.isfinite(r)
    pts = d[ok] * r[ok, None]
    n = pts.shape[0]
    return LidarScan(stamp_s, pts, np.ones(n, np.float32), np.zeros(n), np.zeros(n, np.uint16))


def turning_route(n: int) -> list[np.ndarray]:
    """A hand-held turn near the yard's centre: 10 degrees and 5 cm per keyframe."""
    poses = []
    for k in range(n):
        yaw = np.radians(10.0 * k)
        T = np.eye(4)
        T[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
        T[:3, 3] = [0.05 * k * np.cos(yaw) - 1.0, 0.05 * k * np.sin(yaw), 0.8]
        poses.append(T)
    return poses
