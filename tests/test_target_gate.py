"""The target gate: when the LiDAR searches for a quiet track, and which fix the tracker gets
(the camera's, else the LiDAR follower's, else the last sweep's search fix, used once)."""

from __future__ import annotations

import numpy as np

from msotq.config.perception import LidarFollowConfig
from msotq.perception.target_gate import MapExclusion, TargetGate
from msotq.perception.target_locator import TargetMeasurement
from msotq.types import LidarScan, PoseEstimate, TargetState, TrackStatus

FOLLOW = LidarFollowConfig()


class EmptyMap:
    """An occupancy map that holds nothing."""

    cells = np.zeros((4, 4, 4), dtype=np.int8)

    def occupied_above(self, points_world: np.ndarray, above_z_m: float | None,
                       cells: np.ndarray | None) -> np.ndarray:
        return np.zeros(len(points_world), dtype=bool)


class FakeFollower:
    """Answers `process` and `search` with given fixes and counts the `process` calls."""

    def __init__(self, track_fix: TargetMeasurement | None = None,
                 search_fix: TargetMeasurement | None = None) -> None:
        self.track_fix, self.search_fix, self.process_calls = track_fix, search_fix, 0

    def process(self, scan, pose, T_base_lidar, target, stamp_s, is_static) -> TargetMeasurement | None:
        self.process_calls += 1
        return self.track_fix

    def search(self, scan, pose, T_base_lidar, target, stamp_s, is_static) -> TargetMeasurement | None:
        return self.search_fix


def gate(follower, search_enabled: bool = FOLLOW.search_enabled) -> TargetGate:
    return TargetGate(follower, EmptyMap(), MapExclusion(0.9, 0.15, 0.30, 0.41), search_enabled=search_enabled,
                      search_after_s=FOLLOW.search_after_s, floor_cells_static=FOLLOW.floor_cells_static,
                      ground_clearance_m=0.06)


def state(status: TrackStatus, seen_stamp_s: float) -> TargetState:
    p = np.array([2.0, 0.5, 0.2])
    return TargetState(10.0, status, p, np.zeros(3), np.eye(6) * 0.01, seen_stamp_s, p)


def fix(x_m: float, source: str) -> TargetMeasurement:
    p = np.array([x_m, 0.5, 0.2])
    return TargetMeasurement(10.0, p, np.eye(3) * 0.04, p, 50, source, 1.0, np.full(4, np.nan))


SCAN = LidarScan(10.0, np.zeros((1, 3)), np.zeros(1), np.zeros(1), np.zeros(1))
POSE = PoseEstimate(10.0, np.eye(4), np.eye(6) * 1e-6)


def test_the_lidar_searches_once_a_track_has_gone_a_second_without_fixes() -> None:
    """The search runs for a LOST track and for a PREDICTED one without a fix for
    `lidar_follow.search_after_s` (1 s), not for one with a recent fix, nor ever with the search off."""
    g = gate(FakeFollower())
    assert not g.searching(state(TrackStatus.PREDICTED, 9.5), 10.0)  # fixed 0.5 s ago: the follower's gate
    assert g.searching(state(TrackStatus.PREDICTED, 9.0), 10.0)
    assert g.searching(state(TrackStatus.LOST, 6.0), 10.0)
    assert not g.searching(state(TrackStatus.VISIBLE, 10.0), 10.0)
    assert not g.searching(None, 10.0)  # never seen: nothing to search around
    assert not gate(FakeFollower(), search_enabled=False).searching(state(TrackStatus.LOST, 6.0), 10.0)
    assert not gate(None).searching(state(TrackStatus.LOST, 6.0), 10.0)  # no follower, no search


def test_the_camera_fix_wins_then_the_follower_then_the_search_fix_once() -> None:
    camera, track, found = fix(2.0, "depth"), fix(2.1, "lidar track"), fix(2.2, "lidar search")
    follower = FakeFollower(track_fix=track, search_fix=found)
    g = gate(follower)
    predicted = state(TrackStatus.PREDICTED, 9.5)
    # The camera's fix wins over the follower's and over a pending search fix, which it drops.
    assert g.search(SCAN, POSE, np.eye(4), predicted) is not None
    assert g.measurement(camera, predicted, SCAN, POSE, np.eye(4), 10.0) is camera
    assert follower.process_calls == 0 and g.lidar_fixes == 0 and g.lidar_search_fixes == 0
    # Without a camera fix the follower carries a VISIBLE or PREDICTED track.
    assert g.measurement(None, predicted, SCAN, POSE, np.eye(4), 10.1) is track
    assert g.lidar_fixes == 1
    # Without either, the last sweep's search fix stands in, once.
    follower.track_fix = None
    g.search(SCAN, POSE, np.eye(4), predicted)
    assert g.measurement(None, predicted, SCAN, POSE, np.eye(4), 10.2) is found
    assert g.lidar_search_fixes == 1 and g.lidar_fixes == 1
    assert g.measurement(None, predicted, SCAN, POSE, np.eye(4), 10.3) is None
    # A LOST track is not the follower's: only a search fix reaches the tracker.
    lost = state(TrackStatus.LOST, 6.0)
    follower.track_fix = track
    calls = follower.process_calls
    g.search(SCAN, POSE, np.eye(4), lost)
    assert g.measurement(None, lost, SCAN, POSE, np.eye(4), 10.4) is found
    assert follower.process_calls == calls and g.lidar_search_fixes == 2
