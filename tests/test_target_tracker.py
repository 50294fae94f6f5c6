"""Target tracker invariants: prediction through a gap, LOST after T, gating, re-acquisition."""

import numpy as np
import pytest

from msotq.errors import InputError
from msotq.perception.target import TargetMeasurement
from msotq.perception.tracker import TargetTracker
from msotq.types import TrackStatus


def fix(t: float, p, sigma: float = 0.1) -> TargetMeasurement:
    p = np.asarray(p, float)
    return TargetMeasurement(t, p, np.eye(3) * sigma**2, p, 100, "depth", 0.9, np.zeros(4))


def truth(t: float) -> np.ndarray:
    return np.array([1.0 + 0.8 * t, 2.0 - 0.3 * t, 0.2])


def run_track(tr: TargetTracker, t_end: float, rng, dt: float = 1 / 30, noise: float = 0.05):
    state = None
    for t in np.arange(0.0, t_end, dt):
        state = tr.update(float(t), fix(t, truth(t) + rng.normal(0, noise, 3)))
    return state


def test_never_seen_is_lost_with_nan_position():
    s = TargetTracker().update(0.0, None)
    assert s.status == TrackStatus.LOST and np.all(np.isnan(s.position_world_m))


def test_predicts_through_a_gap_then_lost_after_T():
    rng = np.random.default_rng(0)
    tr = TargetTracker(lost_after_s=3.0, accel_noise_mps2=0.3)
    s = run_track(tr, 4.0, rng)
    assert s.status == TrackStatus.VISIBLE
    # Fixes at 30 Hz, R floored at (0.15 m)², q = 0.3 m/s²: the steady-state velocity std is
    # about sqrt(2)·q^(3/4)·(R·dt)^(1/4) ≈ 0.1 m/s per axis, so 0.25 m/s is a ~2.5σ bound.
    assert np.linalg.norm(s.velocity_world_mps - [0.8, -0.3, 0.0]) < 0.25
    t_seen = s.stamp_s
    for t in np.arange(t_seen + 0.1, t_seen + 2.95, 0.1):
        s = tr.update(float(t), None)
        assert s.status == TrackStatus.PREDICTED
    # After ~2.9 s of coasting the prediction follows the true motion to within the velocity
    # bound times the gap (0.25 m/s × 2.9 s).
    assert np.linalg.norm(s.position_world_m - truth(s.stamp_s)) < 0.75
    assert s.last_seen_stamp_s == pytest.approx(t_seen)
    assert np.linalg.norm(s.last_seen_position_world_m - truth(t_seen)) < 0.1
    s = tr.update(t_seen + 3.05, None)
    assert s.status == TrackStatus.LOST
    assert s.last_seen_stamp_s == pytest.approx(t_seen)
    # The covariance grows while coasting and stays symmetric positive definite.
    assert np.allclose(s.covariance, s.covariance.T)
    assert np.all(np.linalg.eigvalsh(s.covariance) > 0)


def test_gating_rejects_an_outlier_and_reacquires_a_real_jump():
    rng = np.random.default_rng(1)
    tr = TargetTracker(reacquire_after_misses=3)
    s = run_track(tr, 2.0, rng)
    before = s.position_world_m.copy()
    s = tr.update(2.0, fix(2.0, before + [3.0, 0.0, 0.0]))  # a false detection 3 m off
    assert s.status != TrackStatus.VISIBLE
    assert np.linalg.norm(s.position_world_m - truth(2.0)) < 0.15  # not pulled towards it
    # The same "outlier" three times in a row is the target after all: the track restarts there.
    far = truth(2.0) + [3.0, 0.0, 0.0]
    tr.update(2.03, fix(2.03, far))
    s = tr.update(2.06, fix(2.06, far))
    assert s.status == TrackStatus.VISIBLE
    assert np.linalg.norm(s.position_world_m - far) < 1e-9


def test_stamp_going_back_raises():
    tr = TargetTracker()
    tr.update(1.0, fix(1.0, [0, 0, 0]))
    with pytest.raises(InputError, match="before"):
        tr.update(0.5, None)
