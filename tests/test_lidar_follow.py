"""The LiDAR follower against synthetic sweeps: it finds a box-sized object near the track's
prediction, ignores the mapped static world and objects outside its gate, and never
answers without a prediction."""

import numpy as np
import pytest

from msotq.config import MsotqConfig
from msotq.perception.lidar_follow import LidarTargetFollower
from msotq.types import LidarScan, LidarSpec, PoseEstimate, TargetState, TrackStatus

CFG = MsotqConfig()
VLP16 = LidarSpec(16, 30.0)  # the simulated LiDAR's rings (`sim.lidar`)
BASE_Z = 0.30  # the base above the floor; the world's floor is at 0 here


def follower(cfg: MsotqConfig = CFG) -> LidarTargetFollower:
    return LidarTargetFollower.from_config(cfg.perception, VLP16)


def pose() -> PoseEstimate:
    T = np.eye(4)
    T[2, 3] = BASE_Z
    return PoseEstimate(0.0, T, np.eye(6) * 1e-6)


def box_faces(cx: float, cy: float, length: float = 1.01, width: float = 0.69, height: float = 0.39,
              step: float = 0.05) -> np.ndarray:
    """Points on the side faces of an axis-aligned box standing on the floor that a sensor at
    the origin sees (those facing it)."""
    z = np.arange(0.02, height, step)
    xs = np.arange(cx - length / 2, cx + length / 2, step)
    ys = np.arange(cy - width / 2, cy + width / 2, step)
    faces = []
    if abs(cy) > width / 2:  # the face nearer the sensor across y
        faces.append(np.c_[xs, np.full_like(xs, cy - np.sign(cy) * width / 2)])
    if abs(cx) > length / 2:
        faces.append(np.c_[np.full_like(ys, cx - np.sign(cx) * length / 2), ys])
    xy = np.vstack(faces)
    return np.vstack([np.c_[xy, np.full(len(xy), zz)] for zz in z])


def scan_of(points_world: np.ndarray) -> LidarScan:
    """A sweep with the LiDAR at the base (T_base_lidar = I) and the floor hits around."""
    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(-5, 5, (400, 2)), np.zeros(400)]
    pts = np.vstack([points_world, floor]) - [0.0, 0.0, BASE_Z]
    n = len(pts)
    return LidarScan(0.0, pts, np.zeros(n), np.zeros(n), np.zeros(n))


def track_at(x: float, y: float, vx: float = 0.0) -> TargetState:
    p = np.array([x, y, 0.2])
    return TargetState(0.0, TrackStatus.PREDICTED, p, np.array([vx, 0.0, 0.0]), np.eye(6) * 0.01, -0.5, p)


def test_finds_the_target_beside_the_robot_near_the_prediction() -> None:
    f = follower(CFG)
    # The Husky 2.5 m to the robot's left (out of the camera's view), the track 0.3 m off.
    m = f.process(scan_of(box_faces(0.0, 2.5)), pose(), np.eye(4), track_at(0.3, 2.4), 0.0)
    assert m is not None and m.source == "lidar track"
    # The LiDAR sees the near face (y = 2.155); the surface offset puts the centre back
    # within 0.15 m of the true one (the offset is a median over headings).
    assert np.hypot(m.position_world_m[0] - 0.0, m.position_world_m[1] - 2.5) < 0.15
    assert m.position_world_m[2] == pytest.approx(CFG.perception.target.target_height_m / 2)


def test_static_and_far_objects_are_not_the_target() -> None:
    f = follower(CFG)
    block = box_faces(0.0, 2.5, 0.8, 0.8, 0.8)
    # The same object, but the map holds it occupied: nothing moving there.
    assert f.process(scan_of(block), pose(), np.eye(4), track_at(0.0, 2.5), 0.0,
                     is_static=lambda p: np.ones(len(p), bool)) is None
    # An object 1.5 m from the prediction is outside the gate.
    assert f.process(scan_of(box_faces(0.0, 2.5)), pose(), np.eye(4), track_at(1.6, 2.5), 0.0) is None
    # A wall across the gate is larger than the target: no fix (and a mapped one would be dropped anyway).
    xs = np.arange(-3.0, 3.0, 0.05)
    wall = np.vstack([np.c_[xs, np.full_like(xs, 2.5), np.full_like(xs, z)] for z in np.arange(0.1, 0.6, 0.05)])
    assert f.process(scan_of(wall), pose(), np.eye(4), track_at(0.0, 2.5), 0.0) is None


