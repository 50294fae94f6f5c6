"""Planner scenarios on synthetic occupancy maps built by ray insertion into the OctoMap.

The maps are made by scanning box worlds from known sensor positions (a test fixture that
isolates the planner from SLAM). Collision checks of the chosen trajectory use the true
boxes: that is evaluation against ground truth, allowed in a test.
"""

from __future__ import annotations

import numpy as np
import pytest

from msotq.config.planning import PlanningConfig
from msotq.planning.occupancy import BLOCKED, TRAV_UNKNOWN, TRAVERSABLE, OccupancyMap, TraversabilityGrid
from msotq.planning.modes.track import approach_speed_cap
from msotq.planning.peacock import to_world
from msotq.planning.planner import Planner, PlannerMode
from msotq.planning.scoring import distance_matrix, score_matrix, select
from msotq.planning.synthetic import BoxWorld, box_at, map_world, wall
from msotq.types import PoseEstimate, TargetState, TrackStatus, VelocityCommand

CFG = PlanningConfig()
RADIUS = CFG.scoring.robot_radius_m
A = 8.0  # half-size of the test arenas
SENSOR_Z = 0.35


def box_world(*extra: np.ndarray) -> BoxWorld:
    return BoxWorld(np.array([wall(-A, -A, A, -A), wall(-A, A, A, A), wall(-A, -A, -A, A), wall(A, -A, A, A), *extra]))


def build_map(world: BoxWorld, origins_xy: list[tuple[float, float]]) -> OccupancyMap:
    occ = OccupancyMap.from_config(CFG.occupancy)
    map_world(occ, world, np.array([[x, y, SENSOR_Z] for x, y in origins_xy]), azimuth_steps=540)
    return occ


def pose_at(x: float, y: float, yaw: float, t: float = 0.0) -> PoseEstimate:
    T = np.eye(4)
    T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    T[:2, 3] = (x, y)
    return PoseEstimate(t, T)


def target_at(x: float, y: float, status: TrackStatus = TrackStatus.VISIBLE, t: float = 0.0) -> TargetState:
    p = np.array([x, y, 0.3])
    return TargetState(t, status, p, np.zeros(3), np.eye(6), t, p)


def clear_of_boxes(xy: np.ndarray, world: BoxWorld, radius_m: float) -> bool:
    """True if every point is at least radius from every box (in the plane)."""
    b = world.boxes_m
    dx = np.maximum(0.0, np.maximum(b[None, :, 0] - xy[:, None, 0], xy[:, None, 0] - b[None, :, 3]))
    dy = np.maximum(0.0, np.maximum(b[None, :, 1] - xy[:, None, 1], xy[:, None, 1] - b[None, :, 4]))
    return bool(np.all(np.hypot(dx, dy) >= radius_m))


def check_track(world: BoxWorld, occ: OccupancyMap, pose: PoseEstimate, target: TargetState):
    planner = Planner.from_config(CFG, occ)
    res = planner.plan(pose, target)
    assert res.mode == PlannerMode.TRACK
    xy = res.reference.poses_xyyaw[:, :2]
    # Collision-free against the true boxes, with the footprint less one map cell (the map
    # quantises obstacles to 0.2 m cells, so a true clearance can be up to a cell less).
    assert clear_of_boxes(xy, world, RADIUS - CFG.occupancy.resolution_m)
    start_d = np.linalg.norm(target.position_world_m[:2] - pose.T_world_base[:2, 3])
    end_d = np.linalg.norm(target.position_world_m[:2] - xy[-1])
    return res, start_d, end_d


@pytest.fixture(scope="module")
def wall_ahead():
    world = box_world(wall(2.0, -1.5, 2.0, 1.5))
    return world, build_map(world, [(0, 0), (0.5, 1.0), (0.5, -1.0)])


def test_round_an_obstacle_the_carrot_keeps_the_speed(wall_ahead) -> None:
    """Target behind a wall, the robot trotting at 1 m/s 3 m short of the wall: the carrot lies up to
    `carrot_lookahead_m` on along the A* path and in sight, so the 1 m/s row wins; with the
    median reach (None, about 2 m) a 0.56 m/s side-step row wins. Collision-free either way."""
    world, occ = wall_ahead
    speeds = {}
    for look in (None, CFG.scoring.carrot_lookahead_m):
        cfg = CFG.model_copy(update={"scoring": CFG.scoring.model_copy(update={"carrot_lookahead_m": look})})
        planner = Planner.from_config(cfg, occ)
        res = planner.plan(pose_at(-1.0, 0.0, 0.0), target_at(5.0, 0.0), VelocityCommand(1.0, 0.0, 0.0, 0.0))
        assert res.mode == PlannerMode.TRACK
        assert clear_of_boxes(res.reference.poses_xyyaw[:, :2], world, RADIUS - CFG.occupancy.resolution_m)
        speeds[look] = float(planner.library.speeds_mps[res.scores.best[0]])
    assert speeds[None] < 0.6
    assert speeds[CFG.scoring.carrot_lookahead_m] >= 1.0


def test_wall_ahead_collision_free_and_nearer(wall_ahead) -> None:
    world, occ = wall_ahead
    res, d0, d1 = check_track(world, occ, pose_at(0, 0, 0), target_at(5.0, 0.0))
    assert d1 < d0 - 0.5  # at least half a metre nearer (the slowest row travels 1.05 m)
    # The wall is blocked in the map.
    cls, _ = occ.grid.lookup(np.array([[1.9, 0.0], [1.9, 1.0]]))  # the face the LiDAR sees
    assert np.all(cls == BLOCKED)


def test_corridor_goes_straight() -> None:
    world = box_world(wall(-1.0, 1.0, 7.0, 1.0), wall(-1.0, -1.0, 7.0, -1.0))
    occ = build_map(world, [(0, 0), (2.5, 0), (5.0, 0)])
    res, d0, d1 = check_track(world, occ, pose_at(0, 0, 0), target_at(6.0, 0.0))
    assert d1 < d0 - 1.0
    assert np.all(np.abs(res.reference.poses_xyyaw[:, 1]) < 0.2)  # stays on the corridor's axis


def test_target_behind_wall_recovery_goes_around(wall_ahead) -> None:
    """LOST behind the wall: A* reaches the last seen position on a collision-free path."""
    world, occ = wall_ahead
    planner = Planner.from_config(CFG, occ)
    goal = np.array([4.0, 0.0])
    tgt = TargetState(0.0, TrackStatus.LOST, np.full(3, np.nan), np.zeros(3), np.eye(6), -1.0, np.array([4.0, 0.0, 0.3]))
    res = planner.plan(pose_at(0, 0, 0), tgt)
    assert res.mode == PlannerMode.RECOVER
    path = res.path_xy
    assert np.linalg.norm(path[-1] - goal) <= 1.0
    assert clear_of_boxes(path[1:], world, RADIUS - CFG.occupancy.resolution_m)
    assert np.max(np.abs(path[:, 1])) > 1.5  # around the wall's end, not through it
    # The reference follows the path; near the goal the planner switches to scanning.
    assert clear_of_boxes(res.reference.poses_xyyaw[:, :2], world, RADIUS - CFG.occupancy.resolution_m)
    res2 = planner.plan(pose_at(3.8, 0.2, 0.0, t=10.0), tgt)
    assert res2.mode == PlannerMode.SEARCH
    res3 = planner.plan(pose_at(3.8, 0.2, 0.3, t=10.1), target_at(6.0, 0.0, t=10.1))
    assert res3.mode == PlannerMode.TRACK  # reacquired


def test_a_prediction_without_a_path_sends_the_recovery_to_the_last_seen_position() -> None:
    """LOST with its prediction beyond the map (a track carried off by bad fixes): A* has no
    way there, so the recovery (`recovery.goal: prediction`) goes to where the target was last
    seen, and stays with it."""
    world = box_world(wall(2.0, -1.5, 2.0, 1.5))
    occ = build_map(world, [(0, 0), (0.5, 1.0), (0.5, -1.0)])
    cfg = CFG.model_copy(update={"recovery": CFG.recovery.model_copy(update={"goal": "prediction"})})
    planner = Planner.from_config(cfg, occ)
    seen = np.array([4.0, 0.0, 0.3])
    off_map = np.array([40.0, 30.0, 0.3])  # outside the occupancy box
    tgt = TargetState(0.0, TrackStatus.LOST, off_map, np.array([1.5, 0.0, 0.0]), np.eye(6), -3.0, seen)
    res = planner.plan(pose_at(0, 0, 0), tgt)
    assert res.mode == PlannerMode.RECOVER
    assert np.linalg.norm(res.path_xy[-1] - seen[:2]) <= 1.0
    res = planner.plan(pose_at(0.2, 0, 0, t=0.1), tgt)
    assert res.mode == PlannerMode.RECOVER and np.linalg.norm(res.path_xy[-1] - seen[:2]) <= 1.0
    # Without a last seen position there is nothing reachable to go to: it scans.
    planner = Planner.from_config(cfg, occ)
    blind = TargetState(0.0, TrackStatus.LOST, off_map, np.zeros(3), np.eye(6), -3.0, np.full(3, np.nan))
    assert planner.plan(pose_at(0, 0, 0), blind).mode == PlannerMode.SEARCH


