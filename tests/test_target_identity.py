"""The target's identity among moving people and a look-alike: synthetic sweeps and boxes through the
real follower, gate and tracker. A person crossing, or the look-alike passing within 1 m, never takes
the track; two candidates about as near the prediction give no fix, so the track coasts."""

from __future__ import annotations

import numpy as np

from msotq.config import MsotqConfig
from msotq.mission.stack import appearance_rules
from msotq.perception.identity import AppearanceModel, colour_histogram, nearest_unambiguous, similarity
from msotq.perception.lidar_follow import LidarTargetFollower
from msotq.perception.target_gate import MapExclusion, TargetGate
from msotq.perception.target_locator import TargetMeasurement
from msotq.perception.tracker import TargetTracker
from msotq.planning.synthetic import BoxWorld, box_at, cast_rays, lidar_directions
from msotq.types import LidarScan, LidarSpec, PoseEstimate, TrackStatus

CFG = MsotqConfig()
TR = CFG.perception.tracker
HUSKY_M = (1.0, 0.7, 0.4)  # the target and the look-alike (same model, same colour)
PERSON_M = (0.4, 0.4, 1.7)
BASE_Z_M, LIDAR_Z_M = 0.30, 0.13  # the A1's base above the floor, the LiDAR above the base
T_BASE_LIDAR = np.eye(4)
T_BASE_LIDAR[2, 3] = LIDAR_Z_M
DIRS = lidar_directions(azimuth_steps=1024)
YELLOW = np.full((40, 60, 3), (230, 190, 20), dtype=np.uint8)  # the Huskies' colour, as a box's pixels
SHIRT = np.full((40, 60, 3), (40, 60, 200), dtype=np.uint8)


class EmptyMap:
    """An occupancy map that holds nothing (the movers are all unmapped)."""

    cells = np.zeros((4, 4, 4), dtype=np.int8)

    def occupied_above(self, points_world, above_z_m, cells) -> np.ndarray:
        return np.zeros(len(points_world), dtype=bool)


def stack() -> tuple[TargetTracker, TargetGate]:
    tracker = TargetTracker.from_config(TR)
    follower = LidarTargetFollower.from_config(CFG.perception, LidarSpec(16, 30.0))
    lf, t = CFG.perception.lidar_follow, CFG.perception.target
    gate = TargetGate(follower, EmptyMap(), MapExclusion(0.9, 0.15, BASE_Z_M, t.target_height_m),
                      search_enabled=lf.search_enabled, search_after_s=lf.search_after_s,
                      floor_cells_static=lf.floor_cells_static, ground_clearance_m=t.ground_clearance_m,
                      identity=tracker, appearance=appearance_rules(TR),
                      target_half_diagonal_m=0.5 * float(np.hypot(t.target_length_m, t.target_width_m)),
                      reach_radius_m=lf.gate_radius_m, reach_speed_mps=TR.max_speed_mps)
    return tracker, gate


def pose(t_s: float) -> PoseEstimate:
    T = np.eye(4)
    T[2, 3] = BASE_Z_M
    return PoseEstimate(t_s, T, np.eye(6) * 1e-6)


def sweep(t_s: float, movers: list[tuple[np.ndarray, tuple[float, float, float]]]) -> LidarScan:
    """A 16-ring sweep from the A1 at the origin of the movers (centre, size) and the floor."""
    world = BoxWorld(np.array([box_at(c, size) for c, size in movers]))
    origin = np.array([0.0, 0.0, BASE_Z_M + LIDAR_Z_M])
    pts = cast_rays(world, origin, DIRS, 12.0) - origin
    n = len(pts)
    return LidarScan(t_s, pts, np.zeros(n), np.zeros(n), np.zeros(n))


def camera_fix(t_s: float, centre: np.ndarray, pixels: np.ndarray, rng, score: float = 0.9,
               sigma_m: float = 0.1) -> TargetMeasurement:
    """A box's fix as the locator gives it: the centre with depth noise, and the box's colour."""
    p = np.r_[centre + rng.normal(0.0, 0.05, 2), 0.2]
    return TargetMeasurement(t_s, p, np.eye(3) * sigma_m**2, p, 100, "depth", score, np.zeros(4),
                             colour_histogram(pixels, np.array([0, 0, pixels.shape[1], pixels.shape[0]])))


