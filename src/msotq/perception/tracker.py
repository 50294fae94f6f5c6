"""The target tracker: a constant-velocity Kalman filter in the world frame, gated and confirmed.

A fresh track (last fix under `confirm_after_s` old) takes fixes inside its χ² gate; any other fix
feeds a tentative track that needs `confirm_fixes` consistent fixes, so one false box after a loss
never moves the target. Speed is capped at the target's top speed; status is VISIBLE on a fix,
PREDICTED for `lost_after_s`, then LOST, and the last-seen position is kept for recovery. A candidate
seen the same tick as a fix of the track, apart from it, is a rival (the look-alike): fixes near it feed
its own filter and never the track or a tentative one, until `rival_forget_s` after it was last seen
apart from the track.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from msotq.config.perception import TrackerConfig
from msotq.errors import InputError
from msotq.perception.identity import nearest_unambiguous
from msotq.perception.target_locator import TargetMeasurement
from msotq.types import TargetState, TrackStatus

H = np.hstack([np.eye(3), np.zeros((3, 3))])


@dataclass(frozen=True)
class Association:
    """Which candidate is the target: `index`, or None; `in_gate`, the candidates inside a fresh track's
    χ² gate; `ambiguous`, several lie there and none is nearer the prediction by the margin."""

    index: int | None
    in_gate: tuple[int, ...]
    ambiguous: bool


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


@dataclass
class _Track:
    """One constant-velocity filter: the confirmed track, or a tentative one."""

    x: np.ndarray  # (6,)
    P: np.ndarray  # (6, 6)
    stamp_s: float  # time x and P refer to
    last_fix_s: float
    n_fixes: int = 1

    def predict(self, stamp_s: float, accel_noise_mps2: float) -> None:
        dt = stamp_s - self.stamp_s
        if dt > 0:
            F = cv_transition(dt)
            self.x = F @ self.x
            self.P = F @ self.P @ F.T + cv_process_noise(dt, accel_noise_mps2)
        self.stamp_s = stamp_s

    def gate(self, z: np.ndarray, R: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        S = H @ self.P @ H.T + R
        y = z - H @ self.x
        return mahalanobis2(y, S), y, S

    def correct(self, y: np.ndarray, S: np.ndarray, R: np.ndarray, stamp_s: float) -> None:
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ y
        I_KH = np.eye(6) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T  # Joseph form keeps P symmetric PD
        self.last_fix_s = stamp_s
        self.n_fixes += 1


@dataclass
class _Rival:
    """A look-alike's filter, and when it was last seen apart from a fix of the track."""

    track: _Track
    apart_s: float


