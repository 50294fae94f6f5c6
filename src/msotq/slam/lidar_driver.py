"""`msotq slam --mode lio|lo`: feeds a Dataset's events to `LioOdometry` (the runner's driver).

IMU samples are buffered between sweeps; each sweep is processed at its end time with the
samples since the previous one. Only valid poses are returned. In "lo" with `lio.loop_closure.enabled`,
loops close over the scans after the run (`trajectory_smoothed.tum`, `pose_graph.g2o`, `loop_edges.csv`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from msotq.geometry.voxel import voxel_downsample
from msotq.slam import pose_graph
from msotq.slam.imu_propagation import ImuBuffer
from msotq.slam.lio import LioOdometry
from msotq.slam.loop_closure import detect_loops
from msotq.types import ImuSample, LidarScan, PoseEstimate


class LidarOdometryDriver:
    """Buffers IMU samples and runs `LioOdometry.process` on each sweep (at its end time)."""

    def __init__(self, odometry) -> None:
        self.odometry = odometry
        self.stats = odometry.stats
        self._imu = ImuBuffer(self.stats)

    @property
    def last_timing_ms(self) -> dict:
        return self.odometry.last_timing_ms

    def feed(self, event: object) -> PoseEstimate | None:
        if isinstance(event, ImuSample):
            self._imu.add(event)
            return None
        if not isinstance(event, LidarScan):
            return None
        est = self.odometry.process(event, self._imu.take())
        return est if est.valid else None

    def map_points(self) -> np.ndarray | None:
        return self.odometry.map_points()


class LoopClosingDriver(LidarOdometryDriver):
    """The LO driver that keeps each registered scan and closes loops over them at the end."""

    def __init__(self, odometry, loop_cfg, T_base_lidar: np.ndarray) -> None:
        super().__init__(odometry)
        self.loop_cfg = loop_cfg
        self._T_base_lidar = np.asarray(T_base_lidar, dtype=np.float64)
        self._scans: list[np.ndarray] = []
        self._stamps: list[float] = []
        self._poses: list[np.ndarray] = []
        self._edges: list | None = None

    def feed(self, event: object) -> PoseEstimate | None:
        est = super().feed(event)
        if est is not None and isinstance(event, LidarScan):
            pts = event.points_m[np.isfinite(event.points_m).all(axis=1)]
            self._scans.append(voxel_downsample(pts, self.loop_cfg.icp_voxel_m))
            self._stamps.append(float(est.stamp_s))
            self._poses.append(np.asarray(est.T_world_base) @ self._T_base_lidar)
        return est

    def close_loops(self, g2o_path: Path | None = None) -> tuple[np.ndarray, np.ndarray, list]:
        """Stamps, base poses after the pose graph, and the verified loops (detected once)."""
        if self._edges is None:
            positions = np.array([T[:3, 3] for T in self._poses])
            self._edges = detect_loops(self._scans, self.loop_cfg, positions) if len(self._scans) > 1 else []
            self.stats["loop_edges"] = len(self._edges)
        if not self._poses:
            return np.zeros(0), np.zeros((0, 4, 4)), self._edges
        lidar = pose_graph.optimise(np.array(self._poses), self._edges, self.loop_cfg, g2o_path)
        return np.array(self._stamps), lidar @ np.linalg.inv(self._T_base_lidar), self._edges

    def smoothed_trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        stamps, poses, _ = self.close_loops()
        return stamps, poses

    def write_outputs(self, out: Path) -> dict[str, Path]:
        """`pose_graph.g2o` (LiDAR frames, solved) and `loop_edges.csv`."""
        _, poses, edges = self.close_loops(out / "pose_graph.g2o")
        files = {"loop_edges.csv": pose_graph.write_loop_edges(out / "loop_edges.csv", edges)}
        if len(poses):
            files["pose_graph.g2o"] = out / "pose_graph.g2o"
        return files


def make_lidar_driver(cfg, dataset, opts, mode: str) -> LidarOdometryDriver:
    """The driver of `mode` ("lio" or "lo"), de-skewing only where both the config and the
    run's options ask for it; "lo" closes loops where `lio.loop_closure.enabled`."""
    lio_cfg = cfg.lio.model_copy(update={"deskew": cfg.lio.deskew and opts.deskew})
    odometry = LioOdometry(lio_cfg, dataset.calibration, mode=mode, backend=opts.backend)
    if mode == "lo" and cfg.lio.loop_closure.enabled:
        return LoopClosingDriver(odometry, cfg.lio.loop_closure, dataset.calibration.T_base_lidar)
    return LidarOdometryDriver(odometry)