def test_recovery_walks_fast_on_open_floor_slow_near_obstacles_and_turns_before_it_walks() -> None:
    """The A* path's reference runs at path_speed_mps where the floor is open, at
    path_speed_near_obstacle_mps beside a wall, and barely moves while the robot faces away
    from the path (it must turn first, in its footprint)."""
    rc = CFG.recovery
    # A corridor 1 m wide along y = 0 (clearance 0.3 m at its axis, in 0.2 m cells), open
    # floor south of it.
    world = box_world(wall(-4.0, 0.5, 6.0, 0.5), wall(-4.0, -0.5, 6.0, -0.5))
    occ = build_map(world, [(0, 0), (3.0, 0), (-3.0, 0), (0, -3.0), (3.0, -3.0)])
    dt = CFG.peacock.sample_dt_s

    def first_second_m(x0: float, y0: float, yaw: float, goal_xy: tuple[float, float]) -> float:
        planner = Planner.from_config(CFG, occ)
        tgt = TargetState(0.0, TrackStatus.LOST, np.array([*goal_xy, 0.3]), np.zeros(3), np.eye(6), -3.0,
                          np.array([*goal_xy, 0.3]))
        res = planner.plan(pose_at(x0, y0, yaw), tgt)
        assert res.mode == PlannerMode.RECOVER
        xy = res.reference.poses_xyyaw[:, :2]
        k = int(round(1.0 / dt))
        return float(np.sum(np.linalg.norm(np.diff(xy[:k + 1], axis=0), axis=1)))

    # Open floor 3-4 m from the wall, facing the goal: the full speed (to a map cell).
    assert first_second_m(-2.0, -3.0, 0.0, (4.0, -3.0)) == pytest.approx(rc.path_speed_mps, abs=0.05)
    # Along the corridor (clearance under comfort_clearance_m): the slow speed.
    assert first_second_m(-2.0, 0.0, 0.0, (4.0, 0.0)) == pytest.approx(rc.path_speed_near_obstacle_mps, abs=0.05)
    # Facing away from the goal on open floor: the least factor of the full speed.
    assert first_second_m(-2.0, -3.0, np.pi, (4.0, -3.0)) == pytest.approx(
        rc.min_heading_speed_factor * rc.path_speed_mps, abs=0.05)


def test_path_reference_poses_with_vertex_speeds_integrates_them() -> None:
    from msotq.planning.recovery import path_reference_poses

    path = np.column_stack([np.linspace(0.0, 4.0, 41), np.zeros(41)])
    speed = np.where(path[:, 0] < 1.0, 0.5, 1.0)  # 0.5 m/s for the first metre, then 1 m/s
    poses = path_reference_poses(path, 0.0, 9.9, 0.1, 31, vertex_speed_mps=speed)
    # 1 m at 0.5 m/s takes 2 s; the next second adds 1 m (to a sample of interpolation).
    assert poses[20, 0] == pytest.approx(1.0, abs=0.06)
    assert poses[30, 0] == pytest.approx(2.0, abs=0.1)
    assert np.all(np.diff(poses[:, 0]) >= 0) and np.allclose(poses[:, 2], 0.0)
    with pytest.raises(ValueError, match="vertex_speed_mps"):
        path_reference_poses(path, 0.0, 1.0, 0.1, 5, vertex_speed_mps=speed[:-1])


def test_search_turns_first_toward_where_the_lost_target_was_heading() -> None:
    """Arrived where the target was lost, the scan turns first toward the side it was
    driving to: left for a target heading to the robot's left, right for its right."""
    occ = build_map(box_world(), [(0, 0)])
    for vy, sign in ((1.0, 1.0), (-1.0, -1.0)):
        planner = Planner.from_config(CFG, occ)
        tgt = TargetState(0.0, TrackStatus.LOST, np.array([0.2, 0.0, 0.3]), np.array([0.0, vy, 0.0]), np.eye(6),
                          -3.0, np.array([0.2, 0.0, 0.3]))
        res = planner.plan(pose_at(0, 0, 0), tgt)
        assert res.mode == PlannerMode.SEARCH
        assert np.sign(res.reference.poses_xyyaw[-1, 2]) == sign


def test_a_target_lost_nearby_is_scanned_for_not_walked_to() -> None:
    """Lost 0.9 m off while giving way or tracking (beside the robot, out of the camera's
    view): the planner scans where the robot stands instead of walking A* to the last seen
    position, where the target itself stands (the map leaves its points out). Lost farther
    off, or once RECOVER is under way, it walks as before."""
    occ = build_map(box_world(), [(0, 0)])
    seen = np.array([0.0, 0.9, 0.3])
    lost = TargetState(0.1, TrackStatus.LOST, seen, np.zeros(3), np.eye(6), -2.0, seen)
    planner = Planner.from_config(CFG, occ)
    assert planner.plan(pose_at(0, 0, 0, 0.0), target_at(0.0, 0.9)).mode == PlannerMode.GIVE_WAY
    res = planner.plan(pose_at(0, 0, 0, 0.1), lost)
    assert res.mode == PlannerMode.SEARCH and "lost 0.90 m away" in res.reason
    xy = res.reference.poses_xyyaw[:, :2]
    assert np.max(np.linalg.norm(xy, axis=1)) < 0.05  # turning in place
    far = np.array([0.0, 2.5, 0.3])
    far_lost = TargetState(0.1, TrackStatus.LOST, far, np.zeros(3), np.eye(6), -2.0, far)
    walker = Planner.from_config(CFG, occ)
    assert walker.plan(pose_at(0, 0, 0, 0.0), target_at(0.0, 2.5)).mode == PlannerMode.TRACK
    assert walker.plan(pose_at(0, 0, 0, 0.1), far_lost).mode == PlannerMode.RECOVER
    # Under way, it walks on until the arrival radius, as before.
    assert walker.plan(pose_at(0.0, 1.4, np.pi / 2, 0.2), far_lost).mode == PlannerMode.RECOVER


def test_dead_end_turns_then_leaves() -> None:
    """Facing the end of a dead end with the target behind: no forward trajectory is free,
    so the planner says ESCAPE and turns in place toward the A* path out (behind it); once
    turned, it drives out. (With the default settings TRACK's turn toward a goal behind comes
    first and turns the same way: it is switched off here, to test ESCAPE.)"""
    world = box_world(wall(1.0, -0.9, 1.0, 0.9), wall(-3.0, 0.9, 1.0, 0.9), wall(-3.0, -0.9, 1.0, -0.9))
    occ = build_map(world, [(0.0, 0.0), (-2.0, 0.0)])
    tgt = target_at(-5.0, 0.0)
    default = Planner.from_config(CFG, occ).plan(pose_at(0.0, 0.0, 0.0), tgt)
    assert default.mode == PlannerMode.TRACK and "turning" in default.reason
    planner = Planner.from_config(CFG.model_copy(update={"scoring": CFG.scoring.model_copy(
        update={"turn_in_place_beyond_deg": 180.0})}), occ)
    res = planner.plan(pose_at(0.0, 0.0, 0.0), tgt)
    assert res.mode == PlannerMode.ESCAPE and res.scores.best is None and "turning" in res.reason
    np.testing.assert_allclose(res.reference.poses_xyyaw[-1, 2], default.reference.poses_xyyaw[-1, 2], atol=0.5)
    xy = res.reference.poses_xyyaw
    np.testing.assert_allclose(xy[:, :2], 0.0, atol=1e-12)  # in place
    assert abs(xy[-1, 2]) > 1.0  # turning (toward ±π)
    res2, d0, d1 = check_track(world, occ, pose_at(0.0, 0.0, np.pi), tgt)
    assert d1 < d0 - 0.5


def test_turning_in_place_goes_on_to_turn_in_place_until_deg() -> None:
    """A target off to the side beyond `turn_in_place_beyond_deg`: TRACK turns in place. With
    `turn_in_place_until_deg` it goes on turning in place until the target is within that
    angle (the default: 40°); without it (None) the fan takes over as soon as the target is
    back inside the first angle. Each planner is asked twice: first with the target 80° off, then 55° off."""
    occ = build_map(box_world(), [(0.0, 0.0), (2.0, 0.0), (0.0, 2.0), (0.0, -2.0)])
    def planner(**update) -> Planner:
        return Planner.from_config(CFG.model_copy(update={"scoring": CFG.scoring.model_copy(update=update)}), occ)
    def bearing(deg: float) -> TargetState:
        a = np.deg2rad(deg)
        return target_at(3.0 * np.cos(a), 3.0 * np.sin(a))
    def in_place(res) -> bool:
        return bool(np.max(np.linalg.norm(res.reference.poses_xyyaw[:, :2], axis=1)) < 1e-9)
    first = planner(turn_in_place_beyond_deg=60.0, turn_in_place_until_deg=20.0)
    res = first.plan(pose_at(0, 0, 0, 0.0), bearing(-80.0))
    assert res.mode == PlannerMode.TRACK and in_place(res) and res.reference.poses_xyyaw[-1, 2] < -1.0
    assert in_place(first.plan(pose_at(0, 0, 0, 0.1), bearing(-55.0)))  # still turning
    assert not in_place(first.plan(pose_at(0, 0, 0, 0.2), bearing(-15.0)))  # within 20°: the fan
    plain = planner(turn_in_place_beyond_deg=60.0, turn_in_place_until_deg=None)
    assert in_place(plain.plan(pose_at(0, 0, 0, 0.0), bearing(-80.0)))
    assert not in_place(plain.plan(pose_at(0, 0, 0, 0.1), bearing(-55.0)))
    # Anything else in between (here the target lost for a cycle) ends the turn.
    first.plan(pose_at(0, 0, 0, 0.3), bearing(-80.0))
    first.plan(pose_at(0, 0, 0, 0.4), target_at(3.0, 0.0, TrackStatus.LOST))
    assert not in_place(first.plan(pose_at(0, 0, 0, 0.5), bearing(-55.0)))