def test_a_fix_is_the_centre_of_the_whole_object_that_the_gate_touches() -> None:
    """A prediction that lags the target by 1.2 m along its length reaches only the Husky's
    trailing end (its near face from x = 0.33 to 0.5 inside the 0.9 m gate). A fix at that
    end's median would sit 0.4 m behind the Husky and drag the track further back each sweep;
    the fix is the centre of the whole object the gate touches instead."""
    f = follower(CFG)
    husky = box_faces(0.0, 2.5)
    lagging = track_at(1.2, 2.3)
    in_gate = np.hypot(husky[:, 0] - 1.2, husky[:, 1] - 2.3) <= CFG.perception.lidar_follow.gate_radius_m
    assert np.median(husky[in_gate, 0]) > 0.35  # what a fix from the gate alone would centre on
    m = f.process(scan_of(husky), pose(), np.eye(4), lagging, 0.0)
    assert m is not None and np.hypot(m.position_world_m[0] - 0.0, m.position_world_m[1] - 2.5) < 0.15
    # An object that as a whole is larger than the target (the Husky against an unmapped low
    # wall that carries on beyond the gate): its part in the gate still gives the fix, as
    # before, lag and all; the whole would fail the size check.
    xs = np.arange(0.55, 3.0, 0.05)
    wall = np.vstack([np.c_[xs, np.full_like(xs, 2.155), np.full_like(xs, z)] for z in np.arange(0.02, 0.39, 0.05)])
    behind = track_at(-1.2, 2.3)
    m = f.process(scan_of(np.vstack([husky, wall])), pose(), np.eye(4), behind, 0.0)
    assert m is not None and -0.6 < m.position_world_m[0] < -0.2


def test_the_fringe_of_a_mapped_wall_is_not_the_target() -> None:
    """A track stopped at a wall's end: the wall's face, read 0.1 m off the cells the map holds
    for it, is not in the map, and the track's own exclusion zone keeps it out. Points
    within a cell of mapped ones are the mapped object's; a Husky 0.5 m
    from the same wall still gives its fix."""
    f = follower(CFG)
    zs = np.arange(0.12, 0.40, 0.05)  # the rings low enough to pass the height checks

    def slab(x: float, y0: float = 1.5, y1: float = 3.0) -> np.ndarray:
        ys = np.arange(y0, y1, 0.05)
        return np.vstack([np.c_[np.full_like(ys, x), ys, np.full_like(ys, z)] for z in zs])

    # Mapped from x = 0.4; of its face at x = 0.3 the 0.5 m near the track reads unmapped.
    fringe = slab(0.30, 1.95, 2.45)
    wall = np.vstack([fringe, slab(0.45), slab(0.55)])

    def mapped(p: np.ndarray) -> np.ndarray:
        return (p[:, 0] >= 0.4) & (p[:, 0] <= 0.6) & (p[:, 1] >= 1.5)

    at_wall = track_at(0.2, 2.2)
    assert f.process(scan_of(fringe), pose(), np.eye(4), at_wall, 0.0) is not None  # by itself it would do
    assert f.process(scan_of(wall), pose(), np.eye(4), at_wall, 0.0, is_static=mapped) is None
    husky = box_faces(-0.9, 2.2, length=0.69, width=1.01)  # its near faces 0.5 m west of the wall's face
    m = f.process(scan_of(np.vstack([wall, husky])), pose(), np.eye(4), track_at(-0.8, 2.2), 0.0, is_static=mapped)
    assert m is not None and np.hypot(m.position_world_m[0] + 0.9, m.position_world_m[1] - 2.2) < 0.3  # seen corner-on


