"""The target tracker: a constant-velocity Kalman filter in the world frame, with gating.

State x = [p (3), v (3)], process noise from white acceleration. A fix whose squared
Mahalanobis distance to the prediction exceeds the χ² gate is rejected (a false detection
or a wrong depth cluster); `reacquire_after_misses` such fixes in a row restart the track
at the new fix, because then it is the prediction that is wrong (the target moved while
unseen). Status: VISIBLE on an accepted fix, PREDICTED for less than `lost_after_s` since
the last one, LOST after that. The last-seen position and time are kept for the planner's
recovery behaviour.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from msotq.errors import InputError
from msotq.perception.target import TargetMeasurement
from msotq.types import TargetState, TrackStatus

H = np.hstack([np.eye(3), np.zeros((3, 3))])


def cv_transition(dt_s: float) -> np.ndarray:
    F = np.eye(6)
    F[:3, 3:] = np.eye(3) * dt_s
    return F


def cv_process_noise(dt_s: float, accel_noise_mps2: float) -> np.ndarray:
    q = accel_noise_mps2**2
    blk = np.array([[dt_s**3 / 3, dt_s**2 / 2], [dt_s**2 / 2, dt_s]]) * q
    return np.kron(blk, np.eye(3))


def mahalanobis2(innovation: np.ndarray, S: np.ndarray) -> float:
    return float(innovation @ np.linalg.solve(S, innovation))


class TargetTracker:
    def __init__(self, lost_after_s: float = 3.0, gate_chi2: float = 11.34, accel_noise_mps2: float = 1.0,
                 measurement_noise_m: float = 0.15, init_velocity_std_mps: float = 1.0,
                 reacquire_after_misses: int = 3) -> None:
        self.lost_after_s = lost_after_s
        self.gate_chi2 = gate_chi2
        self.accel_noise_mps2 = accel_noise_mps2
        self.measurement_noise_m = measurement_noise_m
        self.init_velocity_std_mps = init_velocity_std_mps
        self.reacquire_after_misses = reacquire_after_misses
        self._x: np.ndarray | None = None
        self._P = np.eye(6)
        self._stamp_s: float | None = None
        self._last_seen_s = float("nan")
        self._last_seen_p = np.full(3, np.nan)
        self._misses = 0
        self._visible_now = False

    @staticmethod
    def from_config(cfg: Any) -> "TargetTracker":
        t = cfg.perception.tracker
        return TargetTracker(t.lost_after_s, t.gate_chi2, t.accel_noise_mps2, t.measurement_noise_m,
                             t.init_velocity_std_mps, t.reacquire_after_misses)

    def update(self, stamp_s: float, measurement: TargetMeasurement | None) -> TargetState:
        if self._stamp_s is not None and stamp_s < self._stamp_s:
            raise InputError(f"TargetTracker.update: stamp {stamp_s} s is before the last one, {self._stamp_s} s")
        if self._x is not None:
            self._predict(stamp_s - self._stamp_s)
        self._stamp_s = stamp_s
        if measurement is not None:
            z = np.asarray(measurement.position_world_m, float)
            R = self._measurement_cov(measurement)
            if self._x is None:
                self._start(z, R, stamp_s)
            else:
                S = H @ self._P @ H.T + R
                y = z - H @ self._x
                if mahalanobis2(y, S) <= self.gate_chi2:
                    K = self._P @ H.T @ np.linalg.inv(S)
                    self._x = self._x + K @ y
                    I_KH = np.eye(6) - K @ H
                    self._P = I_KH @ self._P @ I_KH.T + K @ R @ K.T  # Joseph form keeps P symmetric PD
                    self._seen(stamp_s)
                else:
                    self._misses += 1
                    if self._misses >= self.reacquire_after_misses:
                        self._start(z, R, stamp_s)
        return self._state(stamp_s)

    def _measurement_cov(self, m: TargetMeasurement) -> np.ndarray:
        R = np.asarray(m.covariance, float)
        floor = self.measurement_noise_m**2
        return R + np.eye(3) * max(0.0, floor - float(np.min(np.linalg.eigvalsh(R))))

    def _start(self, z: np.ndarray, R: np.ndarray, stamp_s: float) -> None:
        self._x = np.r_[z, np.zeros(3)]
        self._P = np.zeros((6, 6))
        self._P[:3, :3] = R
        self._P[3:, 3:] = np.eye(3) * self.init_velocity_std_mps**2
        self._seen(stamp_s)

    def _seen(self, stamp_s: float) -> None:
        self._last_seen_s = stamp_s
        self._last_seen_p = self._x[:3].copy()
        self._misses = 0
        self._visible_now = True

    def _predict(self, dt_s: float) -> None:
        self._visible_now = False
        if dt_s <= 0:
            return
        F = cv_transition(dt_s)
        self._x = F @ self._x
        self._P = F @ self._P @ F.T + cv_process_noise(dt_s, self.accel_noise_mps2)

    def _state(self, stamp_s: float) -> TargetState:
        if self._x is None:
            return TargetState(stamp_s, TrackStatus.LOST, np.full(3, np.nan), np.zeros(3), np.diag(np.full(6, np.inf)),
                               float("nan"), np.full(3, np.nan))
        if self._visible_now:
            status = TrackStatus.VISIBLE
        elif stamp_s - self._last_seen_s < self.lost_after_s:
            status = TrackStatus.PREDICTED
        else:
            status = TrackStatus.LOST
        return TargetState(stamp_s, status, self._x[:3], self._x[3:], self._P, self._last_seen_s,
                           self._last_seen_p)