def test_s_is_hadamard_product(wall_ahead) -> None:
    world, occ = wall_ahead
    res = Planner.from_config(CFG, occ).plan(pose_at(0, 0, 0.3), target_at(5.0, 2.0))
    sc = res.scores
    np.testing.assert_array_equal(sc.S, sc.M * sc.D)
    r, c = sc.best
    assert sc.S[r, c] >= sc.S.max() * (1 - CFG.scoring.tie_tolerance)
    assert np.all((sc.M >= 0) & (sc.M <= 1))


def open_grid(n: int = 80, res: float = 0.2) -> TraversabilityGrid:
    classes = np.full((n, n), TRAVERSABLE, dtype=np.int8)
    return TraversabilityGrid(classes, np.full((n, n), np.inf, np.float32), np.array([-n * res / 2] * 2), res)


def test_ties_go_straight() -> None:
    planner = Planner.from_config(CFG, OccupancyMap.from_config(CFG.occupancy))
    lib = planner.library
    # Moving at 0.5 m/s every row up to 1.0 m/s is inside the dynamic window; in the open all score > 0.
    M = score_matrix(lib, open_grid(), np.zeros(3), np.array([0.5, 0.0, 0.0]), CFG.scoring)
    near = lib.valid & (lib.speeds_mps <= 1.0 + 1e-9)[:, None]
    assert near.sum() > lib.valid.sum() // 2 and np.all(M[near] > 0)
    S = np.ones_like(M)
    assert select(S, 0.01, lib.middle) == lib.middle
    # A target straight ahead: the straight column wins.
    D = distance_matrix(lib, np.zeros(3), np.array([6.0, 0.0]), CFG.scoring)
    assert select(M * D, 0.01, lib.middle)[1] == lib.middle[1]


def test_unknown_end_point_is_penalised_not_invalid() -> None:
    """Unknown space with caution: an end point in an unknown column lowers M by
    unknown_end_weight (TROT-Q made it invalid, which ruled out every fast row in the loop);
    occupied space stays invalid."""
    g = open_grid()
    planner = Planner.from_config(CFG, OccupancyMap.from_config(CFG.occupancy))
    lib = planner.library
    r, c = lib.middle
    ends = to_world(lib.poses_body[:, :, -1], np.zeros(3))[..., :2]
    i, j, _ = g.cell_of(ends[r, c])
    M0 = score_matrix(lib, g, np.zeros(3), np.zeros(3), CFG.scoring)
    cls = g.classes.copy()
    cls[i, j] = TRAV_UNKNOWN
    M = score_matrix(lib, TraversabilityGrid(cls, g.clearance_m, g.origin_xy_m, g.resolution_m), np.zeros(3),
                     np.zeros(3), CFG.scoring)
    si, sj, _ = g.cell_of(lib.poses_body[r, c, :, :2])
    n_unknown = int(np.sum((si == i) & (sj == j)))  # samples in that cell
    K = lib.poses_body.shape[2]
    expected = CFG.scoring.unknown_end_weight * (K - n_unknown + n_unknown * CFG.scoring.unknown_sample_weight) / K
    assert M[r, c] == pytest.approx(M0[r, c] * expected, rel=1e-9)
    cls[i, j] = BLOCKED
    blocked = TraversabilityGrid(cls, np.where(cls == BLOCKED, 0.0, g.clearance_m).astype(np.float32),
                                 g.origin_xy_m, g.resolution_m)
    assert score_matrix(lib, blocked, np.zeros(3), np.zeros(3), CFG.scoring)[r, c] == 0.0


def test_unseen_space_close_ahead_limits_speed() -> None:
    """A band of columns nobody has seen (body band unknown) 1.0 m ahead: trajectories
    must be able to stop before it (v·t_react + v²/2a + margin), so the fast rows through it
    are invalid and the slow ones are not; with the band seen free (only the floor
    unseen) every row is allowed."""
    g = open_grid()
    lib = Planner.from_config(CFG, OccupancyMap.from_config(CFG.occupancy)).library
    sc = CFG.scoring
    cls = g.classes.copy()
    i0, _, _ = g.cell_of(np.array([1.0, 0.0]))
    cls[i0:i0 + 3, :] = TRAV_UNKNOWN
    unseen = TraversabilityGrid(cls, g.clearance_m, g.origin_xy_m, g.resolution_m,
                                np.zeros(cls.shape, dtype=bool))
    seen = TraversabilityGrid(cls, g.clearance_m, g.origin_xy_m, g.resolution_m, cls == TRAV_UNKNOWN)
    moving = np.array([0.8, 0.0, 0.0])  # every forward row up to 1 m/s inside the dynamic window
    c = lib.middle[1]
    M_unseen = score_matrix(lib, unseen, np.zeros(3), moving, sc)
    M_seen = score_matrix(lib, seen, np.zeros(3), moving, sc)
    for r, v in enumerate(lib.speeds_mps):
        if lib.lateral_mps[r] != 0.0 or v > 1.0:
            continue
        stop = v * sc.reaction_time_s + v**2 / (2 * sc.max_accel_mps2) + sc.unknown_stop_margin_m
        assert (M_unseen[r, c] > 0) == (stop <= 1.0 + g.resolution_m), (v, stop)
        assert M_seen[r, c] > 0
    one = int(np.flatnonzero(np.isclose(lib.speeds_mps, 1.0))[0])  # the fastest row in the window
    assert M_unseen[one, c] == 0.0 and M_unseen[0, c] > 0


def test_library_has_lateral_rows_and_reaches_the_speed_limit() -> None:
    """Rows up to the A1's 1.0 m/s and side-stepping rows (s ≠ 0), all within the
    locomotion limits; the inputs reproduce the poses under the omnidirectional model."""
    from msotq.control.model import rollout

    lib = Planner.from_config(CFG, OccupancyMap.from_config(CFG.occupancy)).library
    m = CFG.mpc
    assert lib.speeds_mps[lib.lateral_mps == 0].max() == pytest.approx(m.v_bounds_mps[1])
    assert np.any(lib.lateral_mps > 0) and np.any(lib.lateral_mps < 0)
    u = lib.inputs
    assert u[..., 0].max() <= m.v_bounds_mps[1] + 1e-9 and u[..., 0].min() >= m.v_bounds_mps[0]
    assert np.abs(u[..., 1]).max() <= m.s_bounds_mps[1] + 1e-9
    assert np.abs(u[..., 2]).max() <= m.omega_bounds_radps[1] + 1e-9
    r = int(np.nonzero(lib.lateral_mps > 0)[0][0])
    for c, tol in ((lib.middle[1], 0.01), (0, 0.15), (lib.shape[1] - 1, 0.15)):
        dt = lib.t_s[r, c, 1] - lib.t_s[r, c, 0]
        sim = rollout(lib.poses_body[r, c, 0], lib.inputs[r, c, :-1], dt)
        # Forward Euler at the 0.1 s sample step: exact on the straight one; on a ±90° turn
        # its first-order error grows to about 0.1 m over the curve.
        assert np.max(np.linalg.norm(sim[:, :2] - lib.poses_body[r, c, 1:, :2], axis=1)) < tol
    assert lib.inputs[r, lib.middle[1], 0, 1] == pytest.approx(lib.lateral_mps[r])


def test_curves_that_start_turning_end_where_the_straight_ones_do() -> None:
    """`peacock.initial_yaw_rate_classes_radps`: a library whose curves start turning at ω0
    (each slowed, as any curve, by its stretch factor f), ending at the same poses as the
    curves that start straight, within the limits."""
    cfg = CFG.model_copy(update={"peacock": CFG.peacock.model_copy(update={"initial_yaw_rate_classes_radps": (0.0, 0.6)})})
    planner = Planner.from_config(cfg, OccupancyMap.from_config(cfg.occupancy))
    straight, turning = planner.libraries[0.0], planner.libraries[0.6]
    assert straight is planner.library
    np.testing.assert_allclose(turning.poses_body[..., -1, :], straight.poses_body[..., -1, :], atol=1e-9)
    f = turning.t_s[..., -1] / cfg.peacock.duration_s  # (R, C) stretch factors
    np.testing.assert_allclose(turning.inputs[..., 0, 2], 0.6 / f, rtol=1e-9)
    np.testing.assert_allclose(straight.inputs[..., 0, 2], 0.0, atol=1e-12)
    assert np.abs(turning.inputs[..., 2]).max() <= cfg.mpc.omega_bounds_radps[1] + 1e-9
    with pytest.raises(ValueError, match="initial_yaw_rate_classes_radps"):
        CFG.peacock.model_validate({"initial_yaw_rate_classes_radps": (0.5,)})


