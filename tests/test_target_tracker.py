"""Target tracker invariants: prediction through a gap, LOST after T, gating, re-acquisition,
and confirmation (one false fix never starts or moves the track)."""

import numpy as np
import pytest

from msotq.errors import InputError
from msotq.perception.target_locator import TargetMeasurement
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
    tr = TargetTracker(confirm_fixes=3)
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
    # The new track fuses the three fixes; the first lay 3 m from the estimate, which is within
    # 0.15 m of the truth (asserted above), so all three lie within 0.15 m of `far`.
    assert np.linalg.norm(s.position_world_m - far) < 0.15


def test_stamp_going_back_raises():
    tr = TargetTracker()
    tr.update(1.0, fix(1.0, [0, 0, 0]))
    with pytest.raises(InputError, match="before"):
        tr.update(0.5, None)


def test_first_sight_needs_the_confirming_fixes():
    tr = TargetTracker(confirm_fixes=3)
    for k, t in enumerate((0.0, 0.1)):
        s = tr.update(t, fix(t, truth(t)))
        assert s.status == TrackStatus.LOST and np.all(np.isnan(s.position_world_m))
        assert tr.tentative_fixes == k + 1
    s = tr.update(0.2, fix(0.2, truth(0.2)))
    assert s.status == TrackStatus.VISIBLE and tr.tentative_fixes == 0
    # The tentative filter fused the three fixes: it already holds the target's motion
    # roughly (the CV prior is v = 0 with 1 m/s std), and the position is within the fix noise.
    assert np.linalg.norm(s.position_world_m - truth(0.2)) < 0.15
    # With one confirming fix the first fix starts the track, as a plain gated KF would.
    assert TargetTracker(confirm_fixes=1).update(0.0, fix(0.0, truth(0.0))).status == TrackStatus.VISIBLE


def test_a_false_fix_after_a_loss_does_not_move_the_target():
    """The closed-loop failure: after a loss the grown covariance would gate in almost any
    fix, so one false box near the A1 would put the target inside the following distance."""
    rng = np.random.default_rng(2)
    tr = TargetTracker(lost_after_s=3.0)
    s = run_track(tr, 2.0, rng)
    t = s.stamp_s
    for tt in np.arange(t + 0.1, t + 4.0, 0.1):  # 4 s unseen: LOST
        s = tr.update(float(tt), None)
    assert s.status == TrackStatus.LOST
    coasted, last_seen = s.position_world_m.copy(), s.last_seen_position_world_m.copy()
    # The old gate would take this fix: the position std after 4 s of coasting is metres.
    false_p = coasted + [-1.5, 0.8, 0.0]
    assert np.linalg.norm(false_p - coasted) < 3.4 * np.sqrt(np.min(np.diag(s.covariance)[:3]))
    s = tr.update(t + 4.05, fix(t + 4.05, false_p))
    assert s.status == TrackStatus.LOST
    assert np.allclose(s.last_seen_position_world_m, last_seen)
    # False fixes that do not agree with each other never confirm.
    for k in range(10):
        tt = t + 4.1 + 0.1 * k
        s = tr.update(tt, fix(tt, coasted + rng.uniform(-4, 4, 3) * [1, 1, 0]))
        assert s.status == TrackStatus.LOST
    # The real target, seen again in three consistent fixes, is re-acquired where it is.
    t_back = t + 5.2
    for k in range(3):
        tt = t_back + 0.1 * k
        s = tr.update(tt, fix(tt, truth(tt) + rng.normal(0, 0.05, 3)))
    assert s.status == TrackStatus.VISIBLE
    assert np.linalg.norm(s.position_world_m - truth(s.stamp_s)) < 0.2


def test_confirming_fixes_must_come_without_a_long_gap():
    tr = TargetTracker(confirm_fixes=3, confirm_max_gap_s=0.5)
    p = np.array([4.0, 1.0, 0.2])
    tr.update(0.0, fix(0.0, p))
    tr.update(0.3, fix(0.3, p))
    s = tr.update(1.0, fix(1.0, p))  # 0.7 s after the previous one: the count starts over
    assert s.status == TrackStatus.LOST and tr.tentative_fixes == 1
    tr.update(1.3, fix(1.3, p))
    assert tr.update(1.6, fix(1.6, p)).status == TrackStatus.VISIBLE


def test_a_fresh_track_takes_a_single_fix_in_its_gate():
    rng = np.random.default_rng(3)
    tr = TargetTracker(confirm_after_s=1.0)
    s = run_track(tr, 2.0, rng)
    t = s.stamp_s
    s = tr.update(t + 0.5, None)
    assert s.status == TrackStatus.PREDICTED
    s = tr.update(t + 0.6, fix(t + 0.6, truth(t + 0.6)))  # 0.6 s since the last fix: still fresh
    assert s.status == TrackStatus.VISIBLE
    # After confirm_after_s without a fix even a fix in the gate needs confirming.
    tr.update(t + 1.7, None)
    s = tr.update(t + 1.8, fix(t + 1.8, truth(t + 1.8)))
    assert s.status == TrackStatus.PREDICTED and tr.tentative_fixes == 1