class TargetTracker:
    def __init__(self, *, lost_after_s: float = 3.0, gate_chi2: float = 11.34, accel_noise_mps2: float = 1.0,
                 measurement_noise_m: float = 0.15, init_velocity_std_mps: float = 1.0,
                 confirm_fixes: int = 3, confirm_max_gap_s: float = 0.5, confirm_after_s: float = 1.0,
                 max_speed_mps: float = np.inf, ambiguity_margin_m: float = 0.5, rival_forget_s: float = 0.0,
                 rival_min_separation_m: float = 1.2, max_rivals: int = 4, rival_claim_radius_m: float = 0.9) -> None:
        if confirm_fixes < 1 or confirm_max_gap_s <= 0 or confirm_after_s < 0:
            raise InputError("TargetTracker: confirm_fixes >= 1, confirm_max_gap_s > 0 and confirm_after_s >= 0 "
                             f"expected, got {confirm_fixes}, {confirm_max_gap_s}, {confirm_after_s}")
        self.lost_after_s = lost_after_s
        self.gate_chi2 = gate_chi2
        self.accel_noise_mps2 = accel_noise_mps2
        self.measurement_noise_m = measurement_noise_m
        self.init_velocity_std_mps = init_velocity_std_mps
        self.confirm_fixes = confirm_fixes
        self.confirm_max_gap_s = confirm_max_gap_s
        self.confirm_after_s = confirm_after_s
        self.max_speed_mps = max_speed_mps
        self.ambiguity_margin_m = ambiguity_margin_m
        self.rival_forget_s = rival_forget_s
        self.rival_min_separation_m = rival_min_separation_m
        self.max_rivals = max_rivals
        self.rival_claim_radius_m = rival_claim_radius_m  # a rival claims fixes within this of its prediction
        self.rival_fixes = 0  # fixes that went to a rival instead of the track
        self._rivals: list[_Rival] = []
        self._track: _Track | None = None
        self._tentative: _Track | None = None
        self._stamp_s: float | None = None
        self._last_seen_p = np.full(3, np.nan)
        self._visible_now = False

    @staticmethod
    def from_config(cfg: TrackerConfig) -> "TargetTracker":
        return TargetTracker(lost_after_s=cfg.lost_after_s, gate_chi2=cfg.gate_chi2,
                             accel_noise_mps2=cfg.accel_noise_mps2, measurement_noise_m=cfg.measurement_noise_m,
                             init_velocity_std_mps=cfg.init_velocity_std_mps, confirm_fixes=cfg.confirm_fixes,
                             confirm_max_gap_s=cfg.confirm_max_gap_s, confirm_after_s=cfg.confirm_after_s,
                             max_speed_mps=cfg.max_speed_mps, ambiguity_margin_m=cfg.ambiguity_margin_m,
                             rival_forget_s=cfg.rival_forget_s, rival_min_separation_m=cfg.rival_min_separation_m,
                             max_rivals=cfg.max_rivals, rival_claim_radius_m=cfg.rival_claim_radius_m)

    @property
    def tentative_fixes(self) -> int:
        """Consistent fixes gathered towards a new track (0 when none is pending)."""
        return 0 if self._tentative is None else self._tentative.n_fixes

    def associate(self, stamp_s: float, candidates: list[TargetMeasurement]) -> Association:
        """The candidate a fresh track takes: inside its χ² gate (`gate_chi2`) at the prediction from
        its own velocity, and nearest it by `ambiguity_margin_m`; a stale track takes the nearest, none the first."""
        if not candidates:
            return Association(None, (), False)
        tr = self._track
        if tr is None:
            return Association(0, (), False)
        free = [i for i, c in enumerate(candidates) if not self.is_rival(stamp_s, c)]
        if len(free) < len(candidates):
            a = self.associate(stamp_s, [candidates[i] for i in free])
            return Association(None if a.index is None else free[a.index], tuple(free[i] for i in a.in_gate),
                               a.ambiguous)
        pred = _Track(tr.x.copy(), tr.P.copy(), tr.stamp_s, tr.last_fix_s)
        pred.predict(min(stamp_s, tr.last_fix_s + self.lost_after_s), self.accel_noise_mps2)
        zs = [np.asarray(c.position_world_m, float) for c in candidates]
        dist = np.array([float(np.hypot(*(z[:2] - pred.x[:2]))) for z in zs])
        if stamp_s - tr.last_fix_s >= self.confirm_after_s:
            return Association(int(np.argmin(dist)), (), False)
        gated = tuple(i for i, (z, c) in enumerate(zip(zs, candidates))
                      if pred.gate(z, self._measurement_cov(c))[0] <= self.gate_chi2)
        if not gated:
            return Association(None, (), False)
        pick = nearest_unambiguous(dist[list(gated)], self.ambiguity_margin_m)
        return Association(None if pick is None else gated[pick], gated, pick is None)

    @property
    def rivals_xy(self) -> np.ndarray:
        """(N, 2) each rival's position as last predicted or fixed."""
        return np.array([r.track.x[:2] for r in self._rivals]).reshape(-1, 2)

    def is_rival(self, stamp_s: float, m: TargetMeasurement) -> bool:
        """Whether a candidate is a rival's (`_rival_of`)."""
        z = np.asarray(m.position_world_m, float)
        return self._rival_of(stamp_s, z, self._measurement_cov(m)) is not None

    def update(self, stamp_s: float, measurement: TargetMeasurement | None,
               others: Sequence[TargetMeasurement] = ()) -> TargetState:
        """One tick: `measurement` for the track; `others`, the tick's candidates the gate did not pass, feed
        the rivals (and start one where the track took a fix apart from them)."""
        if self._stamp_s is not None and stamp_s < self._stamp_s:
            raise InputError(f"TargetTracker.update: stamp {stamp_s} s is before the last one, {self._stamp_s} s")
        self._stamp_s = stamp_s
        self._visible_now = False
        if self._track is not None:
            # Extrapolate only while PREDICTED: a LOST target stays where the guess was when it
            # was lost, since a straight line on for ever walks the recovery goal out of the arena.
            horizon_s = min(stamp_s, self._track.last_fix_s + self.lost_after_s)
            if horizon_s > self._track.stamp_s:
                self._track.predict(horizon_s, self.accel_noise_mps2)
        took = False
        if measurement is not None:
            z = np.asarray(measurement.position_world_m, float)
            R = self._measurement_cov(measurement)
            i = self._rival_of(stamp_s, z, R)
            if i is not None:
                self._feed_rival(i, stamp_s, z, R)
            else:
                took = self._update_track(z, R, stamp_s) or self._update_tentative(z, R, stamp_s)
        self._observe_others(stamp_s, others, took)
        return self._state(stamp_s)

    def _rival_of(self, stamp_s: float, z: np.ndarray, R: np.ndarray) -> int | None:
        """The rival whose fix this is, or None: the nearest in χ² among those that hold it in their gate and
        within `rival_claim_radius_m`, unless a fresh track's gate holds it at least as near. The one
        rule for every candidate, so a box between the two goes to the nearer and a rival never
        takes the target's own fixes. A rival goes `rival_forget_s` after it was last seen apart from a
        fix of the track, so one made in error lets go."""
        self._rivals = [r for r in self._rivals if stamp_s - r.apart_s < self.rival_forget_s]
        best, best_d2 = None, self.gate_chi2
        for i, r in enumerate(self._rivals):
            d2, pred_xy = self._rival_gate(r, stamp_s, z, R)
            if d2 <= best_d2 and float(np.hypot(*(z[:2] - pred_xy))) <= self.rival_claim_radius_m:
                best, best_d2 = i, d2
        if best is None:
            return None
        d2_track = self._track_d2(stamp_s, z, R)
        return None if d2_track <= self.gate_chi2 and d2_track <= best_d2 else best

    def _track_d2(self, stamp_s: float, z: np.ndarray, R: np.ndarray) -> float:
        """A fix's χ² distance to a fresh track's prediction; inf without one."""
        tr = self._track
        if tr is None or stamp_s - tr.last_fix_s >= self.confirm_after_s:
            return float("inf")
        pred = _Track(tr.x.copy(), tr.P.copy(), tr.stamp_s, tr.last_fix_s)
        pred.predict(min(stamp_s, tr.last_fix_s + self.lost_after_s), self.accel_noise_mps2)
        return pred.gate(z, R)[0]

    def _rival_gate(self, r: _Rival, stamp_s: float, z: np.ndarray, R: np.ndarray) -> tuple[float, np.ndarray]:
        """(a fix's χ² distance to a rival's prediction, the predicted position)."""
        pred = _Track(r.track.x.copy(), r.track.P.copy(), r.track.stamp_s, r.track.last_fix_s)
        pred.predict(stamp_s, self.accel_noise_mps2)
        return pred.gate(z, R)[0], pred.x[:2]

    def _feed_rival(self, i: int, stamp_s: float, z: np.ndarray, R: np.ndarray) -> _Rival:
        """Correct rival `i` with a fix, and return it."""
        r = self._rivals[i].track
        r.predict(stamp_s, self.accel_noise_mps2)
        _, y, S = r.gate(z, R)
        r.correct(y, S, R, stamp_s)
        self.rival_fixes += 1
        return self._rivals[i]

    def _observe_others(self, stamp_s: float, others: Sequence[TargetMeasurement], track_fixed: bool) -> None:
        """Feed the rivals the tick's other candidates; one apart from a fix the track took (farther than
        `rival_min_separation_m` and outside its χ² gate) is seen apart: a new rival, or a rival renewed."""
        if self.rival_forget_s <= 0 or self.max_rivals <= 0:
            return
        for m in others:
            z = np.asarray(m.position_world_m, float)
            R = self._measurement_cov(m)
            i = self._rival_of(stamp_s, z, R)
            rival = None if i is None else self._feed_rival(i, stamp_s, z, R)
            tr = self._track
            apart = (track_fixed and tr is not None
                     and float(np.hypot(*(z[:2] - tr.x[:2]))) >= self.rival_min_separation_m
                     and tr.gate(z, R)[0] > self.gate_chi2)
            if rival is not None and apart:
                rival.apart_s = stamp_s
            if rival is not None or not apart:
                continue
            P = np.zeros((6, 6))
            P[:3, :3] = R
            P[3:, 3:] = np.eye(3) * self.init_velocity_std_mps**2
            self._rivals.append(_Rival(_Track(np.r_[z, np.zeros(3)], P, stamp_s, stamp_s), stamp_s))
            if len(self._rivals) > self.max_rivals:
                # By index: `list.remove` compares rivals with ==, which NumPy fields make ambiguous.
                del self._rivals[min(range(len(self._rivals)), key=lambda j: self._rivals[j].track.last_fix_s)]

    def _update_track(self, z: np.ndarray, R: np.ndarray, stamp_s: float) -> bool:
        tr = self._track
        if tr is None or stamp_s - tr.last_fix_s >= self.confirm_after_s:
            return False
        d2, y, S = tr.gate(z, R)
        if d2 > self.gate_chi2:
            return False
        tr.correct(y, S, R, stamp_s)
        self._tentative = None  # the target is where the track says: drop any rival
        self._seen()
        return True

    def _update_tentative(self, z: np.ndarray, R: np.ndarray, stamp_s: float) -> bool:
        """Feed the tentative track (a new one where the fix does not fit it); True when it became the track."""
        cand = self._tentative
        if cand is not None and stamp_s - cand.last_fix_s <= self.confirm_max_gap_s:
            cand.predict(stamp_s, self.accel_noise_mps2)
            d2, y, S = cand.gate(z, R)
            if d2 <= self.gate_chi2:
                cand.correct(y, S, R, stamp_s)
            else:
                cand = None
        else:
            cand = None
        if cand is None:
            P = np.zeros((6, 6))
            P[:3, :3] = R
            P[3:, 3:] = np.eye(3) * self.init_velocity_std_mps**2
            cand = _Track(np.r_[z, np.zeros(3)], P, stamp_s, stamp_s)
        self._tentative = cand
        if cand.n_fixes < self.confirm_fixes:
            return False
        self._track, self._tentative = cand, None
        self._seen()
        return True

    def _measurement_cov(self, m: TargetMeasurement) -> np.ndarray:
        R = np.asarray(m.covariance, float)
        floor = self.measurement_noise_m**2
        return R + np.eye(3) * max(0.0, floor - float(np.min(np.linalg.eigvalsh(R))))

    def _seen(self) -> None:
        v = self._track.x[3:]
        speed = float(np.linalg.norm(v))
        if speed > self.max_speed_mps:  # no faster than the target can go (TrackerConfig.max_speed_mps)
            self._track.x = np.r_[self._track.x[:3], v * (self.max_speed_mps / speed)]
        self._last_seen_p = self._track.x[:3].copy()
        self._visible_now = True

    def _state(self, stamp_s: float) -> TargetState:
        tr = self._track
        if tr is None:
            return TargetState(stamp_s, TrackStatus.LOST, np.full(3, np.nan), np.zeros(3), np.diag(np.full(6, np.inf)),
                               float("nan"), np.full(3, np.nan))
        if self._visible_now:
            status = TrackStatus.VISIBLE
        elif stamp_s - tr.last_fix_s < self.lost_after_s:
            status = TrackStatus.PREDICTED
        else:
            status = TrackStatus.LOST
        return TargetState(stamp_s, status, tr.x[:3], tr.x[3:], tr.P, tr.last_fix_s, self._last_seen_p)