def test_track_scores_the_curves_that_start_at_the_current_yaw_rate() -> None:
    """Turning right at 0.5 rad/s toward a target 60° off: TRACK scores the library whose
    curves start at -0.6 rad/s (the nearest class), so the reference goes on turning from
    its first step; with the straight-start library alone, the curves start straight."""
    occ = build_map(box_world(), [(0.0, 0.0), (3.0, 0.0), (0.0, -3.0)])
    cfg = CFG.model_copy(update={"peacock": CFG.peacock.model_copy(
        update={"initial_yaw_rate_classes_radps": (-0.6, 0.0, 0.6)})})
    a = np.deg2rad(-60.0)
    target = target_at(4.0 * np.cos(a), 4.0 * np.sin(a))
    from msotq.types import VelocityCommand

    turning_now = VelocityCommand(0.6, 0.0, -0.5, 0.0)
    straight_only = CFG.model_copy(update={"peacock": CFG.peacock.model_copy(
        update={"initial_yaw_rate_classes_radps": (0.0,)})})
    yaw_rates = {}
    for name, c in (("classes", cfg), ("straight", straight_only)):
        planner = Planner.from_config(c, occ)
        res = planner.plan(pose_at(0.0, 0.0, 0.0), target, turning_now)
        assert res.mode == PlannerMode.TRACK
        poses = res.reference.poses_xyyaw
        yaw_rates[name] = (poses[1, 2] - poses[0, 2]) / (res.reference.stamp_s[1] - res.reference.stamp_s[0])
        if name == "classes":
            assert planner.scored_library is planner.libraries[-0.6]
            assert "starting at -0.60 rad/s" in res.reason
    assert yaw_rates["straight"] > -0.2  # a straight start: the first 0.1 s barely turns
    assert yaw_rates["classes"] < -0.3, yaw_rates


def test_target_driving_away_is_followed_at_speed() -> None:
    """D aims where the target will be: a target 3 m ahead driving away at 1 m/s makes the
    planner pick the fastest row, ending nearer where the target will be; with the same
    target standing still, the chosen end keeps about the following distance from it."""
    g = open_grid(120)
    lib = Planner.from_config(CFG, OccupancyMap.from_config(CFG.occupancy)).library
    moving = np.array([0.9, 0.0, 0.0])
    M = score_matrix(lib, g, np.zeros(3), moving, CFG.scoring)
    tgt = np.array([3.0, 0.0])
    away = select(M * distance_matrix(lib, np.zeros(3), tgt, CFG.scoring, np.array([1.0, 0.0])), 0.01, lib.middle)
    still = select(M * distance_matrix(lib, np.zeros(3), tgt, CFG.scoring), 0.01, lib.middle)
    assert lib.speeds_mps[away[0]] == pytest.approx(1.0)
    end_still = lib.poses_body[still[0], still[1], -1, :2]
    assert abs(np.linalg.norm(end_still - tgt) - CFG.scoring.following_distance_m) < 0.3
    assert away[1] == lib.middle[1]  # straight after it


def _no_turn_in_place(beyond_deg: float = 180.0):
    """The planning config with TRACK's turn in place toward a goal off the view moved out to
    `beyond_deg`: for the tests of ESCAPE's own turns, which that rule would pre-empt once a
    scan has carried the target past 60°."""
    return CFG.model_copy(update={"scoring": CFG.scoring.model_copy(
        update={"turn_in_place_beyond_deg": beyond_deg, "turn_in_place_until_deg": None})})


def test_escape_backs_off_from_a_wall_too_close() -> None:
    """Standing 0.25 m from a wall (inside the footprint margin): a step straight back, away
    from the true wall (ESCAPE's back-off, or TRACK's step clear before a turn in place)."""
    world = box_world(wall(0.35, -2.0, 0.35, 2.0))
    occ = build_map(world, [(-1.0, 0.0), (-1.5, 1.0)])
    # The A* carrot round the wall lies over 60° off the heading, so with the defaults TRACK
    # steps clear before it turns to it; without that rule ESCAPE backs off. Straight back either way.
    for cfg, mode, why in [(CFG, PlannerMode.TRACK, "stepping away"), (_no_turn_in_place(), PlannerMode.ESCAPE, "backing off")]:
        res = Planner.from_config(cfg, occ).plan(pose_at(0.0, 0.0, 0.0), target_at(4.0, 0.0))
        assert res.mode == mode and why in res.reason
        xy = res.reference.poses_xyyaw
        assert xy[-1, 0] < -0.3 and np.allclose(xy[:, 1], 0.0) and np.allclose(xy[:, 2], 0.0)


def test_escape_with_no_path_keeps_turning() -> None:
    """Boxed in with no way out: ESCAPE turns in place to scan, cycle after cycle (never a
    silent stall: the heading keeps changing and the reason says why)."""
    world = box_world(wall(-1.0, -1.0, 1.0, -1.0), wall(-1.0, 1.0, 1.0, 1.0), wall(-1.0, -1.0, -1.0, 1.0),
                      wall(1.0, -1.0, 1.0, 1.0))
    occ = build_map(world, [(0.0, 0.0), (0.2, 0.1)])
    planner = Planner.from_config(_no_turn_in_place(), occ)
    yaw = 0.0
    for k in range(5):
        res = planner.plan(pose_at(0.0, 0.0, yaw, 0.1 * k), target_at(5.0, 0.0, t=0.1 * k))
        assert res.mode == PlannerMode.ESCAPE and "turning" in res.reason
        poses = res.reference.poses_xyyaw
        np.testing.assert_allclose(poses[:, :2], 0.0, atol=1e-12)
        assert abs(poses[-1, 2] - yaw) > 0.5
        yaw = float(poses[3, 2])  # the robot follows the first steps


def test_dynamic_window_excludes_unreachable_speeds() -> None:
    """At rest, the fastest row is beyond 1 m/s² × 0.5 s: it scores 0; moving at its speed it does not."""
    planner = Planner.from_config(CFG, OccupancyMap.from_config(CFG.occupancy))
    lib = planner.library
    g = open_grid()
    fast = int(np.argmax(lib.speeds_mps))
    M_rest = score_matrix(lib, g, np.zeros(3), np.zeros(3), CFG.scoring)
    M_fast = score_matrix(lib, g, np.zeros(3), np.array([lib.speeds_mps[fast], 0.0, 0.0]), CFG.scoring)
    assert M_rest[fast, lib.middle[1]] == 0.0 and M_fast[fast, lib.middle[1]] > 0.0


def test_nan_or_unknown_target_switches_explicitly(wall_ahead) -> None:
    _, occ = wall_ahead
    planner = Planner.from_config(CFG, occ)
    nan = np.full(3, np.nan)
    never_seen = TargetState(0.0, TrackStatus.LOST, nan, np.zeros(3), np.eye(6), -np.inf, nan)
    res = planner.plan(pose_at(0, 0, 0), never_seen)
    assert res.mode == PlannerMode.SEARCH
    # A full turn without a target (there is no track to pursue) ends the search: it says so,
    # and watches, turning in place on, until the target is seen again.
    t = 0.0
    while "search finished" not in res.reason and t < 30:
        t += 0.1
        res = planner.plan(pose_at(0, 0, 0, t), never_seen)
    rc = CFG.recovery
    assert t == pytest.approx(rc.search_turn_rad / rc.search_yaw_rate_radps, abs=0.15)
    assert res.mode == PlannerMode.SEARCH and "watching" in res.reason
    assert planner.plan(pose_at(0, 0, 0, t + 0.1), never_seen).mode == PlannerMode.SEARCH
    assert planner.plan(pose_at(0, 0, 0, t + 0.2), target_at(5.0, 0.0, t=t + 0.2)).mode == PlannerMode.TRACK
    # "Visible" with a NaN position is not trusted: it goes to the last seen position.
    planner2 = Planner.from_config(CFG, occ)
    bad = TargetState(0.0, TrackStatus.VISIBLE, nan, np.zeros(3), np.eye(6), -1.0, np.array([-3.0, 3.0, 0.3]))
    assert planner2.plan(pose_at(0, 0, 0), bad).mode == PlannerMode.RECOVER


def test_within_following_distance_stops(wall_ahead) -> None:
    _, occ = wall_ahead
    res = Planner.from_config(CFG, occ).plan(pose_at(0, 0, 0), target_at(1.2, 0.0))
    assert res.mode == PlannerMode.STOP
    np.testing.assert_allclose(res.reference.poses_xyyaw, 0.0, atol=1e-12)


def test_within_following_distance_turns_to_face_the_target(wall_ahead) -> None:
    """Stopped beside a target 40° off the heading, the robot turns in place toward it (so
    that it stays in the camera's ±43° view) and does not move."""
    _, occ = wall_ahead
    bearing = np.deg2rad(40.0)
    res = Planner.from_config(CFG, occ).plan(pose_at(0, 0, 0), target_at(1.2 * np.cos(bearing), 1.2 * np.sin(bearing)))
    assert res.mode == PlannerMode.STOP and "face" in res.reason
    poses = res.reference.poses_xyyaw
    np.testing.assert_allclose(poses[:, :2], 0.0, atol=1e-12)
    assert poses[-1, 2] == pytest.approx(bearing)  # turns all the way, then holds
    assert np.all(np.diff(poses[:, 2]) >= 0)


def test_invalid_pose_stops(wall_ahead) -> None:
    _, occ = wall_ahead
    pose = PoseEstimate(0.0, np.eye(4), valid=False)
    assert Planner.from_config(CFG, occ).plan(pose, target_at(5.0, 0.0)).mode == PlannerMode.STOP