def in_view(centre: np.ndarray) -> bool:
    """Within the camera's 87° ahead."""
    return abs(np.degrees(np.arctan2(centre[1], centre[0]))) < 43.5


def hidden_by(near: np.ndarray, near_half_m: float, far: np.ndarray) -> bool:
    """Whether an object at `near` (half width `near_half_m`) hides most of one at `far` from the origin."""
    if np.linalg.norm(near) >= np.linalg.norm(far):
        return False
    bearing = np.arctan2(far[1], far[0]) - np.arctan2(near[1], near[0])
    return abs(np.linalg.norm(near) * np.sin(bearing)) < near_half_m


def run(movers, camera_sees, duration_s: float, rng) -> list[tuple[float, np.ndarray, np.ndarray, TrackStatus]]:
    """Drive the stack at 10 Hz: `movers(t)` → [(centre, size)], the target first; `camera_sees(t, movers)` →
    the camera's fixes. Returns (t, true target, track, status) per tick once the track is confirmed."""
    tracker, gate = stack()
    out, target = [], None
    for k in range(int(round(duration_s * 10))):
        t = 0.1 * k
        m = movers(t)
        scan = sweep(t, m)
        meas = gate.measurement(camera_sees(t, m), target, scan, pose(t), T_BASE_LIDAR, t)
        target = tracker.update(t, meas, others=gate.others)
        gate.track_updated(target)
        if np.all(np.isfinite(target.position_world_m)):
            out.append((t, m[0][0], target.position_world_m[:2].copy(), target.status))
    return out


def test_the_nearest_candidate_is_taken_only_by_a_margin() -> None:
    assert nearest_unambiguous(np.array([0.9, 0.1]), 0.5) == 1
    assert nearest_unambiguous(np.array([0.3, 0.1]), 0.5) is None
    assert nearest_unambiguous(np.array([0.4]), 0.5) == 0 and nearest_unambiguous(np.array([]), 0.5) is None


def test_a_fresh_track_takes_the_box_at_its_prediction_and_holds_when_two_are_as_near() -> None:
    rng = np.random.default_rng(0)
    tr = TargetTracker.from_config(TR)
    for k in range(20):  # driving along +x at 0.8 m/s
        t = 0.1 * k
        s = tr.update(t, camera_fix(t, np.array([3.0 + 0.8 * t, 0.0]), YELLOW, rng))
    assert s.status is TrackStatus.VISIBLE
    t = 2.0
    here = np.array([3.0 + 0.8 * t, 0.0])
    target, twin = camera_fix(t, here, YELLOW, rng), camera_fix(t, here + [0.0, 0.9], YELLOW, rng)
    a = tr.associate(t, [twin, target])  # the look-alike first, with the same score
    assert a.index == 1 and not a.ambiguous
    a = tr.associate(t, [camera_fix(t, here + [0.0, 0.25], YELLOW, rng), camera_fix(t, here - [0.0, 0.25], YELLOW, rng)])
    assert a.index is None and a.ambiguous and len(a.in_gate) == 2
    # A box 2 m off lies outside the χ² gate of a fresh track; a stale track takes the nearest box.
    assert tr.associate(t, [camera_fix(t, here + [2.0, 0.0], YELLOW, rng)]).in_gate == ()
    ahead = np.array([3.0 + 0.8 * 4.0, 0.0])  # where it has driven on to, 2 s after the last fix
    far = [camera_fix(4.0, ahead + [0.0, 2.5], YELLOW, rng), camera_fix(4.0, ahead + [0.3, 0.0], YELLOW, rng)]
    assert tr.associate(4.0, far).index == 1


