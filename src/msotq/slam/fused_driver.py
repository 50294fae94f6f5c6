"""`msotq slam --mode fused`: LIO + VIO + IMU through the GTSAM fusion graph.

One keyframe per LiDAR sweep end (camera frames during a LiDAR dropout); each waits up to
`_VO_WAIT_S` for the VO, whose pose is SE(3)-interpolated to it (coasted VO poses do not count).
`feed` returns the filtered pose per keyframe, `smoothed_trajectory` the smoother's, `finish` the
rest; the global map places each downsampled sweep with its smoothed keyframe pose.
"""

from __future__ import annotations

import time
from collections import deque
from pathlib import Path

import numpy as np

from msotq.geometry import (
    exp_so3,
    inv_se3,
    log_so3,
    make_T,
    transform_points,
    voxel_downsample,
)
from msotq.slam.fusion import FusionGraph
from msotq.slam.health_plot import plot_health
from msotq.slam.lidar_driver import make_lidar_driver
from msotq.slam.vo_driver import make_vio_driver
from msotq.types import ImuBatch, ImuSample, LidarScan, PoseEstimate, StereoPair

_VO_WAIT_S = 0.25  # how long past a keyframe to wait for the VO before going without it
_LIDAR_MISSING_S = 0.25  # no sweep for this long: keyframes at the camera frames instead
_MAP_SCAN_VOXEL_M = 0.2
_MAP_VOXEL_M = 0.1


def interpolate_pose(t: float, t0: float, T0: np.ndarray, t1: float, T1: np.ndarray) -> np.ndarray:
    """SE(3) interpolation (rotation on the geodesic, translation linear) at t in [t0, t1]."""
    if t1 <= t0:
        return T0.copy()
    a = (t - t0) / (t1 - t0)
    R = T0[:3, :3] @ exp_so3(a * log_so3(T0[:3, :3].T @ T1[:3, :3]))
    return make_T(R, (1 - a) * T0[:3, 3] + a * T1[:3, 3])