def test_the_lower_face_of_a_block_the_map_holds_only_above_the_target_is_not_the_target() -> None:
    """The track's exclusion zone keeps a block's face out of the map up to the target's
    height plus a margin (`mission.target_map_exclusion_top_margin_m`), and the map holds the
    block above it. A sweep that hits only the face's low part there, the Husky hidden behind
    the block, must give no fix (docs/decisions/perception-static-columns.md): such points
    stand under a mapped cell above the target's height, so they are the block's."""
    zs = np.arange(0.12, 0.40, 0.05)
    ys = np.arange(2.0, 2.6, 0.05)
    face = np.vstack([np.c_[np.full_like(ys, 0.6), ys, np.full_like(ys, z)] for z in zs])

    def mapped_above(p: np.ndarray) -> np.ndarray:  # the block's cells from 0.6 m up
        return (p[:, 0] >= 0.6) & (p[:, 0] <= 1.4) & (p[:, 1] >= 2.0) & (p[:, 1] <= 2.8) & (p[:, 2] >= 0.6)

    off = CFG.model_copy(update={"perception": CFG.perception.model_copy(update={
        "lidar_follow": CFG.perception.lidar_follow.model_copy(update={"static_columns": False})})})
    track = track_at(0.3, 2.3)
    assert follower(off).process(scan_of(face), pose(), np.eye(4), track, 0.0,
                                                        is_static=mapped_above) is not None
    f = follower(CFG)
    assert f.process(scan_of(face), pose(), np.eye(4), track, 0.0, is_static=mapped_above) is None
    # The Husky in the open beside it still gives its fix: nothing is mapped over it.
    husky = box_faces(-0.9, 2.3, length=0.69, width=1.01)  # its near faces 0.8 m west of the block's
    m = f.process(scan_of(np.vstack([face, husky])), pose(), np.eye(4), track_at(-0.8, 2.3), 0.0,
                  is_static=mapped_above)
    assert m is not None and np.hypot(m.position_world_m[0] + 0.9, m.position_world_m[1] - 2.3) < 0.3  # corner-on


def test_an_object_lower_than_the_targets_top_band_is_not_the_target_where_a_ring_must_hit_it() -> None:
    """Nothing hides the top of a Husky the LiDAR sees, and where its top band (from
    `min_top_fraction` of its 0.41 m up) spans the 2° between rings, a ring hits it: a
    Husky-sized object 0.2 m tall at 2.5 m is something else (the lower face of an unmapped
    block gave such a fix, 0.19-0.21 m up). At 12 m the band spans 0.8°, all rings may pass
    over it, and the object is not turned down for its height."""
    low = {"length": 1.01, "width": 0.69, "height": 0.22}  # its points reach 0.17 m
    f = follower(CFG)
    assert f.process(scan_of(box_faces(0.0, 2.5, **low)), pose(), np.eye(4), track_at(0.0, 2.5), 0.0) is None
    assert f.process(scan_of(box_faces(0.0, 12.0, **low)), pose(), np.eye(4), track_at(0.0, 12.0), 0.0) is not None
    cfg = CFG.model_copy(update={"perception": CFG.perception.model_copy(update={
        "lidar_follow": CFG.perception.lidar_follow.model_copy(update={"min_top_fraction": None})})})
    assert follower(cfg).process(scan_of(box_faces(0.0, 2.5, **low)), pose(), np.eye(4),
                                                        track_at(0.0, 2.5), 0.0) is not None


def test_the_prediction_is_carried_to_the_scan_time_and_needs_a_position() -> None:
    f = follower(CFG)
    # The state is 1 s old and moving +x at 2 m/s: the gate is around x = 1, where the box is,
    # and the state's own position is 1.5 m from the box's nearest point.
    old = track_at(-1.0, 2.5, vx=2.0)
    assert f.process(scan_of(box_faces(1.0, 2.5)), pose(), np.eye(4), old, 1.0) is not None
    assert f.process(scan_of(box_faces(1.0, 2.5)), pose(), np.eye(4), old, 0.0) is None
    never = TargetState(0.0, TrackStatus.LOST, np.full(3, np.nan), np.zeros(3), np.eye(6), np.nan, np.full(3, np.nan))
    assert f.process(scan_of(box_faces(0.0, 2.5)), pose(), np.eye(4), never, 0.0) is None


def test_an_unmapped_object_taller_than_the_target_is_not_the_target() -> None:
    """A 0.69 m block near the prediction that the map does not hold (the map keeps points near
    the track out, so a track that has slid onto a block leaves it unmapped): no fix, or the
    track would feed on the block. The Husky-sized box is still found."""
    f = follower(CFG)
    block = box_faces(0.0, 2.5, 0.88, 1.44, 0.69)
    assert f.process(scan_of(block), pose(), np.eye(4), track_at(0.0, 2.5), 0.0) is None
    assert f.process(scan_of(box_faces(0.0, 2.5)), pose(), np.eye(4), track_at(0.0, 2.5), 0.0) is not None
    # The check can be switched off (`perception.target.max_height_margin_m: null`).
    cfg = CFG.model_copy(update={"perception": CFG.perception.model_copy(update={
        "target": CFG.perception.target.model_copy(update={"max_height_margin_m": None})})})
    assert follower(cfg).process(scan_of(block), pose(), np.eye(4), track_at(0.0, 2.5), 0.0) \
        is not None