def test_the_look_alike_passing_within_1_m_does_not_take_the_track() -> None:
    """The target drives across the view 3.5 m ahead; the look-alike comes into view the other way 1.0 m
    nearer (between the A1 and the target) or 1.0 m farther, and they pass at 4.7 s. Both are boxed, the
    look-alike first; while one hides the other, the camera boxes only the nearer one."""
    for lane_x_m in (2.5, 4.5):
        rng = np.random.default_rng(1)

        def movers(t: float, lane_x_m=lane_x_m):
            return [(np.array([3.5, -2.5 + 0.8 * t]), HUSKY_M), (np.array([lane_x_m, 5.0 - 0.8 * t]), HUSKY_M)]

        def camera_sees(t: float, m, rng=rng):
            (tgt, _), (twin, _) = m
            boxes = []
            if in_view(twin) and not hidden_by(tgt, 0.35, twin):
                boxes.append(camera_fix(t, twin, YELLOW, rng, score=0.95))
            if in_view(tgt) and not hidden_by(twin, 0.35, tgt):
                boxes.append(camera_fix(t, tgt, YELLOW, rng, score=0.9))
            return boxes

        ticks = run(movers, camera_sees, 7.0, rng)
        assert len(ticks) >= 65
        for t, true, track, _ in ticks:
            twin = movers(t)[1][0]
            # Never the look-alike's (the identity switch: within 0.5 m of it rather than the target).
            assert np.linalg.norm(track - twin) > 0.5 and np.linalg.norm(track - true) < np.linalg.norm(track - twin)
            # And on the target: the fixes' noise and a few ticks coasting while it is hidden (0.16 m at most
            # over six noise seeds).
            assert np.linalg.norm(track - true) < 0.3, f"lane x = {lane_x_m} m, t = {t:.1f} s"
        assert ticks[-1][3] is TrackStatus.VISIBLE and np.linalg.norm(ticks[-1][2] - ticks[-1][1]) < 0.15


def test_a_person_crossing_between_the_a1_and_the_target_does_not_take_the_track() -> None:
    """A person walks at 1.2 m/s across the line of sight 0.5 m in front of the target (3.5 m ahead,
    driving slowly across), or brushing its near face; while the person hides it the camera has no box
    and the LiDAR sees them both, in one cluster when they touch."""
    for lane_x_m in (2.3, 2.9):
        rng = np.random.default_rng(2)

        def person_at(t: float, lane_x_m=lane_x_m) -> np.ndarray:
            return np.array([lane_x_m, 2.0 - 1.2 * t])

        def movers(t: float):
            return [(np.array([3.5, -0.5 + 0.3 * t]), HUSKY_M), (person_at(t), PERSON_M)]

        def camera_sees(t: float, m, rng=rng):
            (tgt, _), (person, _) = m
            return [] if hidden_by(person, 0.2, tgt) else [camera_fix(t, tgt, YELLOW, rng)]

        ticks = run(movers, camera_sees, 4.0, rng)
        assert len(ticks) >= 35
        for t, true, track, _ in ticks:
            # 0.18 m at most over four noise seeds.
            assert np.linalg.norm(track - true) < 0.3, f"lane x = {lane_x_m} m, t = {t:.1f} s"
            assert np.linalg.norm(track - true) < np.linalg.norm(track - person_at(t))


def test_a_box_unlike_the_tracks_colour_is_dropped_once_the_colour_is_learnt() -> None:
    yellow = colour_histogram(YELLOW, np.array([0, 0, 60, 40]))
    shirt = colour_histogram(SHIRT, np.array([0, 0, 60, 40]))
    assert similarity(yellow, yellow) > 0.99 and similarity(yellow, shirt) < TR.appearance_min_similarity
    model = AppearanceModel(TR.appearance_rate, TR.appearance_learn_fixes)
    assert model.similarity(shirt) == 1.0  # nothing learnt yet: no box is dropped
    for _ in range(TR.appearance_learn_fixes):
        model.update(yellow)
    assert model.ready and model.similarity(shirt) < TR.appearance_min_similarity
    # Through the gate: a person boxed in place of the target (in the gate, in front) gives no camera fix.
    rng = np.random.default_rng(3)
    tracker, gate = stack()
    target = None
    for k in range(15):
        t = 0.1 * k
        target = tracker.update(t, gate.measurement([camera_fix(t, np.array([3.0, 0.0]), YELLOW, rng)], target,
                                                     None, pose(t), T_BASE_LIDAR, t))
        gate.track_updated(target)
    assert gate.appearance.ready
    person = camera_fix(1.5, np.array([3.1, 0.1]), SHIRT, rng)
    assert gate.measurement([person], target, None, pose(1.5), T_BASE_LIDAR, 1.5) is None
    assert gate.appearance_rejections == 1


