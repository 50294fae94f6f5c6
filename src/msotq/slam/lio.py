"""LiDAR-inertial odometry: FAST-LIO2's iterated error-state Kalman filter on an ikd-tree map.

Per scan: IMU propagation to the sweep end, backward de-skew of each point, an iterated update on
point-to-plane residuals (5 neighbours, 0.1 m plane threshold) and a map update. The C++ core
(`lio_kernel`) runs all of it; without it the NumPy references do, which the core is tested
against. Without an IMU the same update runs LiDAR-only ("lo") with a constant-velocity prior.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from msotq.calibration import Calibration
from msotq.config.lio import LioConfig
from msotq.errors import SlamError
from msotq.geometry.se3 import exp_so3, hat, make_T
from msotq.geometry.voxel import voxel_downsample
from msotq.slam import imu_propagation as ip
from msotq.slam import lio_kernel
from msotq.slam.ikdtree import IkdTree
from msotq.slam.imu_propagation import log_so3
from msotq.slam.lio_reference import ReferenceMap, point_to_plane_terms
from msotq.types import ImuBatch, LidarScan, PoseEstimate

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class _Pose:
    R: np.ndarray
    p: np.ndarray


def _pose_boxplus(x: _Pose, dx: np.ndarray) -> _Pose:
    return _Pose(x.R @ exp_so3(dx[0:3]), x.p + dx[3:6])


def _pose_boxminus(a: _Pose, b: _Pose) -> np.ndarray:
    return np.concatenate([log_so3(b.R.T @ a.R), a.p - b.p])


@dataclass
class UpdateInfo:
    iterations: int = 0
    n_valid: int = 0
    converged: bool = False
    degenerate: bool = False
    n_searched: int = 0  # kNN queries over all iterations (core: later iterations reuse neighbours)


def iterated_update(x0, P0: np.ndarray, points_body: np.ndarray, pose_of: Callable, boxplus: Callable,
                    boxminus: Callable, terms_fn: Callable, cfg: LioConfig) -> tuple[object, np.ndarray, UpdateInfo]:
    """FAST-LIO2's iterated update (eq. 18) over a state whose first six error components are [dθ, dp];
    posterior (I − K H) P; converged when every pose |δ| < `convergence_threshold`
    (docs/decisions/slam-lio-convergence.md)."""
    P0_inv = np.linalg.inv(P0)
    x = x0
    info = UpdateInfo()
    A = P0_inv
    for it in range(cfg.max_iterations):
        R, p = pose_of(x)
        terms = terms_fn(points_body, R, p)
        info.iterations = it + 1
        info.n_valid = int(terms.n_valid)
        if terms.n_valid < cfg.min_points_for_update:
            info.degenerate = True
            break
        A = P0_inv.copy()
        A[:6, :6] += terms.HtRinvH
        b = -P0_inv @ boxminus(x, x0)
        b[:6] -= terms.HtRinvz
        delta = np.linalg.solve(A, b)
        x = boxplus(x, delta)
        if np.all(np.abs(delta[:6]) < cfg.convergence_threshold):
            info.converged = True
            break
    P = np.linalg.inv(A) if not info.degenerate else P0
    return x, 0.5 * (P + P.T), info


class _CoreBackend:
    """Every step of a scan in the C++ core (`msotq.slam.lio_kernel`), on an `IkdTree` map."""

    def __init__(self, resolution_m: float) -> None:
        self.map = IkdTree(resolution_m)
        self.propagate = lio_kernel.propagate
        self.deskew_to_end = lio_kernel.deskew_to_end

    def preprocess(self, scan: LidarScan, c: LioConfig, R_body_lidar: np.ndarray,
                   p_body_lidar: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        pts, times, n_bad = lio_kernel.preprocess_scan(scan.points_m, scan.time_offset_s, scan.stamp_s,
                                                       c.point_decimation, c.min_range_m, c.max_range_m,
                                                       R_body_lidar, p_body_lidar)
        return pts, times, int(n_bad)

    def update_nav(self, x_pred: ip.NavState, P_pred: np.ndarray, points_body: np.ndarray,
                   c: LioConfig) -> tuple[ip.NavState, np.ndarray, UpdateInfo]:
        """Neighbours may be reused behind the IMU's prior (`reuse_neighbours_m`)."""
        extra = np.concatenate([x_pred.v, x_pred.bg, x_pred.ba, x_pred.g])
        R, p, e, P_post, info = self._update(points_body, x_pred.R, x_pred.p, extra, P_pred, c, c.reuse_neighbours_m)
        return ip.NavState(R, p, e[0:3], e[3:6], e[6:9], e[9:12]), P_post, info

    def update_pose(self, pred: _Pose, P0: np.ndarray, points_body: np.ndarray,
                    c: LioConfig) -> tuple[_Pose, np.ndarray, UpdateInfo]:
        """No neighbour reuse: the constant-velocity prior is off by centimetres."""
        R, p, _, P, info = self._update(points_body, pred.R, pred.p, np.zeros(0), P0, c, 0.0)
        return _Pose(R, p), P, info

    def _update(self, points_body: np.ndarray, R0: np.ndarray, p0: np.ndarray, extra0: np.ndarray,
                P0: np.ndarray, c: LioConfig,
                reuse_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, UpdateInfo]:
        """The whole iterated update in the core: one call per scan."""
        out = lio_kernel.iekf_update(self.map, points_body, R0, p0, extra0, P0, n_neighbours=c.n_neighbours,
                                     max_neighbour_sq_dist_m2=c.max_neighbour_sq_dist_m2,
                                     plane_threshold_m=c.plane_threshold_m, point_noise_m2=c.point_noise_m2,
                                     max_iterations=c.max_iterations, convergence_threshold=c.convergence_threshold,
                                     min_points=c.min_points_for_update, reuse_radius_m=reuse_m)
        info = UpdateInfo(int(out["iterations"]), int(out["n_valid"]), bool(out["converged"]), bool(out["degenerate"]),
                          int(out["n_searched"]))
        return out["R"], out["p"], out["extra"], out["P"], info