def lost_at(x: float, y: float, seen_s_ago: float = 3.0, seen_xy: tuple[float, float] | None = None) -> TargetState:
    """A track LOST at (x, y), last seen at `seen_xy` (there, by default: a target at rest)
    `seen_s_ago` before the sweep; a track goes LOST 3 s after its last fix
    (`tracker.lost_after_s`), when the search reaches 0.9 + 3 * 1.0 = 3.9 m."""
    p = np.array([x, y, 0.2])
    seen = p if seen_xy is None else np.array([*seen_xy, 0.2])
    return TargetState(0.0, TrackStatus.LOST, p, np.zeros(3), np.eye(6) * 0.01, -seen_s_ago, seen)


def test_the_search_finds_a_lost_target_that_drove_on_past_the_gate() -> None:
    """The track was lost at (0, 2.5) behind a block; the Husky has driven on 2.2 m, far outside
    the follower's 0.9 m gate. The search finds it there, past the mapped block nearer the
    place it was lost, and its fix is as good as the follower's."""
    f = follower(CFG)
    husky = box_faces(2.0, 3.5)
    block = box_faces(-0.5, 2.8, 0.6, 0.6, 0.9)
    scan = scan_of(np.vstack([husky, block]))

    def mapped(p: np.ndarray) -> np.ndarray:  # the block's cells
        return np.hypot(p[:, 0] + 0.5, p[:, 1] - 2.8) < 0.6

    assert f.process(scan, pose(), np.eye(4), lost_at(0.0, 2.5), 0.0, mapped) is None
    m = f.search(scan, pose(), np.eye(4), lost_at(0.0, 2.5), 0.0, mapped)
    assert m is not None and m.source == "lidar search"
    # Seen at 34° two faces show, and their median leans to the corner: within the fix's own
    # 0.2 m per axis (sigma_m), as the follower's would be.
    assert np.hypot(m.position_world_m[0] - 2.0, m.position_world_m[1] - 3.5) < 0.3
    # Of two target-shaped objects, the one nearer where the track was lost.
    other = box_faces(-2.5, 4.0)
    m2 = f.search(scan_of(np.vstack([husky, other])), pose(), np.eye(4), lost_at(-1.5, 3.5), 0.0)
    assert m2 is not None and np.hypot(m2.position_world_m[0] + 2.5, m2.position_world_m[1] - 4.0) < 0.3


def test_the_search_takes_nothing_of_the_world_for_the_target() -> None:
    """Unmapped, the world's lowest block (0.5 m: its top reads above 0.41 + 0.03 m) and a wall
    are no fix; nor is a target-sized object the map held before this sweep (it is the world);
    nor one beyond the search radius or the range, nor any without a place it was lost."""
    f = follower(CFG)
    lost = lost_at(0.0, 2.5)
    assert f.search(scan_of(box_faces(1.0, 3.0, 0.8, 0.8, 0.5)), pose(), np.eye(4), lost, 0.0) is None
    xs = np.arange(-3.0, 3.0, 0.05)
    wall = np.vstack([np.c_[xs, np.full_like(xs, 3.5), np.full_like(xs, z)] for z in np.arange(0.1, 1.5, 0.05)])
    assert f.search(scan_of(wall), pose(), np.eye(4), lost, 0.0) is None
    husky = scan_of(box_faces(1.0, 3.0))
    assert f.search(husky, pose(), np.eye(4), lost, 0.0) is not None
    assert f.search(husky, pose(), np.eye(4), lost, 0.0, is_static=lambda p: np.ones(len(p), bool)) is None
    # 3.7 m from the sensor but 4.3 m from where the track was lost and seen; then 1 m from where lost
    # but its near face 5.2 m from the sensor, and 0.35 m nearer, found.
    assert f.search(scan_of(box_faces(-4.2, 0.0)), pose(), np.eye(4), lost, 0.0) is None
    assert f.search(scan_of(box_faces(0.0, 5.5)), pose(), np.eye(4), lost_at(0.0, 4.5), 0.0) is None
    assert f.search(scan_of(box_faces(0.0, 5.15)), pose(), np.eye(4), lost_at(0.0, 4.5), 0.0) is not None
    never = TargetState(0.0, TrackStatus.LOST, np.full(3, np.nan), np.zeros(3), np.eye(6), np.nan, np.full(3, np.nan))
    assert f.search(husky, pose(), np.eye(4), never, 0.0) is None


