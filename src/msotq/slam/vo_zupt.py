"""Zero-velocity detection for the VIO: the IMU spreads no more than its noise over a short window
and the tracked points barely move in the image."""

from __future__ import annotations

import numpy as np

from msotq.config.vo import ZuptConfig
from msotq.types import ImuBatch


def imu_is_still(gyro_radps: np.ndarray, accel_mps2: np.ndarray, gyro_std_radps: float,
                 accel_std_mps2: float) -> bool:
    """Whether (N, 3) gyro and accelerometer samples spread no more than a resting IMU's noise on each axis."""
    return bool(np.all(gyro_radps.std(0) <= gyro_std_radps) and np.all(accel_mps2.std(0) <= accel_std_mps2))


class ZeroVelocityDetector:
    """The IMU samples of the last `window_s` before a frame, and the verdict of rest on them."""

    def __init__(self, cfg: ZuptConfig) -> None:
        self.cfg = cfg
        self.t_s = np.zeros(0)
        self.gyro_radps = np.zeros((0, 3))
        self.accel_mps2 = np.zeros((0, 3))

    def add(self, imu: ImuBatch, stamp_s: float) -> None:
        """Take the new samples up to the frame at `stamp_s`; forget those older than the window."""
        last = self.t_s[-1] if len(self.t_s) else -np.inf
        m = (imu.stamp_s > last) & (imu.stamp_s <= stamp_s)
        t = np.concatenate([self.t_s, imu.stamp_s[m]])
        keep = t > stamp_s - self.cfg.window_s
        self.t_s = t[keep]
        self.gyro_radps = np.concatenate([self.gyro_radps, imu.gyro_radps[m]])[keep]
        self.accel_mps2 = np.concatenate([self.accel_mps2, imu.accel_mps2[m]])[keep]

    def still(self, xy_now_px: np.ndarray, xy_prev_px: np.ndarray) -> bool:
        """At rest: a still IMU window and a median track motion within `max_flow_px`."""
        z = self.cfg
        if not z.enabled or len(self.t_s) < z.min_samples or len(xy_now_px) == 0:
            return False
        if not imu_is_still(self.gyro_radps, self.accel_mps2, z.gyro_std_radps, z.accel_std_mps2):
            return False
        return float(np.median(np.linalg.norm(xy_now_px - xy_prev_px, axis=1))) <= z.max_flow_px