class FusedDriver:
    def __init__(self, lio_driver, vo_driver, graph: FusionGraph, T_base_lidar: np.ndarray, has_stereo: bool) -> None:
        self.lio = lio_driver
        self.vo = vo_driver
        self.graph = graph
        self.T_base_lidar = np.asarray(T_base_lidar)
        self.has_stereo = has_stereo
        self._imu: list[ImuSample] = []
        self._last_kf_s = -np.inf
        self._last_lidar_s = -np.inf
        self._health_seen = 0
        self._pending: deque[tuple[float, PoseEstimate | None, np.ndarray]] = deque()
        self._vo_hist: deque[tuple[float, np.ndarray | None, np.ndarray | None]] = deque(maxlen=64)
        self._keyframe_scans: list[tuple[float, np.ndarray, np.ndarray]] = []  # (stamp, T_world_base, points_lidar)
        self._newest_event_s = -np.inf
        self.last_sweep: LidarScan | None = None  # the last sweep fed, de-skewed to its end by the LIO
        self.stats: dict = {"keyframes": 0, "keyframes_without_lio": 0, "keyframes_without_vo": 0}
        self.last_timing_ms: dict = {}
        # CPU seconds (process time) per part, so that a user can see which odometry costs
        # what; the rest of `feed` (buffers, interpolation) is the difference to its total.
        self.cpu_s: dict[str, float] = {"lio": 0.0, "vo": 0.0, "fusion": 0.0, "map": 0.0}
        self.cpu_clock = time.process_time  # the closed loop's excludes its detector thread

    @property
    def health(self):
        return self.graph.stats.health

    def feed(self, event: object) -> PoseEstimate | None:
        stamp = getattr(event, "stamp_s", None)
        cpu = self.cpu_s
        if isinstance(event, ImuSample):
            if not self._imu or event.stamp_s >= self._imu[-1].stamp_s:
                self._imu.append(event)
            c0 = self.cpu_clock()
            self.lio.feed(event)
            c1 = self.cpu_clock()
            cpu["lio"] += c1 - c0
            if self.vo is not None:
                self.vo.feed(event)
                cpu["vo"] += self.cpu_clock() - c1
            self._newest_event_s = max(self._newest_event_s, event.stamp_s)
        elif isinstance(event, StereoPair) and self.vo is not None:
            c0 = self.cpu_clock()
            est = self.vo.feed(event)
            cpu["vo"] += self.cpu_clock() - c0
            status = getattr(self.vo.odometry, "status", None)
            good = est is not None and est.valid and not (status is not None and status.tracking_lost)
            self._vo_hist.append((event.stamp_s, np.array(est.T_world_base) if good else None,
                                  np.array(est.covariance) if good else None))
            self._newest_event_s = max(self._newest_event_s, event.stamp_s)
            # No LiDAR sweep for a while (dropout): the camera frames become the keyframes, so
            # that the fused state keeps coming at the camera rate and the VO keeps it up.
            last = max(self._last_lidar_s, self._pending[-1][0] if self._pending else -np.inf)
            if good and np.isfinite(last) and event.stamp_s - self._last_lidar_s > _LIDAR_MISSING_S \
                    and event.stamp_s > last:
                self._pending.append((float(event.stamp_s), None, np.zeros((0, 3))))
        elif isinstance(event, LidarScan):
            c0 = self.cpu_clock()
            est = self.lio.feed(event)
            # The map (and `Mission`'s other stages) take the sweep as the LIO de-skewed it:
            # the raw one is smeared by the motion within it (a trot's pitch, a turn).
            deskew = getattr(getattr(self.lio, "odometry", None), "deskew", None)
            self.last_sweep = deskew(event) if deskew is not None else event
            c1 = self.cpu_clock()
            cpu["lio"] += c1 - c0
            t_kf = float(event.end_stamp_s)
            self._last_lidar_s = max(self._last_lidar_s, t_kf)
            pts = voxel_downsample(self.last_sweep.points_m, _MAP_SCAN_VOXEL_M) if len(event) else np.zeros((0, 3))
            cpu["map"] += self.cpu_clock() - c1
            self._pending.append((t_kf, est, pts))
            self._newest_event_s = max(self._newest_event_s, t_kf)
        elif stamp is not None:
            self._newest_event_s = max(self._newest_event_s, float(stamp))
        return self._flush_one()

    def _vo_at(self, t: float, final: bool = False) -> tuple[bool, PoseEstimate | None]:
        """(decided, VO pose at t): decided is False while the VO may still deliver a pose at t."""
        if not self.has_stereo:
            return True, None
        before = [h for h in self._vo_hist if h[0] <= t]
        after = [h for h in self._vo_hist if h[0] >= t]
        if after:
            if not before:
                return True, None
            (s0, T0, _), (s1, T1, cov1) = before[-1], after[0]
            if T0 is None or T1 is None or s1 - s0 > 2 * _VO_WAIT_S:
                return True, None
            return True, PoseEstimate(t, interpolate_pose(t, s0, T0, s1, T1), cov1)
        return (final or self._newest_event_s - t > _VO_WAIT_S), None

    def finish(self) -> list[PoseEstimate]:
        """The keyframes still waiting for the VO at the end of the data, fused without waiting."""
        out = []
        while self._pending:
            est = self._flush_one(final=True)
            if est is not None:
                out.append(est)
        return out

    def _flush_one(self, final: bool = False) -> PoseEstimate | None:
        if not self._pending:
            return None
        t_kf, lio_est, pts = self._pending[0]
        decided, vo_est = self._vo_at(t_kf, final)
        # Wait for the first IMU sample after the keyframe too (unless the IMU has a gap).
        imu_after = bool(self._imu) and self._imu[-1].stamp_s > t_kf
        if not decided or not (imu_after or final or self._newest_event_s - t_kf > _VO_WAIT_S):
            return None
        self._pending.popleft()
        if t_kf <= self._last_kf_s:
            return None
        # The first sample after the keyframe too: its period covers the interval's end.
        n_in = sum(1 for s in self._imu if s.stamp_s <= t_kf)
        batch = ImuBatch.from_samples(self._imu[: n_in + 1])
        self._imu = [s for s in self._imu if s.stamp_s > t_kf] or self._imu[-1:]
        lio_ok = lio_est is not None and lio_est.valid
        self.stats["keyframes"] += 1
        self.stats["keyframes_without_lio"] += int(not lio_ok)
        self.stats["keyframes_without_vo"] += int(vo_est is None)
        c0 = self.cpu_clock()
        fused = self.graph.process(t_kf, batch, lio_est if lio_ok else None, vo_est)
        self.cpu_s["fusion"] += self.cpu_clock() - c0
        for h in self.graph.stats.health[self._health_seen:]:
            if not h.ok:
                key = f"{h.source}_unhealthy_keyframes"
                self.stats[key] = self.stats.get(key, 0) + 1
        self._health_seen = len(self.graph.stats.health)
        self.stats["lio_reanchors"] = self.graph.stats.lio_reanchors
        self._last_kf_s = t_kf
        self.last_timing_ms = {"fusion": self.graph.stats.update_ms[-1], "fusion_cpu": self.graph.stats.update_cpu_ms[-1], **{f"lio_{k}": v for k, v in self.lio.last_timing_ms.items()}}
        self._keyframe_scans.append((t_kf, np.array(fused.T_world_base), pts))
        return fused

    def write_outputs(self, out_dir) -> dict:
        """`health.csv`: each odometry's health per keyframe (stamp, source, ok, chi, reason);
        `health.png`: the same over time (msotq.slam.health_plot)."""
        path = Path(out_dir) / "health.csv"
        lines = ["stamp_s,source,ok,chi,reason"]
        lines += [f"{h.stamp_s:.6f},{h.source},{int(h.ok)},{h.chi:.3f},{h.reason}" for h in self.health]
        path.write_text("\n".join(lines) + "\n")
        stamps = np.array([t for t, _, _ in self._keyframe_scans])
        png = plot_health(self.health, stamps, self.graph.cfg.health_chi_threshold, Path(out_dir) / "health.png")
        return {"health.csv": path, "health.png": png}

    def smoothed_trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """(stamps, poses) of the keyframes as the fixed-lag smoother left them."""
        return self.graph.smoothed_trajectory()

    def map_points(self) -> np.ndarray | None:
        if not self._keyframe_scans:
            return np.zeros((0, 3))
        stamps, poses = self.smoothed_trajectory()
        smoothed = dict(zip(stamps.tolist(), poses))
        clouds = [transform_points(smoothed.get(t, T) @ self.T_base_lidar, p) for t, T, p in self._keyframe_scans
                  if len(p)]
        return voxel_downsample(np.concatenate(clouds), _MAP_VOXEL_M) if clouds else np.zeros((0, 3))


def make_fused_driver(cfg, dataset, opts) -> FusedDriver:
    lio = make_lidar_driver(cfg, dataset, opts, mode="lio")
    has_stereo = "stereo" in dataset.sensors
    vo = make_vio_driver(cfg, dataset, opts) if has_stereo else None
    graph = FusionGraph.from_config(cfg.fusion, dataset.calibration)
    return FusedDriver(lio, vo, graph, dataset.calibration.T_base_lidar, has_stereo)


__all__ = ["FusedDriver", "interpolate_pose", "inv_se3", "make_fused_driver"]
