"""Multi-sensor fusion: a GTSAM keyframe factor graph over LIO, VO and IMU (paper eq. 10).

States per keyframe: Pose3 (T_world_base), velocity, IMU bias. Factors: a prior at the
start, CombinedImuFactor between consecutive keyframes, and between factors from each
odometry that was valid at both ends, each with its own covariance and a Huber kernel. A
step that disagrees with the IMU-predicted step beyond a chi threshold is gated out, so
that a failing odometry is outweighed rather than averaged in. An IncrementalFixedLagSmoother (iSAM2 inside) keeps
the cost per keyframe bounded. Between keyframes, `predict` propagates the last fused state
with the IMU: the high-rate pose the closed loop uses.

Only relative motion of each odometry enters the graph, so each may use its own world frame.
The fused world frame is gravity-aligned from the first IMU samples, yaw zero at the start.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from msotq.calibration import Calibration
from msotq.config.fusion import FusionConfig
from msotq.geometry import exp_so3, inv_se3, log_so3
from msotq.types import ImuBatch, PoseEstimate

SOURCES = ("lio", "vo")


@dataclass(frozen=True)
class OdometryHealth:
    """One odometry's health at one keyframe."""

    stamp_s: float
    source: str
    ok: bool
    chi: float  # whitened disagreement with the IMU-predicted step (nan when not checked)
    reason: str


@dataclass
class _SourceMemory:
    key_index: int = -1
    T_odom_base: np.ndarray | None = None


@dataclass
class FusionStats:
    keyframes: int = 0
    update_ms: list[float] = field(default_factory=list)
    health: list[OdometryHealth] = field(default_factory=list)


def gravity_aligned_rotation(accel_mean_mps2: np.ndarray) -> np.ndarray:
    """R_world_imu with yaw 0 such that the measured specific force points up in world."""
    up_imu = accel_mean_mps2 / np.linalg.norm(accel_mean_mps2)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(up_imu, z)
    s, c = np.linalg.norm(axis), float(up_imu @ z)
    if s < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    R = exp_so3(axis / s * np.arctan2(s, c))
    yaw = np.arctan2(R[1, 0], R[0, 0])
    return exp_so3(np.array([0.0, 0.0, -yaw])) @ R


def _pose3(T: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3(T[:3, :3]), gtsam.Point3(*T[:3, 3]))


def _between_sigmas(est: PoseEstimate, rot_floor: float, trans_floor: float) -> np.ndarray:
    own = np.sqrt(np.clip(np.diag(est.covariance), 0.0, None))
    return np.maximum(own, np.array([rot_floor] * 3 + [trans_floor] * 3))