def test_empty_map_gives_conservative_speed() -> None:
    res = Planner.from_config(CFG, OccupancyMap.from_config(CFG.occupancy)).plan(pose_at(0, 0, 0), target_at(6.0, 0.0))
    assert res.mode == PlannerMode.TRACK and res.scores.conservative
    r, _ = res.scores.best
    planner = Planner.from_config(CFG, OccupancyMap.from_config(CFG.occupancy))
    assert planner.library.speeds_mps[r] == planner.library.speeds_mps.min()


def test_search_beside_a_block_steps_clear_before_turning() -> None:
    """Target never seen, robot 0.35 m from a wall: a turn in place there would sweep the
    footprint into it (the trot also drifts while turning), so SEARCH first steps away from
    the true wall, heading kept, and turns only once it has room."""
    world = box_world(wall(0.45, -2.0, 0.45, 2.0))
    occ = build_map(world, [(-1.0, 0.0), (-1.5, 1.0)])
    planner = Planner.from_config(CFG, occ)
    nan = np.full(3, np.nan)
    never_seen = TargetState(0.0, TrackStatus.LOST, nan, np.zeros(3), np.eye(6), -np.inf, nan)
    res = planner.plan(pose_at(0.0, 0.0, 0.0), never_seen)
    assert res.mode == PlannerMode.SEARCH and "stepping away" in res.reason
    poses = res.reference.poses_xyyaw
    assert poses[-1, 0] < -0.3 and np.allclose(poses[:, 2], 0.0)
    assert clear_of_boxes(poses[:, :2], world, RADIUS)
    # Half a metre back there is room: the same search now turns in place.
    res = planner.plan(pose_at(-0.5, 0.0, 0.0, 0.1), TargetState(0.1, TrackStatus.LOST, nan, np.zeros(3), np.eye(6),
                                                                 -np.inf, nan))
    assert res.mode == PlannerMode.SEARCH and "stepping" not in res.reason
    poses = res.reference.poses_xyyaw
    np.testing.assert_allclose(poses[:, :2], [[-0.5, 0.0]] * len(poses), atol=1e-12)
    assert abs(poses[-1, 2]) > 0.5


def test_view_factor_prefers_ends_that_face_the_target() -> None:
    """D's view factor: 1 with the target ahead of an end pose, the floor at 90° and behind,
    linear between; so of two ends at the same distance, the one facing the target wins."""
    from msotq.planning.scoring import view_factor

    sc = CFG.scoring
    goal = np.array([[0.0, 0.0]])
    ends = np.array([[-1.5, 0.0, 0.0], [-1.5, 0.0, np.deg2rad(sc.view_half_angle_deg)], [-1.5, 0.0, np.pi / 2],
                     [-1.5, 0.0, np.pi], [-1.5, 0.0, np.deg2rad(0.5 * (sc.view_half_angle_deg + 90.0))]])
    f = view_factor(ends, np.repeat(goal, len(ends), axis=0), sc)
    np.testing.assert_allclose(f, [1.0, 1.0, sc.view_min_factor, sc.view_min_factor,
                                   0.5 * (1.0 + sc.view_min_factor)], atol=1e-9)


@pytest.mark.parametrize("after_search", ["stop", "watch"])
def test_search_moves_on_along_the_lost_targets_heading(after_search: str) -> None:
    """A target lost while driving +x at 0.5 m/s: after a full scan where it was, the search
    goes on pursue_step_m that way and scans again; after max_search_rounds scans it stops,
    or ("watch", the default) turns in place on, without end."""
    occ = build_map(box_world(), [(-4.0, 0.0), (0.0, 0.0), (4.0, 0.0)])
    cfg = CFG.model_copy(update={"recovery": CFG.recovery.model_copy(update={"after_search": after_search})})
    planner = Planner.from_config(cfg, occ)
    rc = CFG.recovery
    p = np.array([-2.0, 0.0, 0.3])
    lost = TargetState(0.0, TrackStatus.LOST, p, np.array([0.5, 0.0, 0.0]), np.eye(6), -5.0, p)
    res, goals, here, t = _search_until_finished(planner, lost, np.array([-2.0, 0.0]))
    assert "search finished" in res.reason
    if after_search == "stop":
        assert res.mode == PlannerMode.STOP
    else:  # still turning in place, a minute later, in the same direction
        yaw0 = res.reference.poses_xyyaw[-1, 2] - res.reference.poses_xyyaw[0, 2]
        for k in range(600):
            res = planner.plan(pose_at(here[0], here[1], 0.0, t + 0.1 * (k + 1)), lost)
            assert res.mode == PlannerMode.SEARCH and "watching" in res.reason
        assert np.sign(res.reference.poses_xyyaw[-1, 2] - res.reference.poses_xyyaw[0, 2]) == np.sign(yaw0) != 0
        t += 60.0
    assert len(goals) == rc.max_search_rounds - 1  # one RECOVER tick per round: the robot is there at once
    # Each round's goal lies pursue_step_m further along +x (within an A* cell).
    np.testing.assert_allclose([g[0] for g in goals], -2.0 + rc.pursue_step_m * np.arange(1, rc.max_search_rounds),
                               atol=CFG.occupancy.resolution_m)
    # Seen again: tracking resumes and a later loss starts its search afresh.
    assert planner.plan(pose_at(*here, 0.0, t + 0.1), target_at(here[0] + 3.0, 0.0, t=t + 0.1)).mode == PlannerMode.TRACK
    assert planner.plan(pose_at(*here, 0.0, t + 0.2), lost).mode in (PlannerMode.RECOVER, PlannerMode.SEARCH)


def test_give_way_steps_out_of_the_targets_path() -> None:
    """A target inside give_way_distance_m is driving at the robot: the reference walks
    give_way_step_m square to its path, to the side the robot is already on, with the heading
    kept on it. The point stays fixed in the world as the robot goes, and the mode lasts until
    the target is beyond give_way_release_m (hysteresis); a fresh robot 1.3 m off just stops.
    Beside a wall it takes the roomier side."""
    occ = build_map(box_world(), [(-4.0, 0.0), (0.0, 0.0), (4.0, 0.0)])
    sc = CFG.scoring
    # The target 0.9 m ahead, 0.3 m to the left, driving at the robot's side (-x): step right.
    planner = Planner.from_config(CFG, occ)
    coming = TargetState(1.0, TrackStatus.VISIBLE, np.array([0.9, 0.3, 0.3]), np.array([-0.5, 0.0, 0.0]),
                         np.eye(6), 1.0, np.array([0.9, 0.3, 0.3]))
    res = planner.plan(pose_at(0.0, 0.0, 0.0, 1.0), coming)
    assert res.mode == PlannerMode.GIVE_WAY and "out of its way" in res.reason
    goal = res.reference.poses_xyyaw[-1, :2]
    np.testing.assert_allclose(goal, [0.0, -sc.give_way_step_m], atol=1e-9)
    yaw_to_target = np.arctan2(0.3, 0.9)
    assert np.all(np.diff(res.reference.poses_xyyaw[:, 2]) >= 0) and res.reference.poses_xyyaw[-1, 2] <= yaw_to_target + 1e-9
    # Part way there, the target now 1.3 m off: still giving way, to the same point.
    here = 0.5 * goal
    res = planner.plan(pose_at(here[0], here[1], 0.0, 1.1), target_at(0.9, 0.3, t=1.1))
    assert res.mode == PlannerMode.GIVE_WAY
    np.testing.assert_allclose(res.reference.poses_xyyaw[-1, :2], goal, atol=1e-9)
    # Beyond the release distance: tracking again.
    res = planner.plan(pose_at(0.0, 0.0, 0.0, 1.2), target_at(sc.give_way_release_m + 0.5, 0.0, t=1.2))
    assert res.mode == PlannerMode.TRACK
    # A fresh planner 1.3 m off (beyond the give-way distance, within the following distance) stops.
    res = Planner.from_config(CFG, occ).plan(pose_at(0.0, 0.0, 0.0, 1.3), target_at(1.3, 0.0, t=1.3))
    assert res.mode == PlannerMode.STOP
    # A stopped target straight ahead, a wall 0.6 m to the left (+y): the step goes right.
    y0 = A - 0.6
    res = Planner.from_config(CFG, occ).plan(pose_at(0.0, y0, 0.0, 1.4), target_at(0.9, y0, t=1.4))
    assert res.mode == PlannerMode.GIVE_WAY
    assert res.reference.poses_xyyaw[-1, 1] < y0 - 0.3


def test_approach_slows_to_stop_at_the_following_distance() -> None:
    """Closing on a stopped target, no row faster than can still stop at the following
    distance (c·t + c²/2a) is taken; within a few centimetres of it the planner brakes (STOP).
    A target driving away at 0.6 m/s adds its own braking distance (u²/2b) to the gap."""
    occ = build_map(box_world(), [(-4.0, 0.0), (0.0, 0.0), (4.0, 0.0)])
    sc = CFG.scoring
    planner = Planner.from_config(CFG, occ)
    a, tr = sc.approach_decel_mps2, sc.approach_reaction_s
    for gap in (2.0, 2.5, 3.5):
        margin = gap - sc.following_distance_m
        cap = -a * tr + np.sqrt((a * tr) ** 2 + 2 * a * margin)
        res = planner.plan(pose_at(0.0, 0.0, 0.0, gap), target_at(gap, 0.0, t=gap))
        assert res.mode == PlannerMode.TRACK
        r, _ = res.scores.best
        assert planner.library.speeds_mps[r] <= cap + 1e-9
    res = planner.plan(pose_at(0.0, 0.0, 0.0, 5.0), target_at(sc.following_distance_m + 0.05, 0.0, t=5.0))
    assert res.mode == PlannerMode.STOP and "braking" in res.reason
    away = TargetState(6.0, TrackStatus.VISIBLE, np.array([2.0, 0.0, 0.3]), np.array([0.6, 0.0, 0.0]),
                       np.eye(6), 6.0, np.array([2.0, 0.0, 0.3]))
    margin = 2.0 - sc.following_distance_m + 0.6**2 / (2 * sc.target_decel_mps2)
    cap_moving = -a * tr + np.sqrt((a * tr) ** 2 + 2 * a * margin)
    assert approach_speed_cap(planner.cfg.scoring, np.zeros(3), away.position_world_m, away.velocity_world_mps) == pytest.approx(cap_moving)
    # One driving toward the robot gives no credit.
    toward = np.array([-0.6, 0.0, 0.0])
    cap_still = -a * tr + np.sqrt((a * tr) ** 2 + 2 * a * (2.0 - sc.following_distance_m))
    assert approach_speed_cap(planner.cfg.scoring, np.zeros(3), away.position_world_m, toward) == pytest.approx(cap_still)


