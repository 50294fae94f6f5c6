"""LiDAR-inertial odometry: FAST-LIO2's iterated error-state Kalman filter on an ikd-tree map.

Per scan: IMU propagation to the sweep end, backward de-skew of each point, an iterated update on
point-to-plane residuals (5 neighbours, 0.1 m plane threshold) and a map update. The C++ core
(`lio_kernel`) runs all of it; without it the NumPy references do, which the core is tested
against. Without an IMU the same update runs LiDAR-only ("lo") with a constant-velocity prior.

In "lo", as in KISS-ICP, pairs are gated at 3 sigma of the prior's observed error and weighted by a
Geman-McClure kernel of scale sigma, then refined at a tight gate, last on the scan at the map voxel; voxels and the range cap left on
"auto" follow the scans' ranges; each scan's normalised information says whether it is degenerate. A scan
that lands far from its prior is registered again from other starts, the lowest robust cost kept (`lo_robust`).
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
from msotq.geometry.se3 import base_covariance, exp_so3, make_T
from msotq.geometry.voxel import voxel_downsample
from msotq.slam import imu_propagation as ip
from msotq.slam import lio_kernel, lo_prior
from msotq.slam.ikdtree import IkdTree
from msotq.slam.imu_propagation import log_so3
from msotq.slam.lio_reference import ReferenceMap, point_to_plane_terms
from msotq.slam.lo_global import LastScanMatcher
from msotq.slam.lo_robust import AdaptiveThreshold, degeneracy, plane_cost, prior_error_m, search_pose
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
    information: np.ndarray | None = None  # 6 x 6 pose block of HᵀR⁻¹H at the last linearisation


@dataclass(frozen=True)
class Gate:
    """Correspondence gate and robust kernel of one update (0, 0: FAST-LIO2's range score, unweighted)."""

    max_correspondence_m: float = 0.0
    kernel_scale_m: float = 0.0
    max_iterations: int = 4
    convergence_threshold: float = 0.001


def iterated_update(x0, P0: np.ndarray, points_body: np.ndarray, pose_of: Callable, boxplus: Callable,
                    boxminus: Callable, terms_fn: Callable, cfg: LioConfig,
                    gate: Gate | None = None) -> tuple[object, np.ndarray, UpdateInfo]:
    """FAST-LIO2's iterated update (eq. 18) over a state whose first six error components are [dθ, dp];
    posterior (I − K H) P; converged when every pose |δ| < the gate's threshold (docs/decisions/slam-lio-convergence.md)."""
    gate = gate or Gate(0.0, 0.0, cfg.max_iterations, cfg.convergence_threshold)
    P0_inv = np.linalg.inv(P0)
    x = x0
    info = UpdateInfo()
    A = P0_inv
    for it in range(gate.max_iterations):
        R, p = pose_of(x)
        terms = terms_fn(points_body, R, p)
        info.iterations = it + 1
        info.n_valid = int(terms.n_valid)
        info.information = terms.HtRinvH[:6, :6]
        if terms.n_valid < cfg.min_points_for_update:
            info.degenerate = True
            break
        A = P0_inv.copy()
        A[:6, :6] += terms.HtRinvH
        b = -P0_inv @ boxminus(x, x0)
        b[:6] -= terms.HtRinvz
        delta = np.linalg.solve(A, b)
        x = boxplus(x, delta)
        if np.all(np.abs(delta[:6]) < gate.convergence_threshold):
            info.converged = True
            break
    P = np.linalg.inv(A) if not info.degenerate else P0
    return x, 0.5 * (P + P.T), info


class _CoreBackend:
    """Every step of a scan in the C++ core (`msotq.slam.lio_kernel`), on an `IkdTree` map."""

    def __init__(self, resolution_m: float) -> None:
        self.map = IkdTree(resolution_m)
        self.propagate = lio_kernel.propagate
        self.plane_terms = lio_kernel.point_to_plane_terms
        self.deskew_to_end = lio_kernel.deskew_to_end

    def preprocess(self, scan: LidarScan, decimation: int, min_range_m: float, max_range_m: float,
                   R_body_lidar: np.ndarray, p_body_lidar: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        pts, times, n_bad = lio_kernel.preprocess_scan(scan.points_m, scan.time_offset_s, scan.stamp_s,
                                                       decimation, min_range_m, max_range_m,
                                                       R_body_lidar, p_body_lidar)
        return pts, times, int(n_bad)

    def update_nav(self, x_pred: ip.NavState, P_pred: np.ndarray, points_body: np.ndarray,
                   c: LioConfig, gate: Gate) -> tuple[ip.NavState, np.ndarray, UpdateInfo]:
        """Neighbours may be reused behind the IMU's prior (`reuse_neighbours_m`)."""
        extra = np.concatenate([x_pred.v, x_pred.bg, x_pred.ba, x_pred.g])
        R, p, e, P_post, info = self._update(points_body, x_pred.R, x_pred.p, extra, P_pred, c, c.reuse_neighbours_m,
                                             gate)
        return ip.NavState(R, p, e[0:3], e[3:6], e[6:9], e[9:12]), P_post, info

    def update_pose(self, pred: _Pose, P0: np.ndarray, points_body: np.ndarray,
                    c: LioConfig, gate: Gate) -> tuple[_Pose, np.ndarray, UpdateInfo]:
        """No neighbour reuse beyond the exact one: the constant-velocity prior may be far off."""
        R, p, _, P, info = self._update(points_body, pred.R, pred.p, np.zeros(0), P0, c, 0.0, gate)
        return _Pose(R, p), P, info

    def _update(self, points_body: np.ndarray, R0: np.ndarray, p0: np.ndarray, extra0: np.ndarray,
                P0: np.ndarray, c: LioConfig, reuse_m: float,
                gate: Gate) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, UpdateInfo]:
        """The whole iterated update in the core: one call per scan."""
        out = lio_kernel.iekf_update(self.map, points_body, R0, p0, extra0, P0, n_neighbours=c.n_neighbours,
                                     max_neighbour_sq_dist_m2=c.max_neighbour_sq_dist_m2,
                                     plane_threshold_m=c.plane_threshold_m, point_noise_m2=c.point_noise_m2,
                                     max_iterations=gate.max_iterations,
                                     convergence_threshold=gate.convergence_threshold,
                                     min_points=c.min_points_for_update, reuse_radius_m=reuse_m,
                                     max_correspondence_m=gate.max_correspondence_m,
                                     kernel_scale_m=gate.kernel_scale_m)
        info = UpdateInfo(int(out["iterations"]), int(out["n_valid"]), bool(out["converged"]), bool(out["degenerate"]),
                          int(out["n_searched"]), out["information"])
        return out["R"], out["p"], out["extra"], out["P"], info


class _ReferenceBackend:
    """The same filter on the NumPy references: `imu_propagation`, `iterated_update`, `lio_reference`."""

    def __init__(self, resolution_m: float) -> None:
        self.map = ReferenceMap(resolution_m)
        self.propagate = ip.propagate
        self.plane_terms = point_to_plane_terms
        self.deskew_to_end = ip.deskew_to_end

    def preprocess(self, scan: LidarScan, decimation: int, min_range_m: float, max_range_m: float,
                   R_body_lidar: np.ndarray, p_body_lidar: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        pts, off = scan.points_m, scan.time_offset_s
        finite = np.isfinite(pts).all(axis=1) & np.isfinite(off)
        idx = np.flatnonzero(finite)
        n_bad = int(finite.shape[0] - idx.shape[0])
        idx = idx[::decimation]
        p = pts[idx]
        r2 = np.einsum("ij,ij->i", p, p)
        keep = (r2 >= min_range_m**2) & (r2 <= max_range_m**2)
        p, t = p[keep], off[idx[keep]]
        return p @ R_body_lidar.T + p_body_lidar, scan.stamp_s + t, n_bad

    def update_nav(self, x_pred: ip.NavState, P_pred: np.ndarray, points_body: np.ndarray,
                   c: LioConfig, gate: Gate) -> tuple[ip.NavState, np.ndarray, UpdateInfo]:
        return iterated_update(x_pred, P_pred, points_body, lambda s: (s.R, s.p), ip.boxplus, ip.boxminus,
                               self._terms(c, gate), c, gate)

    def update_pose(self, pred: _Pose, P0: np.ndarray, points_body: np.ndarray,
                    c: LioConfig, gate: Gate) -> tuple[_Pose, np.ndarray, UpdateInfo]:
        return iterated_update(pred, P0, points_body, lambda s: (s.R, s.p), _pose_boxplus, _pose_boxminus,
                               self._terms(c, gate), c, gate)

    def _terms(self, c: LioConfig, gate: Gate) -> Callable:
        def terms(points_body: np.ndarray, R: np.ndarray, p: np.ndarray):
            return point_to_plane_terms(self.map, points_body, R, p, n_neighbours=c.n_neighbours,
                                        max_neighbour_sq_dist_m2=c.max_neighbour_sq_dist_m2,
                                        plane_threshold_m=c.plane_threshold_m, point_noise_m2=c.point_noise_m2,
                                        max_correspondence_m=gate.max_correspondence_m,
                                        kernel_scale_m=gate.kernel_scale_m)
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
        self._points = cfg.point_settings(mode)
        self._backend_name = backend
        # An "auto" map voxel is known at the first scan; the backend is made again then.
        map_voxel = self._points.map_downsample_m
        self._backend = make_lio_backend(backend, 0.1 if map_voxel == "auto" else map_voxel)
        self.map = self._backend.map
        self._propagate = self._backend.propagate
        self._deskew = self._backend.deskew_to_end
        self._map_voxel_m: float | None = None if map_voxel == "auto" else float(map_voxel)
        self._threshold = AdaptiveThreshold(cfg.lo_initial_threshold_m, cfg.lo_min_motion_m)
        self.stats: dict = {"scans": 0, "nan_points_dropped": 0, "backwards_skipped": 0, "imu_gaps": 0,
                            "uninitialised_scans": 0, "degenerate_updates": 0, "imu_samples": 0,
                            "degenerate_scans": 0, "deskew": "none", "lo_restarts": 0, "lo_restarts_won": 0,
                            "lo_global_starts": 0, "lo_global_starts_won": 0}
        self._scale: dict[str, float] = {}
        self._last_scan = LastScanMatcher(cfg.lo_search_radius_m,  # the global start's
                                          enabled=cfg.lo_restarts == "on" and cfg.lo_global_start == "on")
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
        self._dt_prev_s: float | None = None  # LO mode: the last interval between scans
        self._last_estimate: PoseEstimate | None = None

    @classmethod
    def from_config(cls, cfg: LioConfig, calibration: Calibration, mode: str = "lio",
                    backend: str = "auto") -> LioOdometry:
        """The filter of the `lio` section on the calibration's extrinsics."""
        return cls(cfg, calibration, mode=mode, backend=backend)

    # ---- preprocessing --------------------------------------------------------------------
    def _scan_scale(self, scan: LidarScan) -> dict[str, float]:
        """"auto" settings (docs/decisions/slam-lo-auto-scale.md): range cap 3 x this scan's 90th percentile; voxel
        `scan_voxel_per_range` x the first scan's median range (fixed: a changing voxel moves the optimum), map a fifth."""
        c, s = self.cfg, self._points
        pts = scan.points_m[:: max(1, len(scan) // 4096)]  # percentiles from a few thousand points
        r = np.linalg.norm(pts[np.isfinite(pts).all(axis=1)], axis=1)
        r = r[r >= c.min_range_m]
        r50, r90 = (np.percentile(r, [50, 90]) if r.size else (10.0, 30.0))
        max_range = 3.0 * float(r90) if s.max_range_m == "auto" else float(s.max_range_m)
        voxel = self._scale.get("scan_voxel_m") if self._scale else None
        if voxel is None:
            voxel = (float(np.clip(c.scan_voxel_per_range * r50, 0.05, 2.0)) if s.scan_downsample_m == "auto"
                     else float(s.scan_downsample_m))
        if self._map_voxel_m is None:
            self._map_voxel_m = voxel / 5.0
            self._backend = make_lio_backend(self._backend_name, self._map_voxel_m)
            self.map = self._backend.map
        return {"scan_voxel_m": voxel, "map_voxel_m": self._map_voxel_m, "max_range_m": max_range,
                "median_range_m": float(r50)}

    def _preprocess(self, scan: LidarScan) -> tuple[np.ndarray, np.ndarray]:
        """Finite, in-range, decimated body-frame points and their absolute times; all-zero offsets (no
        per-point time, or pre-compensated clouds) de-skew to no change, and `stats["deskew"]` says "none"."""
        self._scale = self._scan_scale(scan)
        decimation = 1 if self._points.point_decimation == "auto" else int(self._points.point_decimation)
        pts, times, n_bad = self._backend.preprocess(scan, decimation, self.cfg.min_range_m,
                                                     self._scale["max_range_m"], self._R_body_lidar,
                                                     self._p_body_lidar)
        self.stats["nan_points_dropped"] += n_bad
        has_times = times.size > 0 and float(np.ptp(times)) > 0.0
        self.stats["deskew"] = ("none" if not (self.cfg.deskew and has_times)
                                else "imu" if self.mode == "lio" else "constant_velocity")
        return pts, times

    def _gate(self, lo: bool) -> Gate:
        """The adaptive gate (3 sigma) and kernel (sigma) where `adaptive_threshold` asks for them."""
        c = self.cfg
        iters = (c.lo_max_iterations, c.lo_convergence_threshold) if lo else (c.max_iterations, c.convergence_threshold)
        if c.adaptive_threshold == "off" or (c.adaptive_threshold == "lo" and not lo):
            return Gate(0.0, 0.0, *iters)
        sigma = self._threshold.sigma_m()
        return Gate(3.0 * sigma, sigma, *iters)

    def _fine_gate(self, gate: Gate) -> Gate | None:
        """A second, tight stage where the adaptive sigma exceeds `lo_refine_sigma_per_voxel` x the
        registration voxel (docs/decisions/slam-lo-adaptive.md); None where it does not."""
        sigma_fine = self._fine_sigma_m()
        if gate.kernel_scale_m <= sigma_fine:
            return None
        return Gate(3.0 * sigma_fine, sigma_fine, gate.max_iterations, gate.convergence_threshold)

    def _fine_sigma_m(self) -> float:
        return self.cfg.lo_refine_sigma_per_voxel * self._scale["scan_voxel_m"]

    def _register_lo(self, pred: _Pose, final_pts: np.ndarray | None, scan_ds: np.ndarray, P0: np.ndarray,
                     gate: Gate, wide: bool = True) -> tuple[_Pose, np.ndarray, UpdateInfo, Gate]:
        """The LO stages from `pred`: adaptive gate (unless not `wide`), tight gate, then the map voxel
        (docs/decisions/slam-lo-adaptive.md)."""
        fine = self._fine_gate(gate)
        post, P, info = pred, P0, UpdateInfo()
        if wide or fine is None:
            post, P, info = self._backend.update_pose(pred, P0, scan_ds, self.cfg, gate)
        if fine is not None and not info.degenerate:
            # A wide gate lets wrong pairs in and biases the optimum: refine with a tight one.
            post, P, info2 = self._backend.update_pose(post, P0, scan_ds, self.cfg, fine)
            info2.iterations += info.iterations
            info, gate = info2, fine
        if final_pts is not None and not info.degenerate:
            # The coarse voxel leaves too few points to pin the rotation down: finish on more of them.
            post, P, info3 = self._backend.update_pose(post, P0, final_pts, self.cfg, gate)
            info3.iterations += info.iterations
            info = info3
        return post, P, info, gate

    def _register_lo_checked(self, starts: list[_Pose], final_pts: np.ndarray | None, scan_ds: np.ndarray,
                             P0: np.ndarray, pts: np.ndarray) -> tuple[_Pose, np.ndarray, UpdateInfo, Gate, dict]:
        """Register from the prior `starts[0]`; where the result moves a point at the median range farther from
        it than the tight gate, or the starts disagree that much, also from the prior at the tight gate only, the
        other starts and a correlative search, keeping the lowest robust cost (docs/decisions/slam-lo-restarts.md)."""
        best = self._register_lo(starts[0], final_pts, scan_ds, P0, self._gate(lo=True))
        gate, lever_m, s0 = best[3], self._scale["median_range_m"], starts[0]
        moved_m, *spread = (prior_error_m(s0.R.T @ x.R, s0.R.T @ (x.p - s0.p), lever_m) for x in [best[0], *starts[1:]])
        extra = {"prior_correction_m": moved_m, "restarted": 0.0, "restart_won": 0.0}  # won: 1 + the try's index
        if self.cfg.lo_restarts == "off" or max(moved_m, *spread) <= gate.max_correspondence_m:
            return (*best, extra)
        best_cost = plane_cost(self._backend.plane_terms, self.map, scan_ds, best[0].R, best[0].p, self.cfg, gate)
        tries = [(s0, False)] + [(x, True) for x in starts[1:]] + [(self._search_start(starts, scan_ds), True)]
        glob = self._global_start(pts) if self.cfg.lo_global_start == "on" else None
        if glob is not None:
            tries.append((glob, True))
        for k, (start, wide) in enumerate(tries):  # on the registration voxel; the winner alone gets the last stage
            cand = self._register_lo(start, None, scan_ds, P0, self._gate(lo=True), wide=wide)
            cost = plane_cost(self._backend.plane_terms, self.map, scan_ds, cand[0].R, cand[0].p, self.cfg, gate)
            if glob is not None and k == len(tries) - 1:  # the global start, last: it must win by the margin
                cost /= 1.0 - self.cfg.lo_global_margin
            if cost < best_cost and not cand[2].degenerate:
                best, best_cost, extra["restart_won"] = cand, cost, float(k + 1)
        if extra["restart_won"]:
            best = self._register_lo(best[0], final_pts, scan_ds, P0, self._gate(lo=True), wide=False)
        self.stats["lo_restarts"] += 1
        self.stats["lo_restarts_won"] += int(extra["restart_won"] > 0)
        self.stats["lo_global_starts_won"] += int(glob is not None and extra["restart_won"] == len(tries))
        extra["restarted"] = 1.0
        return (*best, extra)

    def _search_start(self, starts: list[_Pose], scan_ds: np.ndarray) -> _Pose:
        c = self.cfg
        yaws = np.radians(np.arange(-c.lo_search_yaw_deg, c.lo_search_yaw_deg + 1e-9, c.lo_search_yaw_step_deg))
        return _Pose(*search_pose(self.map, np.array([x.p for x in starts]), starts[0].R, scan_ds,
                                  self._scale["scan_voxel_m"], c.lo_search_radius_m, yaws))

    def _global_start(self, pts: np.ndarray) -> _Pose | None:
        """The scan matched by features onto the last scan (`LastScanMatcher`), placed at the last pose."""
        match = self._last_scan.match(pts, self.cfg.lo_global_voxel_per_scan_voxel * self._scale["scan_voxel_m"])
        self.stats["lo_global_starts"] += int(match is not None)
        return None if match is None else _Pose(self._pose.R @ match.R, self._pose.p + self._pose.R @ match.t)

    def _final_voxel_m(self) -> float | None:
        """The last stage's voxel (docs/decisions/slam-lo-adaptive.md); None where it is off."""
        v = self.cfg.lo_final_voxel_m
        if v == "off":
            return None
        return float(self._map_voxel_m) if v == "auto" else float(v)

    def _after_update(self, R_pred: np.ndarray, p_pred: np.ndarray, R_post: np.ndarray, p_post: np.ndarray,
                      info: UpdateInfo, gate: Gate) -> dict[str, float]:
        """Feed the adaptive threshold with the prior's error; the scan's degeneracy."""
        self._threshold.update(R_pred.T @ R_post, R_pred.T @ (p_post - p_pred), self._scale["max_range_m"])
        eig = degeneracy(info.information, self._scale["median_range_m"])[0] if info.information is not None \
            else np.zeros(6)
        degenerate = bool(eig[0] < self.cfg.degeneracy_min_eigenvalue)
        self.stats["degenerate_scans"] += int(degenerate)
        return {"sigma_m": self._threshold.sigma_m(), "max_correspondence_m": gate.max_correspondence_m,
                "degeneracy_min_eig": float(eig[0]), "degenerate": float(degenerate),
                "scan_voxel_m": self._scale["scan_voxel_m"], "max_range_m": self._scale["max_range_m"]}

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
        scan_ds = voxel_downsample(pts, self._scale["scan_voxel_m"])
        t2 = time.perf_counter()
        gate = self._gate(lo=False)
        x_post, P_post, info = self._backend.update_nav(x_pred, P_pred, scan_ds, self.cfg, gate)
        if info.degenerate:
            self.stats["degenerate_updates"] += 1
        extra = self._after_update(x_pred.R, x_pred.p, x_post.R, x_post.p, info, gate)
        t3 = time.perf_counter()
        self._update_map(pts, x_post.R, x_post.p)
        t4 = time.perf_counter()
        self._x, self._P, self._t_s = x_post, P_post, t_end
        self.last_timing_ms = {"propagate": (t1 - t0) * 1e3, "deskew": (t2 - t1) * 1e3,
                               "update": (t3 - t2) * 1e3, "map": (t4 - t3) * 1e3,
                               "iterations": float(info.iterations), "n_valid": float(info.n_valid),
                               "n_searched": float(info.n_searched), "n_points": float(scan_ds.shape[0]), **extra}
        return self._estimate_lio(t_end)

    def _process_lo(self, pts: np.ndarray, times: np.ndarray, t_end: float, t0: float) -> PoseEstimate:
        if self._pose is None:
            self._pose = _Pose(np.eye(3), np.zeros(3))
            self._t_s = t_end
            t1 = time.perf_counter()
            self._update_map(pts, self._pose.R, self._pose.p)
            self._last_scan.keep(pts)
            self.last_timing_ms = {"propagate": 0.0, "deskew": 0.0, "update": 0.0,
                                   "map": (time.perf_counter() - t1) * 1e3}
            return self._estimate_lo(t_end, np.eye(6) * 1e-6)
        dt = t_end - self._t_s
        w, v = self._twist_per_s[:3], self._twist_per_s[3:]
        t1 = time.perf_counter()
        if self.cfg.deskew:
            self._last_deskew = (t_end, lambda q, tq: ip.deskew_constant_velocity(q, tq, t_end, w, v))
            pts = ip.deskew_constant_velocity(pts, times, t_end, w, v)
        scan_ds = voxel_downsample(pts, self._scale["scan_voxel_m"])
        t2 = time.perf_counter()
        P0 = np.diag(np.concatenate([np.full(3, self.cfg.lo_rot_std_rad**2), np.full(3, self.cfg.lo_trans_std_m**2)]))
        per_scan = _Pose(*lo_prior.extrapolate(self._pose.R, self._pose.p, self._twist_per_s, self._dt_prev_s or dt))
        per_second = _Pose(*lo_prior.extrapolate(self._pose.R, self._pose.p, self._twist_per_s, dt))
        starts = [per_scan, per_second] if self.cfg.lo_motion_prior == "per_scan" else [per_second, per_scan]
        pred = starts[0]
        final_voxel_m = self._final_voxel_m()
        final_pts = voxel_downsample(pts, final_voxel_m) if final_voxel_m is not None else None
        post, P, info, gate, checked = self._register_lo_checked(starts + [self._pose], final_pts, scan_ds, P0, pts)
        if info.degenerate:
            self.stats["degenerate_updates"] += 1
        extra = self._after_update(pred.R, pred.p, post.R, post.p, info, gate)
        t3 = time.perf_counter()
        self._update_map(pts, post.R, post.p)
        t4 = time.perf_counter()
        if dt > 0:
            delta = _pose_boxminus(post, self._pose)  # [log(R_prev^T R), p - p_prev] in world
            self._twist_per_s = np.concatenate([delta[:3], self._pose.R.T @ delta[3:]]) / dt
        self._pose, self._t_s, self._dt_prev_s = post, t_end, (dt if dt > 0 else self._dt_prev_s)
        self._last_scan.keep(pts)
        self.last_timing_ms = {"propagate": (t1 - t0) * 1e3, "deskew": (t2 - t1) * 1e3,
                               "update": (t3 - t2) * 1e3, "map": (t4 - t3) * 1e3,
                               "iterations": float(info.iterations), "n_valid": float(info.n_valid),
                               "n_searched": float(info.n_searched), "n_points": float(scan_ds.shape[0]), **extra, **checked}
        return self._estimate_lo(t_end, P)

    # ---- shared pieces ----------------------------------------------------------------------
    def _update_map(self, points_body: np.ndarray, R: np.ndarray, p: np.ndarray) -> None:
        """Insert the de-skewed scan at map resolution (sparse points make planes straddle edges), skipping
        points whose voxel is occupied, as FAST-LIO2's map_incremental does, since that search is costly."""
        world = voxel_downsample(points_body, self._map_voxel_m) @ R.T + p
        self.map.add_points_to_empty_voxels(world)
        if self.stats["scans"] % 20 == 0:
            self.map.crop_outside(p, self.cfg.map_radius_m)

    def _estimate_lio(self, stamp_s: float) -> PoseEstimate:
        x = self._x
        T_world_base = make_T(x.R, x.p) @ self._T_body_base
        return PoseEstimate(stamp_s, T_world_base, base_covariance(self._P[:6, :6], x.R, self._T_body_base),
                            velocity_world_mps=x.v)

    def _estimate_lo(self, stamp_s: float, P: np.ndarray) -> PoseEstimate:
        T_world_base = make_T(self._pose.R, self._pose.p)
        v_world = self._pose.R @ self._twist_per_s[3:]
        return PoseEstimate(stamp_s, T_world_base, 0.5 * (P + P.T), velocity_world_mps=v_world)

    def map_points(self) -> np.ndarray:
        """The downsampled global map in the world frame (N, 3)."""
        return np.asarray(self.map.points(), dtype=np.float64).reshape(-1, 3)


__all__ = ["AdaptiveThreshold", "Gate", "LioOdometry", "UpdateInfo", "degeneracy", "iterated_update"]
