"""`msotq slam --mode lio|lo`: feeds a Dataset's events to `LioOdometry` (the runner's driver).

IMU samples are buffered between sweeps; each sweep is processed at its end time with the
samples since the previous one. Only valid poses are returned.
"""

from __future__ import annotations

import numpy as np

from msotq.slam.imu_propagation import ImuBuffer
from msotq.slam.lio import LioOdometry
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


def make_lidar_driver(cfg, dataset, opts, mode: str) -> LidarOdometryDriver:
    """The driver of `mode` ("lio" or "lo"), de-skewing only where both the config and the
    run's options ask for it."""
    lio_cfg = cfg.lio.model_copy(update={"deskew": cfg.lio.deskew and opts.deskew})
    return LidarOdometryDriver(LioOdometry(lio_cfg, dataset.calibration, mode=mode, backend=opts.backend))