def test_give_way_never_steps_toward_the_target() -> None:
    """The point a give-way walks to is fixed when chosen; if the robot has not got there in
    the time the step should take (blocked, or the target estimate has moved round to that
    side), a new one is chosen, and every point chosen opens the gap to the target as it is
    estimated then. (Endurance run, 2026-12-13: the A1 pushed for two minutes against the
    waiting Husky, toward a point chosen once.)"""
    occ = build_map(box_world(), [(-4.0, 0.0), (0.0, 0.0), (4.0, 0.0)])
    sc = CFG.scoring
    planner = Planner.from_config(CFG, occ)
    res = planner.plan(pose_at(0.0, 0.0, 0.0, 1.0), target_at(0.9, 0.0, t=1.0))
    first = res.reference.poses_xyyaw[-1, :2].copy()
    assert np.linalg.norm(first - [0.9, 0.0]) >= 0.9 + 0.3
    # The robot has not moved; the target is now estimated beyond that point, 1.5 m off.
    moved = 1.5 * first / np.linalg.norm(first)
    soon = 2.0
    res = planner.plan(pose_at(0.0, 0.0, 0.0, soon), target_at(*moved, t=soon))
    np.testing.assert_allclose(res.reference.poses_xyyaw[-1, :2], first)  # not yet overdue: kept
    late = 1.0 + sc.give_way_step_m / sc.give_way_speed_mps + 2.5
    res = planner.plan(pose_at(0.0, 0.0, 0.0, late), target_at(*moved, t=late))
    assert res.mode == PlannerMode.GIVE_WAY
    goal = res.reference.poses_xyyaw[-1, :2]
    assert np.linalg.norm(goal - moved) >= 1.5 + 0.3


def test_give_way_tries_another_direction_when_a_point_is_not_reached() -> None:
    """The map can miss an obstacle beside the target (its points stay out of the map with the
    target's own): a point not reached in the time the step should take counts as blocked,
    and the next one lies in another direction, at least 45° off."""
    occ = build_map(box_world(), [(-4.0, 0.0), (0.0, 0.0), (4.0, 0.0)])
    sc = CFG.scoring
    planner = Planner.from_config(CFG, occ)
    tgt = lambda t: target_at(0.9, 0.3, t=t)  # noqa: E731 - waiting, 0.95 m off
    first = planner.plan(pose_at(0.0, 0.0, 0.0, 1.0), tgt(1.0)).reference.poses_xyyaw[-1, :2].copy()
    late = 1.0 + sc.give_way_step_m / sc.give_way_speed_mps + 2.5
    res = planner.plan(pose_at(0.0, 0.0, 0.0, late), tgt(late))  # not moved: blocked
    assert res.mode == PlannerMode.GIVE_WAY
    second = res.reference.poses_xyyaw[-1, :2]
    angle = np.arccos(np.clip(np.dot(first, second) / (np.linalg.norm(first) * np.linalg.norm(second)), -1, 1))
    assert angle >= np.pi / 4 - 1e-6
    assert np.linalg.norm(second - [0.9, 0.3]) >= np.hypot(0.9, 0.3) + 0.3  # it still opens the gap


def test_give_way_leaves_a_way_a_person_has_stepped_into() -> None:
    """The point a give-way walks to was chosen with room on the way; a person then stops on it
    (they wait for the robot to pass). At the next cycle the way is closed: GIVE_WAY walks to a
    point in another direction, at least 45° off, and its walk there keeps the footprint (less a
    map cell) from the person."""
    world = box_world()
    occ = build_map(world, [(-4.0, 0.0), (0.0, 0.0), (4.0, 0.0)])
    planner = Planner.from_config(CFG, occ)
    tgt = lambda t: target_at(0.9, 0.3, t=t)  # noqa: E731 - waiting, 0.95 m off
    first = planner.plan(pose_at(0.0, 0.0, 0.0, 1.0), tgt(1.0)).reference.poses_xyyaw[-1, :2].copy()
    person_xy = 0.8 * first
    with_person = BoxWorld(np.vstack([world.boxes_m, box_at(person_xy, (0.4, 0.4, 1.7))]))
    map_world(occ, with_person, np.array([[0.0, 0.0, SENSOR_Z], [0.2, 0.2, SENSOR_Z]]), azimuth_steps=540)
    occ.refresh()
    here = 0.1 * first
    res = planner.plan(pose_at(here[0], here[1], 0.0, 1.5), tgt(1.5))  # long before it is overdue
    assert res.mode == PlannerMode.GIVE_WAY and "out of its way" in res.reason, res.reason
    second = res.reference.poses_xyyaw[-1, :2]
    d1, d2 = first - here, second - here
    angle = np.arccos(np.clip(np.dot(d1, d2) / (np.linalg.norm(d1) * np.linalg.norm(d2)), -1, 1))
    assert angle >= np.pi / 4 - 1e-6
    assert clear_of_boxes(res.reference.poses_xyyaw[:, :2], BoxWorld(with_person.boxes_m[-1:]),
                          RADIUS - CFG.occupancy.resolution_m)


def test_give_way_needs_room_to_turn_at_its_end_point() -> None:
    """The give-way step turns the robot toward the target as it goes, and a turning trot's
    feet reach past the 0.3 m footprint circle: the end point needs the footprint plus
    SEARCH's turning margin (0.45 m). Here the first choice, square to the target's path,
    ends 0.36 m from a block: the footprint alone would pass it (the map's cells quantise
    its clearance to 0.3 m), the turning margin sends the step another way."""
    sc = CFG.scoring
    need = RADIUS + CFG.escape.turn_clearance_margin_m
    y_block = -sc.give_way_step_m - 0.36
    world = box_world(np.array([-0.6, y_block - 0.6, 0.0, 0.6, y_block, 0.8]))
    occ = build_map(world, [(-4.0, 0.0), (0.0, 0.0), (4.0, 0.0), (0.0, -1.0)])
    _, clr_first = occ.grid.lookup(np.array([[0.0, -sc.give_way_step_m]]))
    assert RADIUS <= clr_first[0] < need  # the case the margin is for
    coming = TargetState(1.0, TrackStatus.VISIBLE, np.array([0.9, 0.3, 0.3]), np.array([-0.5, 0.0, 0.0]),
                         np.eye(6), 1.0, np.array([0.9, 0.3, 0.3]))
    res = Planner.from_config(CFG, occ).plan(pose_at(0.0, 0.0, 0.0, 1.0), coming)
    assert res.mode == PlannerMode.GIVE_WAY
    goal = res.reference.poses_xyyaw[-1, :2]
    assert occ.grid.lookup(goal[None])[1][0] >= need
    # Against the true block, with one map cell of quantisation allowed.
    assert clear_of_boxes(res.reference.poses_xyyaw[:, :2], world, need - CFG.occupancy.resolution_m)
    assert np.linalg.norm(goal - [0.9, 0.3]) >= np.hypot(0.9, 0.3) + 0.3  # it still opens the gap


def test_astar_keeps_off_obstacles_where_there_is_room() -> None:
    """Passing a block with open floor beside it, the recovery path keeps the turning margin
    (0.45 m) from it; with the preference off, A* hugs the footprint limit (0.3 m)."""
    from msotq.planning.recovery import plan_path

    world = box_world(np.array([-0.5, -0.5, 0.0, 0.5, 0.5, 0.8]))
    occ = build_map(world, [(-3.0, 0.0), (3.0, 0.0), (0.0, 2.0), (0.0, -2.0)])
    rc = CFG.recovery
    start, goal = np.array([-3.0, 0.3]), np.array([3.0, 0.3])
    hug = plan_path(occ.grid, start, goal, RADIUS, rc.unknown_cell_cost)
    keep = plan_path(occ.grid, start, goal, RADIUS, rc.unknown_cell_cost,
                     comfort_clearance_m=rc.comfort_clearance_m, near_obstacle_cost=rc.near_obstacle_cost)
    assert occ.grid.lookup(hug)[1].min() < rc.comfort_clearance_m
    assert occ.grid.lookup(keep)[1].min() >= rc.comfort_clearance_m
    assert clear_of_boxes(keep, world, rc.comfort_clearance_m - CFG.occupancy.resolution_m)
    # The detour is short: a few cells, not a way round the arena.
    length = lambda p: float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))  # noqa: E731
    assert length(keep) < length(hug) + 0.5