def test_the_search_looks_where_the_target_can_be_since_it_was_last_seen() -> None:
    """A LOST track carried 4.6-6.3 m off the Husky, 1.8-3.7 m from where it was last seen: the
    search looks within reach of the last seen position, 0.9 m plus 1 m/s (the Husky's top speed)
    per second since, at most `search_radius_m` (8 m); the candidate nearest where the track was
    lost still wins."""
    f = follower(CFG)
    husky = scan_of(box_faces(1.5, 3.5))  # its near faces 1.2-2.1 m from where it was seen
    carried_off = lost_at(-4.0, -1.0, seen_s_ago=3.5, seen_xy=(0.0, 2.5))
    m = f.search(husky, pose(), np.eye(4), carried_off, 0.0)
    assert m is not None and np.hypot(m.position_world_m[0] - 1.5, m.position_world_m[1] - 3.5) < 0.3
    # The reach grows with the time since: 1.9 m a second after the last fix does not take in
    # a Husky whose near faces lie 2.5-3.5 m off; two seconds later, 3.9 m, it does.
    far = scan_of(box_faces(3.0, 2.5))
    seen_1s = lost_at(0.0, 2.5, seen_s_ago=1.0)
    assert f.search(far, pose(), np.eye(4), seen_1s, 0.0) is None
    assert f.search(far, pose(), np.eye(4), seen_1s, 2.0) is not None
    # Never more than `search_radius_m`: its near face 8.5 m from where it was seen 20 s ago,
    # the Husky is out of reach unless the cap is raised.
    long_gone = lost_at(-6.0, 0.0, seen_s_ago=20.0)
    assert f.search(scan_of(box_faces(3.0, 0.0)), pose(), np.eye(4), long_gone, 0.0) is None
    cfg = CFG.model_copy(update={"perception": CFG.perception.model_copy(update={
        "lidar_follow": CFG.perception.lidar_follow.model_copy(update={"search_radius_m": 10.0})})})
    wider = follower(cfg)
    assert wider.search(scan_of(box_faces(3.0, 0.0)), pose(), np.eye(4), long_gone, 0.0) is not None


def cast(boxes: list[tuple[float, float, float, float, float]], az_step_deg: float = 360.0 / 1024,
         az_span_deg: float = 15.0, heights: tuple[float, ...] = (0.15, 0.25, 0.35)) -> np.ndarray:
    """The first hits of level rays from the origin, one every `az_step_deg` (the sweep's 1024
    steps) at each height, on axis-aligned boxes (cx, cy, length, width, height) standing on
    the floor: what a sweep sees of them, a nearer box hiding what lies behind it."""
    hits = []
    for az in np.deg2rad(np.arange(-az_span_deg, az_span_deg, az_step_deg)):
        d = np.array([np.cos(az), np.sin(az)])
        for z in heights:
            best = np.inf
            for cx, cy, lx, ly, hz in boxes:
                if z > hz:
                    continue
                lo, hi = np.array([cx - lx / 2, cy - ly / 2]), np.array([cx + lx / 2, cy + ly / 2])
                with np.errstate(divide="ignore"):
                    t1, t2 = lo / d, hi / d
                t_near, t_far = np.max(np.minimum(t1, t2)), np.min(np.maximum(t1, t2))
                if t_near <= t_far and t_near > 0:
                    best = min(best, t_near)
            if np.isfinite(best):
                hits.append([best * d[0], best * d[1], z])
    return np.array(hits)


HUSKY_AHEAD = (5.0, 0.0, 1.01, 0.69, 0.39)  # 5 m ahead, driving away along +x
BACK_WALL = (10.0, 0.0, 0.2, 8.0, 1.5)
CFG_NO_ANCHOR = CFG.model_copy(update={"perception": CFG.perception.model_copy(update={
    "lidar_follow": CFG.perception.lidar_follow.model_copy(update={"occlusion_anchor": False})})})


def driving_away(vx: float = 0.7) -> TargetState:
    p = np.array([5.0, 0.0, 0.2])
    return TargetState(0.0, TrackStatus.VISIBLE, p, np.array([vx, 0.0, 0.0]), np.eye(6) * 0.01, 0.0, p)


