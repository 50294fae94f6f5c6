"""`msotq slam --mode vo|vio|rgbd`: feeds a Dataset's events to `StereoVO` / `RgbdVO` (the runner's driver).

IMU samples are buffered between stereo pairs; each pair is processed with the samples since
the previous one (plus the last one before it, so that the gyro covers the whole interval).
Every pose is returned, coasted ones too (they keep the trajectory whole across a blank
stretch); `stats` counts the frames lost and the restarts.
"""

from __future__ import annotations

import time

import numpy as np

from msotq.slam.imu_propagation import ImuBuffer
from msotq.slam.vo import StereoVO
from msotq.slam.vo_rgbd import RgbdVO
from msotq.types import ImuSample, PoseEstimate, RgbdFrame, StereoPair


class StereoOdometryDriver:
    def __init__(self, odometry) -> None:
        self.odometry = odometry
        self.stats: dict = {"frames": 0, "frames_lost": 0, "reinitialisations": 0, "keyframes": 0,
                            "imu_backwards_skipped": 0, "lost_stamps_s": [], "stationary_frames": 0,
                            "stationary_intervals_s": []}
        self._imu = ImuBuffer(self.stats)
        self._still_since: float | None = None
        self._frame_type = RgbdFrame if isinstance(odometry, RgbdVO) else StereoPair
        self.last_timing_ms: dict = {}

    def feed(self, event: object) -> PoseEstimate | None:
        if isinstance(event, ImuSample):
            self._imu.add(event)
            return None
        if not isinstance(event, self._frame_type):  # a recording may hold both kinds of frame
            return None
        batch = self._imu.take()
        t0 = time.perf_counter()
        est = self.odometry.process(event, batch)
        self.last_timing_ms = {"total": (time.perf_counter() - t0) * 1e3}
        st = self.odometry.status
        self.stats["frames"] += 1
        if st is not None:
            if st.tracking_lost:
                self.stats["frames_lost"] += 1
                self.stats["lost_stamps_s"].append(float(st.stamp_s))
            self.stats["reinitialisations"] += int(st.state.value == "reinitialised")
            self.stats["keyframes"] += int(bool(st.keyframe))
            if getattr(st, "stationary", False):
                self._count_stationary(float(st.stamp_s))
            else:
                self._still_since = None
        return est

    def _count_stationary(self, stamp_s: float) -> None:
        """Count a frame held at rest; consecutive ones make one [start, end] interval."""
        self.stats["stationary_frames"] += 1
        spans = self.stats["stationary_intervals_s"]
        if self._still_since is None:
            spans.append([stamp_s, stamp_s])
            self._still_since = stamp_s
        else:
            spans[-1][1] = stamp_s

    def map_points(self) -> np.ndarray | None:
        return None


def make_vo_driver(cfg, dataset, opts) -> StereoOdometryDriver:
    return StereoOdometryDriver(StereoVO.from_config(cfg.vo, dataset.calibration, use_imu=False))


def make_vio_driver(cfg, dataset, opts) -> StereoOdometryDriver:
    return StereoOdometryDriver(StereoVO.from_config(cfg.vo, dataset.calibration, use_imu=True))


def make_rgbd_driver(cfg, dataset, opts) -> StereoOdometryDriver:
    return StereoOdometryDriver(RgbdVO.from_config(cfg.vo, dataset.calibration))