def test_escape_steps_clear_of_the_dead_end_before_turning() -> None:
    """As above, but 0.4 m from the dead end's wall (sweep seed 5, 2026-12-13: turning in
    place toward the A* path beside a block): ESCAPE first steps back to where a turn has
    room (the footprint plus the turning margin), then turns. (TRACK's turn toward a goal
    behind steps clear the same way and comes first with the defaults: switched off here, to
    test ESCAPE.)"""
    world = box_world(wall(1.0, -0.9, 1.0, 0.9), wall(-3.0, 0.9, 1.0, 0.9), wall(-3.0, -0.9, 1.0, -0.9))
    occ = build_map(world, [(0.0, 0.0), (-2.0, 0.0)])
    default = Planner.from_config(CFG, occ).plan(pose_at(0.5, 0.0, 0.0), target_at(-5.0, 0.0))
    assert default.mode == PlannerMode.TRACK and "stepping away" in default.reason
    planner = Planner.from_config(CFG.model_copy(update={"scoring": CFG.scoring.model_copy(
        update={"turn_in_place_beyond_deg": 180.0})}), occ)
    tgt = target_at(-5.0, 0.0)
    res = planner.plan(pose_at(0.5, 0.0, 0.0), tgt)
    assert res.mode == PlannerMode.ESCAPE and "stepping away" in res.reason
    poses = res.reference.poses_xyyaw
    assert poses[-1, 0] < 0.5 - 0.3 and np.allclose(poses[:, 2], 0.0)  # straight back, heading kept
    assert clear_of_boxes(poses[:, :2], world, RADIUS)
    res = planner.plan(pose_at(0.0, 0.0, 0.0, 0.1), target_at(-5.0, 0.0, t=0.1))
    assert res.mode == PlannerMode.ESCAPE and "turning" in res.reason


def test_give_way_steps_through_a_pinch_rather_than_hold_still() -> None:
    """The A1 0.35 m from obstacles, the waiting target 0.8 m south: the only way that opens
    the gap runs west through a pinch of 0.3 m clearance (the footprint, less than where the
    robot stands) to an end point with 0.35 m (the footprint, short of the turning margin).
    The step is taken: holding still there deadlocked sweep seed 1 for 100 s, the Husky
    waiting for the A1 to move. (A hand-made clearance field: these exact values do not come
    out of a scanned map's 0.2 m cells.)"""
    g = open_grid()
    g.clearance_m[:] = 0.1  # everywhere else too close to step to
    cell = lambda x, y: tuple(int(v) for v in g.cell_of(np.array([x, y]))[:2])  # noqa: E731
    g.clearance_m[cell(0.1, 0.1)] = 0.35
    for x in (-0.1, -0.3, -0.5, -0.7):
        g.clearance_m[cell(x, 0.1)] = 0.30
    g.clearance_m[cell(-0.9, 0.1)] = 0.35
    occ = OccupancyMap.from_config(CFG.occupancy)
    occ.grid = g
    res = Planner.from_config(CFG, occ).plan(pose_at(0.1, 0.1, np.pi / 2, 1.0), target_at(0.1, -0.7, t=1.0))
    assert res.mode == PlannerMode.GIVE_WAY and "stepping out of its way" in res.reason
    end = res.reference.poses_xyyaw[-1, :2]
    assert end[0] < 0.1 - 0.5 and abs(end[1] - 0.1) < 1e-6  # west, through the pinch


def test_give_way_takes_a_half_step_in_a_pocket_rather_than_hold_still() -> None:
    """The waiting target 0.8 m south, a block to the west and walls 1.2 m north and east:
    every full 1 m step that opens the gap ends too close to a wall, so the planner used to
    hold still, and the target waited for it (closed-loop seed 6, 2026-12-22: 150 s). Now
    half a step is taken, north, which opens the gap by its 0.3 m."""
    world = box_world(np.array([-1.6, -1.5, 0.0, -0.9, 1.5, 0.8]),  # the block, west
                      np.array([-1.6, 1.1, 0.0, 1.6, 1.3, 0.8]),  # north
                      np.array([1.1, -1.5, 0.0, 1.3, 1.3, 0.8]))  # east
    occ = build_map(world, [(0.0, 0.0), (0.0, 0.6), (0.6, 0.0)])
    step_m = CFG.scoring.give_way_step_m
    for deg in (90.0, 30.0, 0.0, -30.0):  # the full steps the planner tries (west is blocked): no room
        end = step_m * np.array([np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))])
        assert occ.grid.lookup(end[None])[1][0] < RADIUS, deg
    target = target_at(0.0, -0.8, t=1.0)
    res = Planner.from_config(CFG, occ).plan(pose_at(0.0, 0.0, -np.pi / 2, 1.0), target)
    assert res.mode == PlannerMode.GIVE_WAY and "stepping out of its way" in res.reason, res.reason
    end = res.reference.poses_xyyaw[-1, :2]
    assert np.linalg.norm(end) == pytest.approx(0.5 * step_m, abs=1e-6)
    assert np.linalg.norm(end - [0.0, -0.8]) >= 0.8 + 0.3
    assert clear_of_boxes(res.reference.poses_xyyaw[:, :2], world, RADIUS - CFG.occupancy.resolution_m)


# The A1's outline standing (its links' bounding boxes): x -0.35..+0.23 m, y ±0.15 m.
A1_OUTLINE_BODY = np.array([(x, y) for x in np.linspace(-0.35, 0.23, 13) for y in np.linspace(-0.15, 0.15, 7)])


def outline_clearance(world: BoxWorld, poses_xyyaw: np.ndarray) -> float:
    """The least distance (m) from the A1's outline at these poses to the true boxes."""
    c, s = np.cos(poses_xyyaw[:, 2]), np.sin(poses_xyyaw[:, 2])
    b = world.boxes_m
    least = np.inf
    for ox, oy in A1_OUTLINE_BODY:
        p = poses_xyyaw[:, :2] + np.column_stack([c * ox - s * oy, s * ox + c * oy])
        dx = np.maximum(0.0, np.maximum(b[None, :, 0] - p[:, None, 0], p[:, None, 0] - b[None, :, 3]))
        dy = np.maximum(0.0, np.maximum(b[None, :, 1] - p[:, None, 1], p[:, None, 1] - b[None, :, 4]))
        least = min(least, float(np.hypot(dx, dy).min()))
    return least


def test_body_discs_keep_the_a1_outline_off_a_corner_it_turns_round() -> None:
    """Turning left round a wall's end: with the base disc alone, valid trajectories bring the
    A1's rear within 0.1 m of the true wall (the rear cuts inside the base's path); with the
    discs along the body every valid one keeps the whole outline 0.15 m off it. (0.15 m: the
    discs' margin round the outline is 0.15 m, the map's 0.2 m cells take up to a cell of that
    back, and this scene measures 0.21 m.)"""
    world = box_world(wall(1.0, 0.45, 1.0, 4.0))
    occ = build_map(world, [(0, 0), (0.5, -1.0), (2.0, -0.5)])
    lib = Planner.from_config(CFG, occ).library
    pose = np.array([0.6, 0.0, 0.0])
    least = {}
    for offsets in ((), CFG.scoring.footprint_offsets_m):
        M = score_matrix(lib, occ.grid, pose, np.zeros(3), CFG.scoring.model_copy(update={"footprint_offsets_m": offsets}))
        rows, cols = np.nonzero(M > 0)
        assert rows.size > 0  # the robot can still go on
        least[offsets] = min(outline_clearance(world, to_world(lib.poses_body[r, c], pose)) for r, c in zip(rows, cols))
    assert least[()] < 0.1
    assert least[CFG.scoring.footprint_offsets_m] >= 0.15


def test_a_robot_backed_up_to_a_wall_can_still_walk_away() -> None:
    """The rear disc already inside the footprint at the start (a wall 0.35 m behind the
    base, at the rear knees): trajectories that do not bring it nearer stay valid, so the
    planner tracks instead of escaping."""
    world = box_world(wall(-0.45, -3.0, -0.45, 3.0))
    occ = build_map(world, [(0, 0), (1.0, 1.0), (1.0, -1.0)])
    res = Planner.from_config(CFG, occ).plan(pose_at(0.0, 0.0, 0.0), target_at(4.0, 1.0))
    assert res.mode == PlannerMode.TRACK
    assert res.reference.poses_xyyaw[-1, 0] > 1.0  # walking away from the wall


def test_a_target_behind_is_turned_to_in_place_not_looped_round_to() -> None:
    """The target 3 m straight behind on open floor: every trajectory of the fan ends within
    90° of the heading and would carry the robot away on a wide arc, so TRACK turns in place
    toward it (the position held, the yaw going its shorter way round); at 30° off, within
    the 40° to which such a turn goes on, TRACK scores the library as usual."""
    world = box_world()
    occ = build_map(world, [(0, 0), (-2.0, 0.0), (2.0, 0.0)])
    planner = Planner.from_config(CFG, occ)
    res = planner.plan(pose_at(0.0, 0.0, 0.0), target_at(-3.0, 0.3))
    assert res.mode == PlannerMode.TRACK and res.scores is None
    poses = res.reference.poses_xyyaw
    assert np.allclose(poses[:, :2], 0.0)
    assert poses[-1, 2] == pytest.approx(np.arctan2(0.3, -3.0), abs=1e-6)  # +174°: turning left
    assert np.all(np.diff(poses[:, 2]) >= 0.0)
    off = np.deg2rad(30.0)
    res = planner.plan(pose_at(0.0, 0.0, 0.0, t=0.1), target_at(3.0 * np.cos(off), 3.0 * np.sin(off), t=0.1))
    assert res.mode == PlannerMode.TRACK and res.scores is not None


