"""Multi-sensor fusion: a GTSAM keyframe factor graph over LIO, VO and IMU (paper eq. 10).

Keyframe states Pose3 (T_world_base), velocity and bias in an IncrementalFixedLagSmoother. The LIO,
bounded by its map, enters absolutely through W = T_fused_lioworld (held after
`lio_world_freeze_after_s`); the VO, which drifts, as between factors; the IMU as CombinedImuFactor.
Each odometry is gated against the IMU prediction. The world is gravity-aligned, yaw 0 at start.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, W, X

from msotq.calibration import Calibration
from msotq.config.fusion import FusionConfig
from msotq.geometry import exp_so3, inv_se3
from msotq.types import ImuBatch, PoseEstimate

SOURCES = ("lio", "vo")
_FROZEN_SIGMA = 1e-6  # a frozen W's prior: it no longer moves


@dataclass(frozen=True)
class OdometryHealth:
    """One odometry's health at one keyframe."""

    stamp_s: float
    source: str
    ok: bool
    chi: float  # whitened disagreement with the IMU prediction (nan when not checked)
    reason: str


@dataclass
class _SourceMemory:
    key_index: int = -1
    T_odom_base: np.ndarray | None = None


@dataclass
class FusionStats:
    keyframes: int = 0
    update_ms: list[float] = field(default_factory=list)  # wall time per keyframe
    update_cpu_ms: list[float] = field(default_factory=list)  # this process's CPU time per keyframe
    health: list[OdometryHealth] = field(default_factory=list)
    lio_reanchors: int = 0


@dataclass(frozen=True)
class _Candidate:
    chi: float
    source: str
    factor: gtsam.NonlinearFactor
    absolute_sigmas: np.ndarray | None = None  # set for the LIO's pose factor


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


def _sigmas(est: PoseEstimate, rot_floor: float, trans_floor: float) -> np.ndarray:
    """The odometry's own sigmas where they exceed the floors (its covariance is often optimistic)."""
    own = np.sqrt(np.clip(np.diag(est.covariance), 0.0, None))
    return np.maximum(own, np.array([rot_floor] * 3 + [trans_floor] * 3))