class FusionGraph:
    """Keyframe graph; `process` adds one keyframe and returns the fused pose at it."""

    def __init__(self, cfg: FusionConfig, calibration: Calibration) -> None:
        self.cfg = cfg
        self.calibration = calibration
        params = gtsam.PreintegrationCombinedParams.MakeSharedU(cfg.gravity_mps2)
        params.setGyroscopeCovariance(np.eye(3) * cfg.gyro_noise_density**2)
        params.setAccelerometerCovariance(np.eye(3) * cfg.accel_noise_density**2)
        params.setBiasOmegaCovariance(np.eye(3) * cfg.gyro_bias_random_walk**2)
        params.setBiasAccCovariance(np.eye(3) * cfg.accel_bias_random_walk**2)
        params.setIntegrationCovariance(np.eye(3) * 1e-8)
        # The graph's states are base poses; the IMU sits at T_base_imu.
        params.setBodyPSensor(_pose3(np.asarray(calibration.T_base_imu)))
        self._params = params
        isam = gtsam.ISAM2Params()
        isam.setRelinearizeThreshold(0.01)
        self._smoother = gtsam.IncrementalFixedLagSmoother(cfg.smoother_lag_s, isam)
        self._k = -1
        self._state: gtsam.NavState | None = None
        self._bias = gtsam.imuBias.ConstantBias()
        self._stamp_s = 0.0
        self._pim: gtsam.PreintegratedCombinedMeasurements | None = None
        self._last_imu_stamp_s: float | None = None
        self._memory = {s: _SourceMemory() for s in SOURCES}
        self.stats = FusionStats()

    @staticmethod
    def from_config(cfg: FusionConfig, calibration: Calibration) -> "FusionGraph":
        return FusionGraph(cfg, calibration)

    @property
    def initialised(self) -> bool:
        return self._k >= 0

    @property
    def keyframe_stamp_s(self) -> float:
        """Stamp of the newest keyframe (the start of what `predict` integrates)."""
        return self._stamp_s

    # -- IMU -------------------------------------------------------------------------------
    def _integrate(self, pim: gtsam.PreintegratedCombinedMeasurements, imu: ImuBatch,
                   last_stamp_s: float, until_s: float) -> float:
        t_prev = last_stamp_s
        for t, w, a in zip(imu.stamp_s, imu.gyro_radps, imu.accel_mps2):
            if t <= t_prev or t > until_s:
                continue
            pim.integrateMeasurement(a, w, float(t - t_prev))
            t_prev = float(t)
        if until_s > t_prev and len(imu):
            # Hold the last sample up to the keyframe time so the interval is covered exactly.
            pim.integrateMeasurement(imu.accel_mps2[-1], imu.gyro_radps[-1], until_s - t_prev)
            t_prev = until_s
        return t_prev

    # -- keyframes -------------------------------------------------------------------------
    def process(self, stamp_s: float, imu: ImuBatch, lio: PoseEstimate | None = None,
                vo: PoseEstimate | None = None) -> PoseEstimate:
        """Add a keyframe at `stamp_s` with the IMU samples since the last one and whichever
        odometry poses (each in its own world frame) are available at `stamp_s`."""
        t0 = time.perf_counter()
        odoms = {"lio": lio, "vo": vo}
        if not self.initialised:
            out = self._initialise(stamp_s, imu, odoms)
        else:
            out = self._add_keyframe(stamp_s, imu, odoms)
        self.stats.keyframes += 1
        self.stats.update_ms.append((time.perf_counter() - t0) * 1e3)
        return out

    def _initialise(self, stamp_s: float, imu: ImuBatch, odoms: dict[str, PoseEstimate | None]) -> PoseEstimate:
        if len(imu):
            R_world_imu = gravity_aligned_rotation(imu.accel_mps2.mean(axis=0))
        else:
            R_world_imu = np.eye(3)
        T_base_imu = np.asarray(self.calibration.T_base_imu)
        R_world_base = R_world_imu @ T_base_imu[:3, :3].T
        pose0 = gtsam.Pose3(gtsam.Rot3(R_world_base), gtsam.Point3(0.0, 0.0, 0.0))
        c = self.cfg
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        graph.add(gtsam.PriorFactorPose3(X(0), pose0, gtsam.noiseModel.Diagonal.Sigmas(
            np.array([c.prior_sigma_rot_rad] * 3 + [c.prior_sigma_trans_m] * 3))))
        graph.add(gtsam.PriorFactorVector(V(0), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, c.prior_sigma_vel_mps)))
        graph.add(gtsam.PriorFactorConstantBias(B(0), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(
            np.array([c.prior_sigma_accel_bias] * 3 + [c.prior_sigma_gyro_bias] * 3))))
        values.insert(X(0), pose0)
        values.insert(V(0), np.zeros(3))
        values.insert(B(0), gtsam.imuBias.ConstantBias())
        self._k = 0
        self._update(graph, values, stamp_s)
        for name, est in odoms.items():
            if est is not None and est.valid:
                self._memory[name] = _SourceMemory(0, np.asarray(est.T_world_base))
        self._stamp_s = stamp_s
        self._last_imu_stamp_s = float(imu.stamp_s[-1]) if len(imu) else stamp_s
        self._pim = gtsam.PreintegratedCombinedMeasurements(self._params, self._bias)
        return self._estimate(stamp_s)

    def _add_keyframe(self, stamp_s: float, imu: ImuBatch, odoms: dict[str, PoseEstimate | None]) -> PoseEstimate:
        assert self._pim is not None and self._state is not None
        if stamp_s <= self._stamp_s:
            raise ValueError(f"FusionGraph.process: keyframe stamp {stamp_s} is not after {self._stamp_s}")
        k0, k1 = self._k, self._k + 1
        self._last_imu_stamp_s = self._integrate(self._pim, imu, self._last_imu_stamp_s or self._stamp_s, stamp_s)
        pim = self._pim
        predicted = pim.predict(self._state, self._bias)
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        graph.add(gtsam.CombinedImuFactor(X(k0), V(k0), X(k1), V(k1), B(k0), B(k1), pim))
        T_pred_step = self._state.pose().between(predicted.pose()).matrix()
        candidates = []  # (chi, name, step, sigmas)
        for name, est in odoms.items():
            mem = self._memory[name]
            if est is None or not est.valid:
                if est is not None:
                    self.stats.health.append(OdometryHealth(stamp_s, name, False, float("nan"), "invalid"))
                self._memory[name] = _SourceMemory()
                continue
            T_odom = np.asarray(est.T_world_base)
            if mem.T_odom_base is not None and mem.key_index == k0:
                floor = ((self.cfg.lio_sigma_rot_rad, self.cfg.lio_sigma_trans_m) if name == "lio"
                         else (self.cfg.vo_sigma_rot_rad, self.cfg.vo_sigma_trans_m))
                sigmas = _between_sigmas(est, *floor)
                T_step = inv_se3(mem.T_odom_base) @ T_odom
                candidates.append((_step_disagreement(T_step, T_pred_step, sigmas, pim), name, T_step, sigmas))
            self._memory[name] = _SourceMemory(k1, T_odom)
        # Gate steps that disagree with the IMU; if every odometry disagrees, the IMU itself
        # may be off (bias), so keep the most consistent one rather than fly on the IMU alone.
        accepted = [c for c in candidates if c[0] <= self.cfg.health_chi_threshold]
        if not accepted and candidates:
            accepted = [min(candidates, key=lambda c: c[0])]
        for chi, name, T_step, sigmas in candidates:
            used = any(c[1] == name for c in accepted)
            ok = chi <= self.cfg.health_chi_threshold
            reason = "ok" if ok else ("disagrees with IMU (kept: least inconsistent)" if used else "disagrees with IMU (gated)")
            self.stats.health.append(OdometryHealth(stamp_s, name, ok, chi, reason))
            if used:
                noise = gtsam.noiseModel.Robust.Create(
                    gtsam.noiseModel.mEstimator.Huber.Create(self.cfg.huber_k),
                    gtsam.noiseModel.Diagonal.Sigmas(sigmas))
                graph.add(gtsam.BetweenFactorPose3(X(k0), X(k1), _pose3(T_step), noise))
        values.insert(X(k1), predicted.pose())
        values.insert(V(k1), predicted.velocity())
        values.insert(B(k1), self._bias)
        self._k = k1
        self._update(graph, values, stamp_s)
        self._stamp_s = stamp_s
        self._pim = gtsam.PreintegratedCombinedMeasurements(self._params, self._bias)
        return self._estimate(stamp_s)

    def _update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, stamp_s: float) -> None:
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        for key in (X(self._k), V(self._k), B(self._k)):
            stamps.insert((key, stamp_s))
        self._smoother.update(graph, values, stamps)
        est = self._smoother.calculateEstimate()
        self._state = gtsam.NavState(est.atPose3(X(self._k)), est.atVector(V(self._k)))
        self._bias = est.atConstantBias(B(self._k))

    def _estimate(self, stamp_s: float) -> PoseEstimate:
        assert self._state is not None
        try:
            cov = self._smoother.marginalCovariance(X(self._k))
        except RuntimeError:
            cov = np.eye(6) * 1e-4
        return PoseEstimate(stamp_s, self._state.pose().matrix(), cov, np.asarray(self._state.velocity()))

    def predict(self, stamp_s: float, imu: ImuBatch) -> PoseEstimate:
        """High-rate pose: the last fused state propagated with the IMU up to `stamp_s`."""
        if self._state is None:
            raise ValueError("FusionGraph.predict: no keyframe yet")
        pim = gtsam.PreintegratedCombinedMeasurements(self._params, self._bias)
        self._integrate(pim, imu, self._stamp_s, stamp_s)
        nav = pim.predict(self._state, self._bias) if pim.deltaTij() > 0 else self._state
        return PoseEstimate(stamp_s, nav.pose().matrix(), np.eye(6) * 1e-4, np.asarray(nav.velocity()))

    @property
    def bias(self) -> gtsam.imuBias.ConstantBias:
        return self._bias


def _step_disagreement(T_step: np.ndarray, T_pred: np.ndarray, sigmas: np.ndarray,
                       pim: gtsam.PreintegratedCombinedMeasurements) -> float:
    """Whitened size of the odometry step's error against the IMU-predicted step."""
    E = inv_se3(T_pred) @ T_step
    err = np.concatenate([log_so3(E[:3, :3]), E[:3, 3]])
    # The IMU prediction's own uncertainty (pose block of the preintegration covariance).
    pose_cov = np.asarray(pim.preintMeasCov())[:6, :6]
    total = np.diag(sigmas**2) + pose_cov
    return float(np.sqrt(err @ np.linalg.solve(total, err)))
