"""Tracking metrics on hand-made series whose answers are known by construction."""

import numpy as np
import pytest

from msotq.eval.tracking import identity_switches, time_fraction, tracked_mask, tracking_metrics


def series(pattern: str, dt: float = 0.1):
    tracked = np.array([c == "1" for c in pattern])
    t = np.arange(len(pattern)) * dt
    return t, tracked


def test_longest_total_and_losses() -> None:
    # 1 s tracked, 1 s lost, 2 s tracked, 0.2 s blip (too short to be a loss), 0.8 s tracked.
    t, tr = series("1" * 10 + "0" * 10 + "1" * 20 + "00" + "1" * 8)
    zeros = np.zeros((len(t), 2))
    m = tracking_metrics(t, tr, tr, zeros, zeros + [1.5, 0.0])
    assert m.duration_s == pytest.approx(5.0)
    assert m.longest_tracked_s == pytest.approx(2.0)
    assert m.total_tracked_s == pytest.approx(3.8)
    assert m.losses == 1
    assert m.median_reacquire_s == pytest.approx(1.0)
    assert m.reacquire_s == pytest.approx((1.0,))  # the blip is no loss, so not listed
    assert m.to_dict()["reacquire_s"] == pytest.approx([1.0])  # a list, as JSON keeps it
    assert m.mean_following_distance_m == pytest.approx(1.5)


def test_initial_search_is_not_a_loss_and_open_gap_counts() -> None:
    t, tr = series("0" * 10 + "1" * 10 + "0" * 10)
    zeros = np.zeros((len(t), 2))
    m = tracking_metrics(t, tr, tr, zeros, zeros)
    assert m.losses == 1  # the gap at the end
    assert np.isnan(m.median_reacquire_s)  # never reacquired
    assert m.reacquire_s == ()


def test_wrong_confident_track_is_not_tracked() -> None:
    claimed = np.array([True, True, True])
    est = np.array([[0.0, 0.0], [0.0, 0.0], [5.0, 0.0]])
    gt = np.zeros((3, 2))
    assert tracked_mask(claimed, est, gt, tolerance_m=1.0).tolist() == [True, True, False]


def test_tracked_means_within_half_a_metre_even_when_coasting() -> None:
    """A claimed track (VISIBLE or PREDICTED alike) 0.7 m off is tracked at the 1 m tolerance
    only; the default tolerance is 0.5 m."""
    claimed = np.array([True, True, True, False])
    est = np.array([[0.4, 0.0], [0.0, 0.7], [0.0, 0.2], [0.0, 0.0]])
    gt = np.zeros((4, 2))
    assert tracked_mask(claimed, est, gt).tolist() == [True, False, True, False]
    assert tracked_mask(claimed, est, gt, tolerance_m=1.0).tolist() == [True, True, True, False]
    t = np.arange(4) * 0.1
    assert time_fraction(t, tracked_mask(claimed, est, gt)) == pytest.approx(0.5)


def test_identity_switches_count_ticks_near_an_actor_rather_than_the_target() -> None:
    """The target stands at the origin, a pedestrian walks along y = 2 and a distractor stands at
    (5, 0). The track follows the target, jumps to the pedestrian for 3 ticks, returns, then 2
    ticks on the distractor; ticks near both an actor and the target, unclaimed, or without an
    estimate are no switch."""
    n = 12
    t = np.arange(n) * 0.1
    target = np.zeros((n, 2))
    ped = np.column_stack([np.linspace(-1.0, 1.0, n), np.full(n, 2.0)])
    dis = np.tile([5.0, 0.0], (n, 1))
    est = target.copy()
    est[2:5] = ped[2:5] + [0.3, 0.0]
    est[7:9] = dis[7:9] + [0.0, 0.4]
    est[9] = [np.nan, np.nan]
    claimed = np.ones(n, dtype=bool)
    claimed[10] = False
    est[10] = dis[10]  # unclaimed: not a switch
    actors = np.stack([ped, dis], axis=1)
    sw = identity_switches(t, claimed, est, target, actors, ("pedestrian", "distractor"))
    assert (sw.ticks, sw.episodes) == (5, 2)
    assert sw.time_s == pytest.approx(0.5)
    assert sw.ticks_by_kind == {"pedestrian": 3, "distractor": 2}
    near_both = identity_switches(t, claimed, target, target, np.stack([target + [0.2, 0.0]], axis=1), ("pedestrian",))
    assert near_both.ticks == 0  # on the target: the actor is merely close by
    none = identity_switches(t, claimed, est, target, np.zeros((n, 0, 2)), ())
    assert (none.ticks, none.episodes, none.ticks_by_kind) == (0, 0, {})