def whitened_error(T_meas: np.ndarray, T_pred: np.ndarray, cov: np.ndarray) -> float:
    """sqrt(e' C^-1 e) for e = Log(T_pred^-1 T_meas) as [rot, trans]."""
    E = inv_se3(T_pred) @ T_meas
    # gtsam's Logmap: msotq.geometry.log_so3 (scipy) costs ~0.4 ms a call, twice per keyframe.
    err = np.concatenate([gtsam.Rot3.Logmap(gtsam.Rot3(E[:3, :3])), E[:3, 3]])
    return float(np.sqrt(err @ np.linalg.solve(cov, err)))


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
        isam.relinearizeSkip = 10
        self._smoother = gtsam.IncrementalFixedLagSmoother(cfg.smoother_lag_s, isam)
        self._k = -1
        self._state: gtsam.NavState | None = None
        self._bias = gtsam.imuBias.ConstantBias()
        self._cov = np.eye(6) * 1e-6  # marginal covariance of the newest pose
        self._stamp_s = self._t0_s = 0.0
        self._pim: gtsam.PreintegratedCombinedMeasurements | None = None
        self._last_imu_stamp_s: float | None = None
        self._memory = {s: _SourceMemory() for s in SOURCES}
        # The LIO's world frame in the fused one: key index, its estimate, keyframes it disagreed.
        self._w_index = -1
        self._T_fused_lio: np.ndarray | None = None
        self._lio_disagree_run = 0
        self._w_since_s: float | None = None  # when the current W was anchored
        self._w_frozen = False
        self._lio_sigmas_now: np.ndarray | None = None  # sigmas of the LIO pose factor at this keyframe
        self._estimate_values: gtsam.Values | None = None
        self._window: deque[tuple[int, float]] = deque()  # keyframes in the smoother's window
        self._smoothed: list[tuple[float, np.ndarray]] = []  # keyframes that left the window
        self.stats = FusionStats()

    @staticmethod
    def from_config(cfg: FusionConfig, calibration: Calibration) -> FusionGraph:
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
        """Integrate (last_stamp_s, until_s], each sample being the mean over its (t - dt, t]; pass the first
        sample after `until_s` in `imu` so it covers the interval's end, else the last sample is held."""
        t_prev = last_stamp_s
        for t, w, a in zip(imu.stamp_s, imu.gyro_radps, imu.accel_mps2):
            if t <= t_prev:
                continue
            if t > until_s:
                if until_s > t_prev:
                    pim.integrateMeasurement(a, w, until_s - t_prev)
                    t_prev = until_s
                break
            pim.integrateMeasurement(a, w, float(t - t_prev))
            t_prev = float(t)
        if until_s > t_prev and len(imu):
            pim.integrateMeasurement(imu.accel_mps2[-1], imu.gyro_radps[-1], until_s - t_prev)
            t_prev = until_s
        return t_prev

    # -- keyframes -------------------------------------------------------------------------
    def process(self, stamp_s: float, imu: ImuBatch, lio: PoseEstimate | None = None,
                vo: PoseEstimate | None = None) -> PoseEstimate:
        """Add a keyframe at `stamp_s` with the IMU samples since the last one and whichever
        odometry poses (each in its own world frame) are available at `stamp_s`."""
        t0, c0 = time.perf_counter(), time.process_time()
        odoms = {"lio": lio, "vo": vo}
        if not self.initialised:
            out = self._initialise(stamp_s, imu, odoms)
        else:
            out = self._add_keyframe(stamp_s, imu, odoms)
        self.stats.keyframes += 1
        self.stats.update_ms.append((time.perf_counter() - t0) * 1e3)
        self.stats.update_cpu_ms.append((time.process_time() - c0) * 1e3)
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
        # Roll and pitch come from the mean specific force (off by the accel's spread / sqrt(n) / g
        # while the robot moves); yaw and position only fix the gauge.
        tilt = c.prior_sigma_rot_rad
        if len(imu) > 1:
            spread = float(np.linalg.norm(imu.accel_mps2.std(axis=0)))
            tilt = max(tilt, spread / np.sqrt(len(imu)) / c.gravity_mps2)
        graph.add(gtsam.PriorFactorPose3(X(0), pose0, gtsam.noiseModel.Diagonal.Sigmas(
            np.array([tilt, tilt, c.prior_sigma_rot_rad] + [c.prior_sigma_trans_m] * 3))))
        graph.add(gtsam.PriorFactorVector(V(0), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, c.prior_sigma_vel_mps)))
        graph.add(gtsam.PriorFactorConstantBias(B(0), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(
            np.array([c.prior_sigma_accel_bias] * 3 + [c.prior_sigma_gyro_bias] * 3))))
        values.insert(X(0), pose0)
        values.insert(V(0), np.zeros(3))
        values.insert(B(0), gtsam.imuBias.ConstantBias())
        self._k = 0
        lio = odoms["lio"]
        if c.lio_factor == "absolute" and lio is not None and lio.valid:
            self._anchor_lio(graph, values, pose0.matrix(), lio)
        self._update(graph, values, stamp_s)
        for name, est in odoms.items():
            if est is not None and est.valid:
                self._memory[name] = _SourceMemory(0, np.asarray(est.T_world_base))
        self._stamp_s = self._t0_s = stamp_s
        self._last_imu_stamp_s = stamp_s  # the first interval starts at the first keyframe
        self._pim = gtsam.PreintegratedCombinedMeasurements(self._params, self._bias)
        return self._estimate(stamp_s)

    def _lio_noise(self, est: PoseEstimate) -> tuple[np.ndarray, gtsam.noiseModel.Base]:
        c = self.cfg
        if c.lio_factor == "absolute":
            sig = _sigmas(est, c.lio_abs_sigma_rot_rad, c.lio_abs_sigma_trans_m)
        else:
            sig = _sigmas(est, c.lio_sigma_rot_rad, c.lio_sigma_trans_m)
        return sig, self._robust(sig)

    def _robust(self, sigmas: np.ndarray) -> gtsam.noiseModel.Base:
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(self.cfg.huber_k),
                                              gtsam.noiseModel.Diagonal.Sigmas(sigmas))

    def _anchor_lio(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, T_world_base: np.ndarray,
                    lio: PoseEstimate) -> None:
        """A new W (the LIO's world frame in ours) from the fused pose at the current keyframe."""
        self._w_index += 1
        T_fused_lio = T_world_base @ inv_se3(np.asarray(lio.T_world_base))
        values.insert(W(self._w_index), _pose3(T_fused_lio))
        self._T_fused_lio = T_fused_lio
        self._w_since_s, self._w_frozen = None, False
        sig, noise = self._lio_noise(lio)
        graph.add(gtsam.BetweenFactorPose3(W(self._w_index), X(self._k), _pose3(np.asarray(lio.T_world_base)), noise))
        self._lio_sigmas_now = sig
        self._lio_disagree_run = 0

    def _add_keyframe(self, stamp_s: float, imu: ImuBatch, odoms: dict[str, PoseEstimate | None]) -> PoseEstimate:
        assert self._pim is not None and self._state is not None
        if stamp_s <= self._stamp_s:
            raise ValueError(f"FusionGraph.process: keyframe stamp {stamp_s} is not after {self._stamp_s}")
        k0, k1 = self._k, self._k + 1
        self._lio_sigmas_now = None
        self._last_imu_stamp_s = self._integrate(self._pim, imu, self._last_imu_stamp_s or self._stamp_s, stamp_s)
        pim = self._pim
        predicted = pim.predict(self._state, self._bias)
        T_pred = predicted.pose().matrix()
        T_pred_step = self._state.pose().between(predicted.pose()).matrix()
        pim_pose_cov = np.asarray(pim.preintMeasCov())[:6, :6]
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        graph.add(gtsam.CombinedImuFactor(X(k0), V(k0), X(k1), V(k1), B(k0), B(k1), pim))
        self._k = k1
        candidates: list[_Candidate] = []
        anchor_lio: PoseEstimate | None = None
        for name, est in odoms.items():
            mem = self._memory[name]
            if est is None or not est.valid:
                if est is not None:
                    self.stats.health.append(OdometryHealth(stamp_s, name, False, float("nan"), "invalid"))
                self._memory[name] = _SourceMemory()
                continue
            T_odom = np.asarray(est.T_world_base)
            if name == "lio" and self.cfg.lio_factor == "absolute":
                if self._T_fused_lio is None:
                    anchor_lio = est  # the first LIO pose (or the first after a re-anchor)
                else:
                    cand = self._lio_absolute(est, T_pred, pim_pose_cov, mem, T_pred_step)
                    if cand is None:
                        anchor_lio = est
                    else:
                        candidates.append(cand)
            elif mem.T_odom_base is not None and mem.key_index == k0:
                floor = ((self.cfg.lio_sigma_rot_rad, self.cfg.lio_sigma_trans_m) if name == "lio"
                         else (self.cfg.vo_sigma_rot_rad, self.cfg.vo_sigma_trans_m))
                own = name == "lio" or self.cfg.vo_use_own_covariance
                sigmas = _sigmas(est, *floor) if own else np.array([floor[0]] * 3 + [floor[1]] * 3)
                T_step = inv_se3(mem.T_odom_base) @ T_odom
                chi = whitened_error(T_step, T_pred_step, np.diag(sigmas**2) + pim_pose_cov)
                candidates.append(_Candidate(chi, name, gtsam.BetweenFactorPose3(
                    X(k0), X(k1), _pose3(T_step), self._robust(sigmas))))
            self._memory[name] = _SourceMemory(k1, T_odom)
        self._add_consistent(graph, candidates, stamp_s)
        values.insert(X(k1), predicted.pose())
        values.insert(V(k1), predicted.velocity())
        values.insert(B(k1), self._bias)
        if anchor_lio is not None:
            self._anchor_lio(graph, values, T_pred, anchor_lio)
        self._freeze_lio_world(graph, stamp_s)
        self._update(graph, values, stamp_s)
        self._stamp_s = stamp_s
        self._pim = gtsam.PreintegratedCombinedMeasurements(self._params, self._bias)
        return self._estimate(stamp_s)

    def _freeze_lio_world(self, graph: gtsam.NonlinearFactorGraph, stamp_s: float) -> None:
        """Hold W fixed by a tight prior once it has been estimated for `lio_world_freeze_after_s`:
        its tilt is observed only through the accelerometer bias (docs/decisions/slam-fusion-lio-absolute.md)."""
        freeze_s = self.cfg.lio_world_freeze_after_s
        if freeze_s is None or self._w_index < 0 or self._w_frozen or self._T_fused_lio is None:
            return
        if self._w_since_s is None:
            self._w_since_s = stamp_s
        if stamp_s - self._w_since_s >= freeze_s:
            graph.add(gtsam.PriorFactorPose3(W(self._w_index), _pose3(self._T_fused_lio),
                                             gtsam.noiseModel.Isotropic.Sigma(6, _FROZEN_SIGMA)))
            self._w_frozen = True

    def _lio_absolute(self, est: PoseEstimate, T_pred: np.ndarray, pim_pose_cov: np.ndarray, mem: _SourceMemory,
                      T_pred_step: np.ndarray) -> _Candidate | None:
        """The LIO's pose factor X_k = W Z_k, with its consistency; None asks for a re-anchor."""
        assert self._T_fused_lio is not None
        sig, noise = self._lio_noise(est)
        Z = np.asarray(est.T_world_base)
        # The prediction's uncertainty: the last pose's marginal plus the IMU over the interval.
        chi = whitened_error(self._T_fused_lio @ Z, T_pred, np.diag(sig**2) + self._cov + pim_pose_cov)
        warm = self._stamp_s - self._t0_s >= self.cfg.gate_after_s
        if warm and chi > self.cfg.health_chi_threshold and mem.T_odom_base is not None and mem.key_index == self._k - 1:
            step_chi = whitened_error(inv_se3(mem.T_odom_base) @ Z, T_pred_step, np.diag(sig**2) * 2 + pim_pose_cov)
            self._lio_disagree_run = self._lio_disagree_run + 1 if step_chi <= self.cfg.health_chi_threshold else 0
            if self._lio_disagree_run >= self.cfg.lio_reanchor_keyframes:
                self.stats.lio_reanchors += 1
                return None
        elif chi <= self.cfg.health_chi_threshold:
            self._lio_disagree_run = 0
        if self._w_frozen:
            factor = gtsam.PriorFactorPose3(X(self._k), _pose3(self._T_fused_lio @ Z), noise)
        else:
            factor = gtsam.BetweenFactorPose3(W(self._w_index), X(self._k), _pose3(Z), noise)
        return _Candidate(chi, "lio", factor, sig)

    def _add_consistent(self, graph: gtsam.NonlinearFactorGraph, candidates: list[_Candidate], stamp_s: float) -> None:
        """Add the odometry factors that agree with the IMU; if none does, the least inconsistent."""
        # Until the velocity and the biases are observed the IMU prediction's uncertainty is
        # unknown (the preintegration covariance leaves them out): no gating in the warm-up.
        warm = stamp_s - self._t0_s >= self.cfg.gate_after_s
        thr = self.cfg.health_chi_threshold if warm else np.inf
        accepted = [c for c in candidates if c.chi <= thr]
        if not accepted and candidates:
            accepted = [min(candidates, key=lambda c: c.chi)]
        for c in candidates:
            used = c in accepted
            ok = c.chi <= thr
            reason = "ok" if ok else ("disagrees with IMU (kept: least inconsistent)" if used else "disagrees with IMU (gated)")
            self.stats.health.append(OdometryHealth(stamp_s, c.source, ok, c.chi, reason))
            if used:
                graph.add(c.factor)
                if c.absolute_sigmas is not None:
                    self._lio_sigmas_now = c.absolute_sigmas

    def _update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, stamp_s: float) -> None:
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        for key in (X(self._k), V(self._k), B(self._k)):
            stamps.insert((key, stamp_s))
        if self._w_index >= 0 and not self._w_frozen:
            stamps.insert((W(self._w_index), stamp_s))  # W stays in the window while LIO factors use it
        self._smoother.update(graph, values, stamps)
        est = self._smoother.calculateEstimate()
        # Keyframes the smoother has just marginalised keep their last smoothed estimate.
        prev = self._estimate_values
        while self._window and not est.exists(X(self._window[0][0])):
            k, t = self._window.popleft()
            if prev is not None and prev.exists(X(k)):
                self._smoothed.append((t, prev.atPose3(X(k)).matrix()))
        self._window.append((self._k, stamp_s))
        self._estimate_values = est
        self._state = gtsam.NavState(est.atPose3(X(self._k)), est.atVector(V(self._k)))
        self._bias = est.atConstantBias(B(self._k))
        if self._w_index >= 0 and not self._w_frozen:
            self._T_fused_lio = est.atPose3(W(self._w_index)).matrix()

    def _estimate(self, stamp_s: float) -> PoseEstimate:
        assert self._state is not None
        if self._lio_sigmas_now is not None:
            # A LIO pose factor bounds the marginal from above; the exact marginal costs
            # about as much as the whole update, so it is computed only without one.
            cov = np.diag(self._lio_sigmas_now**2)
        else:
            try:
                cov = np.asarray(self._smoother.marginalCovariance(X(self._k)))
            except RuntimeError:
                cov = np.eye(6) * 1e-4
        self._cov = cov
        return PoseEstimate(stamp_s, self._state.pose().matrix(), cov, np.asarray(self._state.velocity()))

    def smoothed_trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """(stamps (N,), poses (N, 4, 4)) of every keyframe: its estimate as it left the
        smoother's window, and the latest estimate for those still in it."""
        rows = list(self._smoothed)
        est = self._estimate_values
        if est is not None:
            rows += [(t, est.atPose3(X(k)).matrix()) for k, t in self._window if est.exists(X(k))]
        if not rows:
            return np.zeros(0), np.zeros((0, 4, 4))
        return np.array([t for t, _ in rows]), np.stack([T for _, T in rows])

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
