"""The Dataset helpers: re-ordering by event time, flushing on a broken source, gap and order checks."""

from __future__ import annotations

import numpy as np
import pytest

from msotq.errors import DataError
from msotq.io.base import MonotonicFilter, event_stamp_s, new_stats, record_imu_gaps, time_ordered
from msotq.types import ImuSample, LidarScan


def _imu(t: float) -> ImuSample:
    return ImuSample(t, np.zeros(3), np.zeros(3))


def _scan(t0: float, span: float) -> LidarScan:
    return LidarScan(t0, np.zeros((2, 3)), np.zeros(2), np.array([0.0, span]), np.zeros(2))


def test_time_ordered_sorts_by_sweep_end_within_the_horizon():
    # a bag in log order: the sweep [0.0, 0.1] is logged after IMU samples up to 0.12
    src = [_imu(0.0), _imu(0.05), _imu(0.12), _scan(0.0, 0.1), _imu(0.15), _imu(2.0)]
    out = list(time_ordered(iter(src), horizon_s=1.0))
    assert [event_stamp_s(e) for e in out] == pytest.approx([0.0, 0.05, 0.1, 0.12, 0.15, 2.0])


def test_time_ordered_hands_out_its_buffer_before_a_source_error():
    def broken():
        yield _imu(0.0)
        yield _imu(0.3)
        raise DataError("bag.mcap: truncated")

    got = []
    with pytest.raises(DataError, match="truncated"):
        for ev in time_ordered(broken(), horizon_s=1.0):
            got.append(ev)
    assert [e.stamp_s for e in got] == [0.0, 0.3]


def test_monotonic_filter_and_imu_gaps():
    stats = new_stats()
    mono = MonotonicFilter(stats)
    kept = [t for t in (0.0, 0.1, 0.05, 0.2, 0.2) if mono.accept("imu", t)]
    assert kept == [0.0, 0.1, 0.2, 0.2] and stats["backwards_skipped"] == 1
    record_imu_gaps(stats, np.array([0.0, 0.005, 0.7, 0.705]))
    assert stats["imu_gaps"] == [(0.005, pytest.approx(0.695))] and stats["imu_gap_max_s"] == pytest.approx(0.695)
