"""Tracking metrics on hand-made series whose answers are known by construction."""

import numpy as np
import pytest

from msotq.eval.tracking import tracked_mask, tracking_metrics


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