class _ReferenceBackend:
    """The same filter on the NumPy references: `imu_propagation`, `iterated_update`, `lio_reference`."""

    def __init__(self, resolution_m: float) -> None:
        self.map = ReferenceMap(resolution_m)
        self.propagate = ip.propagate
        self.deskew_to_end = ip.deskew_to_end

    def preprocess(self, scan: LidarScan, c: LioConfig, R_body_lidar: np.ndarray,
                   p_body_lidar: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        pts, off = scan.points_m, scan.time_offset_s
        finite = np.isfinite(pts).all(axis=1) & np.isfinite(off)
        idx = np.flatnonzero(finite)
        n_bad = int(finite.shape[0] - idx.shape[0])
        idx = idx[:: c.point_decimation]
        p = pts[idx]
        r2 = np.einsum("ij,ij->i", p, p)
        keep = (r2 >= c.min_range_m**2) & (r2 <= c.max_range_m**2)
        p, t = p[keep], off[idx[keep]]
        return p @ R_body_lidar.T + p_body_lidar, scan.stamp_s + t, n_bad

    def update_nav(self, x_pred: ip.NavState, P_pred: np.ndarray, points_body: np.ndarray,
                   c: LioConfig) -> tuple[ip.NavState, np.ndarray, UpdateInfo]:
        return iterated_update(x_pred, P_pred, points_body, lambda s: (s.R, s.p), ip.boxplus, ip.boxminus,
                               self._terms(c), c)

    def update_pose(self, pred: _Pose, P0: np.ndarray, points_body: np.ndarray,
                    c: LioConfig) -> tuple[_Pose, np.ndarray, UpdateInfo]:
        return iterated_update(pred, P0, points_body, lambda s: (s.R, s.p), _pose_boxplus, _pose_boxminus,
                               self._terms(c), c)

    def _terms(self, c: LioConfig) -> Callable:
        def terms(points_body: np.ndarray, R: np.ndarray, p: np.ndarray):
            return point_to_plane_terms(self.map, points_body, R, p, n_neighbours=c.n_neighbours,
                                        max_neighbour_sq_dist_m2=c.max_neighbour_sq_dist_m2,
                                        plane_threshold_m=c.plane_threshold_m, point_noise_m2=c.point_noise_m2)
        return terms


def make_lio_backend(name: str, resolution_m: float) -> _CoreBackend | _ReferenceBackend:
    """The one choice of the LIO backend: "core" (C++), "reference" (NumPy), or "auto" (the
    core where it is built, else the reference with a warning)."""
    if name in ("auto", "core"):
        try:
            return _CoreBackend(resolution_m)
        except AttributeError as e:  # a core built without the ikd-tree
            if name == "core":
                raise SlamError(f"LIO backend 'core': the C++ ikd-tree/kernel is not available ({e})") from e
            log.warning("LIO: C++ ikd-tree/kernel not available (%s); using the slow NumPy reference", e)
    return _ReferenceBackend(resolution_m)


class LioOdometry:
    """One scan in, one pose out: `process(scan, imu) -> PoseEstimate` (T_world_base, gravity-aligned,
    base at origin at start); `mode` "lio" or "lo", `stats` counts drops, `last_timing_ms` the breakdown."""

    def __init__(self, cfg: LioConfig, calibration: Calibration, mode: str = "lio", backend: str = "auto") -> None:
        if mode not in ("lio", "lo"):
            raise ValueError(f"LioOdometry: mode must be 'lio' or 'lo', got {mode!r}")
        self.cfg = cfg
        self.mode = mode
        self.calibration = calibration
        self.noise = ip.ImuNoise(cfg.acc_cov, cfg.gyr_cov, cfg.bias_acc_cov, cfg.bias_gyr_cov)
        body = "imu" if mode == "lio" else "base"
        T_body_lidar = calibration.T_sensor(body, "lidar")
        self._R_body_lidar, self._p_body_lidar = T_body_lidar[:3, :3].copy(), T_body_lidar[:3, 3].copy()
        self._T_body_base = calibration.T_sensor(body, "base")
        self._backend = make_lio_backend(backend, cfg.map_downsample_m)
        self.map = self._backend.map
        self._propagate = self._backend.propagate
        self._deskew = self._backend.deskew_to_end
        self.stats: dict = {"scans": 0, "nan_points_dropped": 0, "backwards_skipped": 0, "imu_gaps": 0,
                            "uninitialised_scans": 0, "degenerate_updates": 0, "imu_samples": 0}
        self.last_timing_ms: dict[str, float] = {}
        self._initialised = False
        self._t_s: float | None = None  # time of the state
        self._init_buffer: list[ImuBatch] = []
        self._x: ip.NavState | None = None
        self._P = np.eye(ip.DIM)
        self._last_gyro = np.zeros(3)
        self._last_acc = np.zeros(3)
        self._t_imu_last = -np.inf
        # (sweep end, points and times -> points at the end): the last sweep's de-skew, for `deskew`
        self._last_deskew: tuple[float, Callable[[np.ndarray, np.ndarray], np.ndarray]] | None = None
        self._pose: _Pose | None = None  # LO mode
        self._twist_per_s = np.zeros(6)  # LO mode: body twist [ω, v] in rad/s, m/s
        self._last_estimate: PoseEstimate | None = None

    @classmethod
    def from_config(cls, cfg: LioConfig, calibration: Calibration, mode: str = "lio",
                    backend: str = "auto") -> LioOdometry:
        """The filter of the `lio` section on the calibration's extrinsics."""
        return cls(cfg, calibration, mode=mode, backend=backend)

    # ---- preprocessing --------------------------------------------------------------------
    def _preprocess(self, scan: LidarScan) -> tuple[np.ndarray, np.ndarray]:
        """Finite, in-range, decimated body-frame points and their absolute times; a cloud without per-point
        times is the loader's to reject, and all-zero offsets (pre-compensated clouds) de-skew to no change."""
        pts, times, n_bad = self._backend.preprocess(scan, self.cfg, self._R_body_lidar, self._p_body_lidar)
        self.stats["nan_points_dropped"] += n_bad
        return pts, times

    # ---- the two modes ----------------------------------------------------------------------
    def process(self, scan: LidarScan, imu: ImuBatch) -> PoseEstimate:
        """Register one sweep; `imu` holds the samples up to the sweep end (older ones already
        consumed are ignored). Returns the base pose at the sweep end."""
        t0 = time.perf_counter()
        t_end = float(scan.end_stamp_s)
        if self._t_s is not None and t_end <= self._t_s:
            self.stats["backwards_skipped"] += 1
            return self._invalid(t_end)
        self.stats["scans"] += 1
        pts, times = self._preprocess(scan)
        if self.mode == "lio":
            est = self._process_lio(pts, times, t_end, imu, t0)
        else:
            est = self._process_lo(pts, times, t_end, t0)
        self.last_timing_ms["total"] = (time.perf_counter() - t0) * 1e3
        self._last_estimate = est
        return est

    def deskew(self, scan: LidarScan) -> LidarScan:
        """The last sweep given to `process`, every point moved to the LiDAR frame at its end by the same motion,
        for stages that place sweeps with the end pose; a sweep not de-skewed comes back as it is."""
        if self._last_deskew is None or abs(self._last_deskew[0] - float(scan.end_stamp_s)) > 1e-9:
            return scan
        finite = np.isfinite(scan.points_m).all(axis=1) & np.isfinite(scan.time_offset_s)
        body = scan.points_m[finite] @ self._R_body_lidar.T + self._p_body_lidar
        at_end = self._last_deskew[1](body, scan.stamp_s + scan.time_offset_s[finite])
        pts = scan.points_m.copy()
        pts[finite] = (at_end - self._p_body_lidar) @ self._R_body_lidar
        return LidarScan(scan.stamp_s, pts, scan.intensity, scan.time_offset_s, scan.ring, scan.frame_id)

    def _invalid(self, stamp_s: float) -> PoseEstimate:
        T = self._last_estimate.T_world_base if self._last_estimate is not None else np.eye(4)
        return PoseEstimate(stamp_s, T, np.eye(6), valid=False)

    def _new_imu(self, imu: ImuBatch) -> ImuBatch:
        # Samples already consumed (a caller may pass an overlapping batch) are not new.
        if not len(imu) or imu.stamp_s[0] > self._t_imu_last:  # the usual case: no copy
            return imu
        m = imu.stamp_s > self._t_imu_last
        return ImuBatch(imu.stamp_s[m], imu.gyro_radps[m], imu.accel_mps2[m])

    def _initialise(self, t_end: float) -> bool:
        """At rest: gravity direction from the mean specific force, gyro bias from the mean rate."""
        batch = ImuBatch(np.concatenate([b.stamp_s for b in self._init_buffer]),
                         np.vstack([b.gyro_radps for b in self._init_buffer]),
                         np.vstack([b.accel_mps2 for b in self._init_buffer]))
        if len(batch) < self.cfg.init_imu_samples:
            return False
        acc_mean = batch.accel_mps2.mean(axis=0)
        if np.linalg.norm(batch.accel_mps2.std(axis=0)) > 0.5:
            log.warning("LIO: IMU initialisation while moving (accel std %.2f m/s²); gravity may be off",
                        float(np.linalg.norm(batch.accel_mps2.std(axis=0))))
        # Level the base (not the imu), so that the world's x axis is the base's heading at start.
        R_base_imu = self._T_body_base[:3, :3].T
        R_world_imu = ip.gravity_aligned_rotation(R_base_imu @ acc_mean) @ R_base_imu
        # The world origin is the base at start-up, z up; the imu sits at T_base_imu from it.
        # T_world_imu = T_world_base0 T_base_imu with the base at the origin: p = -R_world_imu t_imu_base.
        p_world_imu = -(R_world_imu @ self._T_body_base[:3, 3])
        g = np.array([0.0, 0.0, -self.cfg.gravity_mps2])
        self._x = ip.NavState(R_world_imu, p_world_imu, np.zeros(3), batch.gyro_radps.mean(axis=0), np.zeros(3), g)
        self._P = np.diag(np.concatenate([np.full(3, 1e-4), np.full(3, 1e-6), np.full(3, 1e-2),
                                          np.full(3, 1e-4), np.full(3, 1e-3), np.full(3, 1e-5)]))
        self._last_gyro, self._last_acc = batch.gyro_radps[-1], batch.accel_mps2[-1]
        self._t_s = float(batch.stamp_s[-1])
        self._initialised = True
        return True

    def _process_lio(self, pts: np.ndarray, times: np.ndarray, t_end: float, imu: ImuBatch,
                     t0: float) -> PoseEstimate:
        imu = self._new_imu(imu)
        self.stats["imu_samples"] += len(imu)
        if len(imu):
            self._t_imu_last = float(imu.stamp_s[-1])
        if not self._initialised:
            self._init_buffer.append(imu)
            if not self._initialise(t_end):
                self.stats["uninitialised_scans"] += 1
                self._t_s = t_end
                return self._invalid(t_end)
            # The first scan taken at rest: no motion to remove; it seeds the map.
            x, P = self._x, self._P
            if t_end > self._t_s:
                x, P, _, _ = self._propagate(x, P, self._t_s, t_end, self._last_gyro, self._last_acc,
                                             ImuBatch.empty(), self.noise, self.cfg.max_imu_gap_s)
            self._x, self._P, self._t_s = x, P, t_end
            t1 = time.perf_counter()
            self._update_map(pts, x.R, x.p)
            self.last_timing_ms = {"propagate": 0.0, "deskew": 0.0, "update": 0.0,
                                   "map": (time.perf_counter() - t1) * 1e3}
            return self._estimate_lio(t_end)

        # Forward propagation to the sweep end.
        x_pred, P_pred, trace, n_gaps = self._propagate(self._x, self._P, self._t_s, t_end, self._last_gyro,
                                                        self._last_acc, imu, self.noise, self.cfg.max_imu_gap_s)
        if n_gaps:
            self.stats["imu_gaps"] += n_gaps
            log.warning("LIO: IMU gap over %.1f s before %.3f s; coasting on constant velocity",
                        self.cfg.max_imu_gap_s, t_end)
        if len(imu):
            self._last_gyro, self._last_acc = imu.gyro_radps[-1], imu.accel_mps2[-1]
        t1 = time.perf_counter()
        # Backward propagation: each point to the end pose, from its own time.
        if self.cfg.deskew:
            self._last_deskew = (t_end, lambda q, tq: self._deskew(q, tq, trace, x_pred.R, x_pred.p))
            pts = self._deskew(pts, times, trace, x_pred.R, x_pred.p)
        scan_ds = voxel_downsample(pts, self.cfg.scan_downsample_m)
        t2 = time.perf_counter()
        x_post, P_post, info = self._backend.update_nav(x_pred, P_pred, scan_ds, self.cfg)
        if info.degenerate:
            self.stats["degenerate_updates"] += 1
        t3 = time.perf_counter()
        self._update_map(pts, x_post.R, x_post.p)
        t4 = time.perf_counter()
        self._x, self._P, self._t_s = x_post, P_post, t_end
        self.last_timing_ms = {"propagate": (t1 - t0) * 1e3, "deskew": (t2 - t1) * 1e3,
                               "update": (t3 - t2) * 1e3, "map": (t4 - t3) * 1e3,
                               "iterations": float(info.iterations), "n_valid": float(info.n_valid),
                               "n_searched": float(info.n_searched), "n_points": float(scan_ds.shape[0])}
        return self._estimate_lio(t_end)

    def _process_lo(self, pts: np.ndarray, times: np.ndarray, t_end: float, t0: float) -> PoseEstimate:
        if self._pose is None:
            self._pose = _Pose(np.eye(3), np.zeros(3))
            self._t_s = t_end
            t1 = time.perf_counter()
            self._update_map(pts, self._pose.R, self._pose.p)
            self.last_timing_ms = {"propagate": 0.0, "deskew": 0.0, "update": 0.0,
                                   "map": (time.perf_counter() - t1) * 1e3}
            return self._estimate_lo(t_end, np.eye(6) * 1e-6)
        dt = t_end - self._t_s
        w, v = self._twist_per_s[:3], self._twist_per_s[3:]
        pred = _Pose(self._pose.R @ exp_so3(w * dt), self._pose.p + self._pose.R @ (v * dt))
        t1 = time.perf_counter()
        if self.cfg.deskew:
            self._last_deskew = (t_end, lambda q, tq: ip.deskew_constant_velocity(q, tq, t_end, w, v))
            pts = ip.deskew_constant_velocity(pts, times, t_end, w, v)
        scan_ds = voxel_downsample(pts, self.cfg.scan_downsample_m)
        t2 = time.perf_counter()
        P0 = np.diag(np.concatenate([np.full(3, self.cfg.lo_rot_std_rad**2), np.full(3, self.cfg.lo_trans_std_m**2)]))
        post, P, info = self._backend.update_pose(pred, P0, scan_ds, self.cfg)
        if info.degenerate:
            self.stats["degenerate_updates"] += 1
        t3 = time.perf_counter()
        self._update_map(pts, post.R, post.p)
        t4 = time.perf_counter()
        if dt > 0:
            delta = _pose_boxminus(post, self._pose)  # [log(R_prev^T R), p - p_prev] in world
            self._twist_per_s = np.concatenate([delta[:3], self._pose.R.T @ delta[3:]]) / dt
        self._pose, self._t_s = post, t_end
        self.last_timing_ms = {"propagate": (t1 - t0) * 1e3, "deskew": (t2 - t1) * 1e3,
                               "update": (t3 - t2) * 1e3, "map": (t4 - t3) * 1e3,
                               "iterations": float(info.iterations), "n_valid": float(info.n_valid),
                               "n_searched": float(info.n_searched), "n_points": float(scan_ds.shape[0])}
        return self._estimate_lo(t_end, P)

    # ---- shared pieces ----------------------------------------------------------------------
    def _update_map(self, points_body: np.ndarray, R: np.ndarray, p: np.ndarray) -> None:
        """Insert the de-skewed scan at map resolution (sparse points make planes straddle edges), skipping
        points whose voxel is occupied, as FAST-LIO2's map_incremental does, since that search is costly."""
        world = voxel_downsample(points_body, self.cfg.map_downsample_m) @ R.T + p
        self.map.add_points_to_empty_voxels(world)
        if self.stats["scans"] % 20 == 0:
            self.map.crop_outside(p, self.cfg.map_radius_m)

    def _estimate_lio(self, stamp_s: float) -> PoseEstimate:
        x = self._x
        T_world_base = make_T(x.R, x.p) @ self._T_body_base
        return PoseEstimate(stamp_s, T_world_base, _base_covariance(self._P[:6, :6], x.R, self._T_body_base),
                            velocity_world_mps=x.v)

    def _estimate_lo(self, stamp_s: float, P: np.ndarray) -> PoseEstimate:
        T_world_base = make_T(self._pose.R, self._pose.p)
        v_world = self._pose.R @ self._twist_per_s[3:]
        return PoseEstimate(stamp_s, T_world_base, 0.5 * (P + P.T), velocity_world_mps=v_world)

    def map_points(self) -> np.ndarray:
        """The downsampled global map in the world frame (N, 3)."""
        return np.asarray(self.map.points(), dtype=np.float64).reshape(-1, 3)


def _base_covariance(P_pose: np.ndarray, R_world_body: np.ndarray, T_body_base: np.ndarray) -> np.ndarray:
    """Covariance of [dθ_base (right, base frame), dp_base (world)] from the body's, via
    dθ_base = R_body_baseᵀ dθ and dp_base = dp − R hat(t_body_base) dθ."""
    R_bb, t_bb = T_body_base[:3, :3], T_body_base[:3, 3]
    J = np.zeros((6, 6))
    J[:3, :3] = R_bb.T
    J[3:, :3] = -R_world_body @ hat(t_bb)
    J[3:, 3:] = np.eye(3)
    C = J @ P_pose @ J.T
    return 0.5 * (C + C.T)


__all__ = ["LioOdometry", "UpdateInfo", "iterated_update"]