def test_a_look_alike_farther_than_the_hidden_target_can_have_gone_does_not_take_the_track() -> None:
    """The target drives behind a wall for 1.8 s (no box, no LiDAR return) while the look-alike drives
    in view 4 m away: the track coasts PREDICTED, then takes the target back where it comes out."""
    rng = np.random.default_rng(4)

    def target_at(t: float) -> np.ndarray:
        return np.array([3.5, -2.5 + 0.8 * t])

    def twin_at(t: float) -> np.ndarray:
        return np.array([5.5, 1.0 + 0.3 * t])

    def hidden(t: float) -> bool:
        return 1.5 <= t < 3.3

    def movers(t: float):
        return ([] if hidden(t) else [(target_at(t), HUSKY_M)]) + [(twin_at(t), HUSKY_M)]

    def camera_sees(t: float, m, rng=rng):  # the look-alike (last) scores higher
        return [camera_fix(t, c, YELLOW, rng, score=0.95 if k == len(m) - 1 else 0.9)
                for k, (c, _) in enumerate(m) if in_view(c)]

    tracker, gate = stack()
    target, switched, statuses = None, [], []
    for k in range(50):
        t = 0.1 * k
        m = movers(t)
        meas = gate.measurement(camera_sees(t, m), target, sweep(t, m), pose(t), T_BASE_LIDAR, t)
        target = tracker.update(t, meas)
        gate.track_updated(target)
        if np.all(np.isfinite(target.position_world_m)):
            switched.append(float(np.linalg.norm(target.position_world_m[:2] - twin_at(t))) < 1.0)
            statuses.append((t, target.status))
    assert not any(switched)
    assert any(s is TrackStatus.PREDICTED for t, s in statuses if hidden(t))
    assert gate.unreachable_boxes > 0  # the look-alike's boxes while the target was hidden
    assert statuses[-1][1] is TrackStatus.VISIBLE
    assert np.linalg.norm(target.position_world_m[:2] - target_at(4.9)) < 0.3


def hide_and_reappear(hidden_s: float, rivals: bool) -> tuple[list[bool], list[tuple[float, float, TrackStatus]]]:
    """The target drives in view beside a look-alike parked 3.5 m away, then is hidden from the camera
    and the LiDAR for `hidden_s` and comes out where it drove on. Returns, per tick once confirmed,
    whether the track is on the look-alike, and (t, distance to the target, status)."""
    rng = np.random.default_rng(5)
    twin = np.array([4.0, -2.0])

    def target_at(t: float) -> np.ndarray:
        return np.array([3.0 + 0.5 * t, 1.5])

    def hidden(t: float) -> bool:
        return 2.0 <= t < 2.0 + hidden_s

    tracker, gate = stack()
    if not rivals:
        tracker.rival_forget_s = 0.0
    target, on_twin, ticks = None, [], []
    for k in range(int(round((4.0 + hidden_s) * 10))):
        t = 0.1 * k
        m = ([] if hidden(t) else [(target_at(t), HUSKY_M)]) + [(twin, HUSKY_M)]
        scan = sweep(t, m)
        if gate.searching(target, t):
            gate.search(scan, pose(t), T_BASE_LIDAR, target)
        boxes = [camera_fix(t, c, YELLOW, rng, score=0.95 if k == len(m) - 1 else 0.9) for k, (c, _) in enumerate(m)]
        meas = gate.measurement(boxes, target, scan, pose(t), T_BASE_LIDAR, t)
        target = tracker.update(t, meas, others=gate.others)
        gate.track_updated(target)
        if np.all(np.isfinite(target.position_world_m)):
            on_twin.append(float(np.linalg.norm(target.position_world_m[:2] - twin)) < 0.5)
            ticks.append((t, float(np.linalg.norm(target.position_world_m[:2] - target_at(t))), target.status))
    return on_twin, ticks