def test_bad_confirmation_settings_raise():
    with pytest.raises(InputError, match="confirm_fixes"):
        TargetTracker(confirm_fixes=0)


def test_a_lost_target_stays_where_it_was_lost():
    """After T s without a fix the constant-velocity guess stops: twenty more seconds of
    coasting at 0.85 m/s would put the recovery goal ~17 m further on (out of any arena)."""
    rng = np.random.default_rng(1)
    tr = TargetTracker(lost_after_s=3.0, accel_noise_mps2=0.3)
    s = run_track(tr, 4.0, rng)
    t_seen = s.stamp_s
    at_loss = tr.update(t_seen + 3.0, None).position_world_m.copy()
    s = tr.update(t_seen + 23.0, None)
    assert s.status == TrackStatus.LOST
    np.testing.assert_allclose(s.position_world_m, at_loss, atol=1e-9)
    # ...and it was still extrapolated until then: ~3 s × 0.85 m/s from the last fix.
    assert 1.5 < np.linalg.norm(at_loss - s.last_seen_position_world_m) < 4.0


def test_the_track_is_never_faster_than_the_target_can_go():
    """Fixes that walk off at 3 m/s (biased ones, as from a box cut by the image edge) give a
    track at the 1.5 m/s cap, and the prediction through the following gap moves no faster."""
    tr = TargetTracker(max_speed_mps=1.5)
    for t in np.arange(0.0, 2.0, 0.1):
        s = tr.update(float(t), fix(t, [3.0 * t, 0.0, 0.2], sigma=0.05))
        assert np.linalg.norm(s.velocity_world_mps) <= 1.5 + 1e-9
    assert np.linalg.norm(s.velocity_world_mps) == pytest.approx(1.5)
    p_seen = s.position_world_m.copy()
    s = tr.update(s.stamp_s + 2.0, None)
    assert s.status == TrackStatus.PREDICTED
    assert np.linalg.norm(s.position_world_m - p_seen) <= 1.5 * 2.0 + 1e-9
    # Uncapped (the default of the bare class), the same fixes give the full 3 m/s.
    free = TargetTracker()
    for t in np.arange(0.0, 2.0, 0.1):
        s = free.update(float(t), fix(t, [3.0 * t, 0.0, 0.2], sigma=0.05))
    assert np.linalg.norm(s.velocity_world_mps) > 2.5


def test_biased_fixes_with_a_wide_across_std_slow_the_track_less() -> None:
    """A target driving along +x at 1 m/s, 4 m in front of a camera that looks along +y, then
    leaving the view: over its last 0.5 s the boxes are cut by the image border and their
    points, the part still in view, stay at the border ray (x = 2.5 m) while the target drives
    on. With those fixes' across-ray std at 0.8 m (`perception.target.border_cut_sigma_m`) the
    track still drives on at >= 0.7 m/s when they end; trusted at 0.05 m it slows to under
    0.3 m/s, and the recovery's prediction and the search's first turn come from noise."""
    def velocity_x_at_loss(across_sigma_m: float) -> float:
        tr = TargetTracker(max_speed_mps=1.5)
        for t in np.arange(0.0, 3.0, 0.1):
            p = np.array([t, 4.0, 0.2])
            cov = np.diag([0.05**2, 0.14**2, 0.05**2])
            if t >= 2.5:  # cut by the border: pinned at the border ray, trusted as given across it
                p[0] = 2.5
                cov[0, 0] = across_sigma_m**2
            s = tr.update(float(t), TargetMeasurement(t, p, cov, p, 100, "depth", 0.9, np.zeros(4)))
        return float(s.velocity_world_mps[0])

    wide, narrow = velocity_x_at_loss(0.8), velocity_x_at_loss(0.05)
    assert wide >= 0.7
    assert narrow < 0.3


def test_past_max_rivals_the_one_fixed_longest_ago_goes_wherever_it_is_listed() -> None:
    """Two rivals at most: the first made is fed again, so the one fixed longest ago is second in the
    list; a third makes it go, with no comparison of rivals (== on their NumPy fields is ambiguous)."""
    tr = TargetTracker(rival_forget_s=5.0, max_rivals=2)
    target, first, second, third = (np.array(p) for p in ([3.0, 0.0, 0.2], [0.0, 5.0, 0.2], [0.0, -5.0, 0.2],
                                                           [6.0, 5.0, 0.2]))
    for k in range(5):  # a confirmed track on the target
        tr.update(0.1 * k, fix(0.1 * k, target))
    tr.update(0.5, fix(0.5, target), others=[fix(0.5, first)])
    tr.update(0.6, fix(0.6, target), others=[fix(0.6, second)])
    tr.update(0.7, fix(0.7, target), others=[fix(0.7, first), fix(0.7, third)])
    kept = tr.rivals_xy
    assert kept.shape == (2, 2)
    assert min(np.linalg.norm(kept - first[:2], axis=1)) < 0.3 and min(np.linalg.norm(kept - third[:2], axis=1)) < 0.3
    assert min(np.linalg.norm(kept - second[:2], axis=1)) > 1.0