@pytest.mark.parametrize("goal", ["prediction", "last_seen"])
def test_recovery_goes_to_the_prediction_or_to_the_last_seen_position(goal: str) -> None:
    """LOST on open floor, last seen 3 m ahead and predicted 3 m on from there: RECOVER's A*
    path ends at the last seen position by default (`recovery.goal: last_seen`) and at the
    prediction with `recovery.goal: prediction`."""
    world = box_world()
    occ = build_map(world, [(0, 0), (3.0, 0.0), (5.0, 0.0)])
    cfg = CFG.model_copy(update={"recovery": CFG.recovery.model_copy(update={"goal": goal})})
    seen, predicted = np.array([3.0, 0.0, 0.3]), np.array([6.0, 0.0, 0.3])
    tgt = TargetState(0.0, TrackStatus.LOST, predicted, np.array([1.0, 0.0, 0.0]), np.eye(6), -3.0, seen)
    res = Planner.from_config(cfg, occ).plan(pose_at(0, 0, 0), tgt)
    assert res.mode == PlannerMode.RECOVER
    want = predicted if goal == "prediction" else seen
    assert np.linalg.norm(res.path_xy[-1] - want[:2]) <= 0.3


def _search_until_finished(planner: Planner, lost: TargetState, here: np.ndarray, t_max_s: float = 120.0):
    """Plan on from `here`; the robot "walks" each RECOVER path to its end at once. Returns the
    last result, the RECOVER goals in order, the robot's position and the time."""
    t, goals = 0.0, []
    while t < t_max_s:
        res = planner.plan(pose_at(here[0], here[1], 0.0, t), lost)
        if res.mode == PlannerMode.RECOVER:
            goals.append(res.path_xy[-1].copy())
            here = res.path_xy[-1].copy()
        if "search finished" in res.reason:
            break
        t += 0.1
    return res, goals, here, t


def test_the_pursuit_turns_along_a_wall_it_would_cross() -> None:
    """Lost 2 m short of the arena's east wall, driving at it: each pursuit round's goal turns
    aside along the wall (the target did), inside the arena and off the wall by the footprint,
    rather than beyond the wall, where there is no path and the search would end."""
    world = box_world()
    occ = build_map(world, [(0.0, 0.0), (4.0, 0.0), (6.0, 3.0), (6.0, -3.0)])
    planner = Planner.from_config(CFG, occ)
    p = np.array([A - 2.0, 0.0, 0.3])
    lost = TargetState(0.0, TrackStatus.LOST, p, np.array([0.5, 0.0, 0.0]), np.eye(6), -5.0, p)
    res, goals, _, _ = _search_until_finished(planner, lost, p[:2].copy())
    assert "search finished" in res.reason
    assert len(goals) == CFG.recovery.max_search_rounds - 1  # every round went on
    prev = p[:2]
    for g in goals:
        assert clear_of_boxes(g[None], world, RADIUS - CFG.occupancy.resolution_m)
        # a step of pursue_step_m from the last goal (within an A* cell), not back the way it came
        assert abs(np.linalg.norm(g - prev) - CFG.recovery.pursue_step_m) <= 2 * CFG.occupancy.resolution_m
        assert float(np.dot(g - prev, [1.0, 0.0])) >= -CFG.occupancy.resolution_m
        prev = g
    assert abs(goals[-1][1]) > 2.0  # along the wall


def test_watching_starts_on_open_ground_not_in_a_corner() -> None:
    """A stopped target lost in a corner: after the scan there, the robot walks to open ground
    (clearance ≥ watch_clearance_m) before it watches, turning in place; with
    `watch_clearance_m: None` it watches from the corner."""
    world = box_world()
    occ = build_map(world, [(-6.0, -6.0), (-4.0, -4.0), (-2.0, -6.0), (-6.0, -2.0)])
    rc = CFG.recovery
    corner = np.array([-A + 0.9, -A + 0.9, 0.3])  # room to scan, little to see
    lost = TargetState(0.0, TrackStatus.LOST, corner, np.zeros(3), np.eye(6), -5.0, corner)
    planner = Planner.from_config(CFG, occ)
    res, _, _, t = _search_until_finished(planner, lost, corner[:2].copy())
    assert res.mode == PlannerMode.SEARCH and "open ground" in res.reason
    end = res.path_xy[-1]
    assert np.linalg.norm(end - corner[:2]) <= rc.watch_radius_m + CFG.occupancy.resolution_m
    assert clear_of_boxes(end[None], world, rc.watch_clearance_m - CFG.occupancy.resolution_m)
    assert clear_of_boxes(res.path_xy, world, RADIUS - CFG.occupancy.resolution_m)
    res = planner.plan(pose_at(end[0], end[1], 0.0, t + 0.1), lost)  # there: watch, turning in place
    assert res.mode == PlannerMode.SEARCH and "watching" in res.reason
    assert np.allclose(res.reference.poses_xyyaw[:, :2], end[None], atol=1e-9)
    assert abs(res.reference.poses_xyyaw[-1, 2]) > 0.1
    cfg = CFG.model_copy(update={"recovery": rc.model_copy(update={"watch_clearance_m": None})})
    res, _, _, _ = _search_until_finished(Planner.from_config(cfg, occ), lost, corner[:2].copy())
    assert "watching" in res.reason
    assert np.allclose(res.reference.poses_xyyaw[:, :2], corner[None, :2], atol=1e-9)


def test_give_way_never_backs_the_a1s_rear_into_a_block() -> None:
    """In a corridor too narrow to step aside, a target 1 m ahead: GIVE_WAY may only back off
    as far as the A1's rear (0.35 m behind its centre) stays off the block behind it. The old
    check kept the centre 0.3 m off it, and backed the rear 0.1 m into the block (seed 9 at
    e951eb4, 2026-12-21); a block 0.25 m further back leaves room to back off the whole step.
    With the nearer block half a step fits (it held still there before the half step)."""
    rear_m = 0.35  # the A1's outline reaches x -0.35 m in the body frame
    for face_x, room in ((-1.25, False), (-1.5, True)):
        world = box_world(wall(-3.0, -0.75, 3.0, -0.75), wall(-3.0, 0.75, 3.0, 0.75),
                          wall(face_x - 0.1, -0.75, face_x - 0.1, 0.75))
        occ = build_map(world, [(0, 0), (-0.5, 0), (1.0, 0)])
        res = Planner.from_config(CFG, occ).plan(pose_at(0, 0, 0), target_at(1.0, 0.0))
        assert res.mode == PlannerMode.GIVE_WAY
        P = res.reference.poses_xyyaw
        rear = P[:, :2] - rear_m * np.column_stack([np.cos(P[:, 2]), np.sin(P[:, 2])])
        # 0.05 m: the outline off the block, with the leg swing's few centimetres to spare
        assert clear_of_boxes(rear, world, 0.05)
        assert "stepping out of its way" in res.reason
        step_m = CFG.scoring.give_way_step_m
        assert np.linalg.norm(P[-1, :2] - P[0, :2]) == pytest.approx(step_m if room else 0.5 * step_m, abs=1e-6)


def test_escape_scans_toward_the_target_again_after_another_mode() -> None:
    """Boxed in, no path: ESCAPE turns toward the target's side and on that way while it
    scans; once another mode has run between (TRACK turning in place toward a target behind),
    a new scan starts toward the target's side again, not the old way round. (Closed-loop
    seed 10, 2026-12-22: the old direction came back, away from the target, and the A1 swung
    to and fro between the two modes for 70 s.)"""
    world = box_world(wall(-1.0, -1.0, 1.0, -1.0), wall(-1.0, 1.0, 1.0, 1.0), wall(-1.0, -1.0, -1.0, 1.0),
                      wall(1.0, -1.0, 1.0, 1.0))
    occ = build_map(world, [(0.0, 0.0), (0.2, 0.1)])
    planner = Planner.from_config(_no_turn_in_place(120.0), occ)  # the targets on the sides stay ESCAPE's

    def turn(res) -> float:
        return float(res.reference.poses_xyyaw[-1, 2] - res.reference.poses_xyyaw[0, 2])

    res = planner.plan(pose_at(0.0, 0.0, 0.0, 0.0), target_at(0.0, 5.0, t=0.0))  # on the left
    assert res.mode == PlannerMode.ESCAPE and "scan" in res.reason and turn(res) > 0.5
    res = planner.plan(pose_at(0.0, 0.0, 0.0, 0.1), target_at(0.0, -5.0, t=0.1))  # same scan: on the same way
    assert res.mode == PlannerMode.ESCAPE and turn(res) > 0.5
    res = planner.plan(pose_at(0.0, 0.0, 0.0, 0.2), target_at(-5.0, -0.5, t=0.2))  # behind: TRACK turns to it
    assert res.mode == PlannerMode.TRACK and res.scores is None and turn(res) < -0.5
    res = planner.plan(pose_at(0.0, 0.0, 0.0, 0.3), target_at(0.0, -5.0, t=0.3))  # on the right
    assert res.mode == PlannerMode.ESCAPE and "scan" in res.reason and turn(res) < -0.5