def test_a_look_alike_seen_beside_the_target_stays_a_rival_while_the_target_is_hidden() -> None:
    """Hidden 2.5 s (PREDICTED, the look-alike within reach) or 4.5 s (LOST): the look-alike, boxed in
    the same frames as the target before, is a rival, so its boxes and LiDAR returns never feed the
    track; the target is taken back within 0.3 s of coming out, and tracked to 0.3 m after."""
    for hidden_s in (2.5, 4.5):
        on_twin, ticks = hide_and_reappear(hidden_s, rivals=True)
        assert not any(on_twin), f"hidden {hidden_s} s"
        back = [(t, d) for t, d, s in ticks if t >= 2.3 + hidden_s]
        assert back and all(d < 0.3 for _, d in back), f"hidden {hidden_s} s: {back[:5]}"
        # Without rivals, the same scene hands the track to the look-alike: what the rivals prevent.
        on_twin_without, _ = hide_and_reappear(hidden_s, rivals=False)
        assert any(on_twin_without), f"hidden {hidden_s} s"


def test_a_rival_closing_on_the_hidden_target_keeps_its_own_boxes() -> None:
    """The target waits at (4, 0), boxed beside the look-alike that drives up to 0.6 m from it; then only
    the look-alike is boxed, inside the coasting track's gate: nearer its own filter, it feeds that."""
    def drive(rivals: bool) -> float:
        rng = np.random.default_rng(6)
        tracker = TargetTracker.from_config(TR)
        if not rivals:
            tracker.rival_forget_s = 0.0
        here = np.array([4.0, 0.0])
        worst = 0.0
        for k in range(40):
            t = 0.1 * k
            twin = np.array([4.0, min(-0.6, -3.0 + 0.8 * t)])
            twin_box = camera_fix(t, twin, YELLOW, rng)
            if t < 2.0:  # both boxed; the look-alike 1.4 m or more away
                s = tracker.update(t, camera_fix(t, here, YELLOW, rng), others=[twin_box])
            else:
                s = tracker.update(t, twin_box)
            if t >= 1.0:
                worst = max(worst, float(np.linalg.norm(s.position_world_m[:2] - here)))
        return worst

    assert drive(rivals=True) < 0.3
    assert drive(rivals=False) > 0.3  # without the rival the look-alike's boxes pull the track


def test_a_box_between_the_target_and_a_rival_goes_to_the_nearer_so_the_rival_never_takes_the_target() -> None:
    """Boxes 8-10 m away (0.2 m noise). The look-alike drives beside the target 1.3 m away and is boxed
    with it from 1.5 s: a rival. At 2 s it passes behind the target for 0.5 s, and that first frame boxes
    a blend of the two, 0.55 m from the target: nearer the track in χ², it must not drag the rival onto
    the target. Then the target goes unboxed for 0.5 s while the look-alike is boxed: its boxes are the
    rival's, and the track coasts on the target and takes it back."""
    def drive(rivals: bool) -> tuple[float, float]:
        rng = np.random.default_rng(8)
        tracker, gate = stack()
        if not rivals:
            tracker.rival_forget_s = 0.0
        target, worst, nearest_twin = None, 0.0, np.inf
        for k in range(50):
            t = 0.1 * k
            here, twin = np.array([3.0 + 0.6 * t, 1.0]), np.array([3.0 + 0.6 * t, -0.3])
            boxes = [] if 3.0 <= t < 3.5 else [camera_fix(t, here, YELLOW, rng, sigma_m=0.2)]
            if 1.45 <= t < 1.95 or t >= 2.45:
                boxes.append(camera_fix(t, twin, YELLOW, rng, sigma_m=0.2))
            if abs(t - 2.0) < 1e-9:
                boxes.append(camera_fix(t, here + np.array([0.0, -0.55]), YELLOW, rng, sigma_m=0.2))
            meas = gate.measurement(boxes, target, None, pose(t), T_BASE_LIDAR, t)
            target = tracker.update(t, meas, others=gate.others)
            gate.track_updated(target)
            if t >= 1.0:
                worst = max(worst, float(np.linalg.norm(target.position_world_m[:2] - here)))
                nearest_twin = min(nearest_twin, float(np.linalg.norm(target.position_world_m[:2] - twin)))
        return worst, nearest_twin

    worst, nearest_twin = drive(rivals=True)
    assert worst < 0.4 and nearest_twin > 0.8, (worst, nearest_twin)
    assert drive(rivals=False)[1] < 0.5  # without rivals the look-alike's boxes take the coasting track