def test_a_target_half_hidden_by_a_nearer_block_is_anchored_on_its_free_edge() -> None:
    """The Husky drives off 4-5 m ahead behind a block's corner, its visible part's median slides
    0.4-0.5 m across the ray, and the fixes bend the track's velocity. Here a block 2 m nearer hides the Husky's left half: the plain median
    lies 0.2 m right of its centre; anchored on the free right edge (its width at the track's
    heading, along the ray: 0.69 m), the fix is within the beams' spacing (0.35° at 4.5 m,
    3 cm) of it, plus a centimetre."""
    block = (3.0, 0.3, 0.6, 0.6, 0.8)  # its right side at y = 0: hides bearings above 0°
    scan = scan_of(cast([HUSKY_AHEAD, block, BACK_WALL]))
    plain = follower(CFG_NO_ANCHOR).process(scan, pose(), np.eye(4), driving_away(), 0.0)
    anchored = follower(CFG).process(scan, pose(), np.eye(4), driving_away(), 0.0)
    assert plain is not None and anchored is not None
    assert plain.position_world_m[1] < -0.15
    assert abs(anchored.position_world_m[1]) < 0.04
    # Along the ray nothing changes: the shift is square to the median's ray, which is 2-3°
    # off the x axis here, so x moves by about a centimetre.
    assert anchored.position_world_m[0] == pytest.approx(plain.position_world_m[0], abs=0.02)
    # The same with the block on the other side.
    mirrored = (3.0, -0.3, 0.6, 0.6, 0.8)
    m = follower(CFG).process(scan_of(cast([HUSKY_AHEAD, mirrored, BACK_WALL])), pose(),
                                                     np.eye(4), driving_away(), 0.0)
    assert m is not None and abs(m.position_world_m[1]) < 0.04


def test_an_unhidden_target_gets_the_plain_median_and_a_hidden_one_without_heading_a_wider_sigma() -> None:
    f = follower(CFG)
    plain = follower(CFG_NO_ANCHOR)
    # In plain view, both edges free against the far wall: the fix is the median's, sigma and all.
    scan = scan_of(cast([HUSKY_AHEAD, BACK_WALL]))
    a, b = f.process(scan, pose(), np.eye(4), driving_away(), 0.0), plain.process(scan, pose(), np.eye(4), driving_away(), 0.0)
    assert a is not None and b is not None
    np.testing.assert_allclose(a.position_world_m, b.position_world_m)
    np.testing.assert_allclose(a.covariance, b.covariance)
    # A standing target (no heading to take its width at) half hidden: the median stays, and
    # the sigma across the ray (y here) grows to half the width that may be missing.
    scan = scan_of(cast([HUSKY_AHEAD, (3.0, 0.3, 0.6, 0.6, 0.8), BACK_WALL]))
    a, b = f.process(scan, pose(), np.eye(4), driving_away(0.0), 0.0), plain.process(scan, pose(), np.eye(4), driving_away(0.0), 0.0)
    assert a is not None and b is not None
    np.testing.assert_allclose(a.position_world_m, b.position_world_m)
    assert a.covariance[1, 1] > 4.0 * b.covariance[1, 1]
    # (along it, x, nearly none of it: the median's ray is 2-3° off the x axis)
    assert a.covariance[0, 0] == pytest.approx(b.covariance[0, 0], rel=0.02)
    # Hidden at both edges (a block on either side): no edge to anchor on, the sigma grows.
    scan = scan_of(cast([HUSKY_AHEAD, (3.0, 0.36, 0.6, 0.6, 0.8), (3.0, -0.36, 0.6, 0.6, 0.8), BACK_WALL]))
    a = f.process(scan, pose(), np.eye(4), driving_away(), 0.0)
    assert a is not None and a.covariance[1, 1] > 4.0 * CFG.perception.lidar_follow.sigma_m**2


def test_two_husky_sized_objects_side_by_side_give_the_one_at_the_prediction_or_none() -> None:
    """The look-alike 0.14 m beside the target: one cluster at the map's cell, two at half of it. The
    fix is the object at the prediction; with the prediction between them, none (the track coasts)."""
    f = follower(CFG)
    target, twin = box_faces(0.0, 2.5), box_faces(1.15, 2.5)
    both = scan_of(np.vstack([target, twin]))
    for obj, track in ((target, track_at(0.05, 2.45)), (twin, track_at(1.1, 2.45))):
        alone = f.process(scan_of(obj), pose(), np.eye(4), track, 0.0)
        m = f.process(both, pose(), np.eye(4), track, 0.0)
        assert m is not None and np.allclose(m.position_world_m, alone.position_world_m)  # as if alone
    assert f.process(both, pose(), np.eye(4), track_at(0.575, 2.5), 0.0) is None
