"""OctoMap wrapper (ray insertion, classification, pruning, .bt) and the peacock library."""

from __future__ import annotations

import numpy as np
import pyoctomap
import pytest

from msotq.config.planning import PlanningConfig
from msotq.control.model import rollout
from msotq.errors import InputError
from msotq.planning.occupancy import (BLOCKED, FREE, OCCUPIED, TRAV_UNKNOWN, TRAVERSABLE, UNKNOWN, OccupancyMap,
                                      classify_columns)
from msotq.planning.peacock import PeacockLibrary
from msotq.planning.synthetic import BoxWorld, cast_rays, lidar_directions, wall
from msotq.types import LidarScan, PoseEstimate

CFG = PlanningConfig()


def small_map() -> OccupancyMap:
    cfg = CFG.occupancy.model_copy(update={"bounds_min_m": (-6.0, -6.0, -0.4), "bounds_max_m": (6.0, 6.0, 1.2)})
    return OccupancyMap.from_config(cfg)


def test_classify_columns() -> None:
    # Below the floor: -0.3; floor band: -0.1 and 0.1; body: 0.3 (and 0.5 above it).
    z = np.array([-0.3, -0.1, 0.1, 0.3, 0.5])
    cols = np.array([
        [[UNKNOWN, OCCUPIED, FREE, FREE, FREE]],  # floor seen, body free
        [[UNKNOWN, OCCUPIED, FREE, OCCUPIED, FREE]],  # obstacle in the body volume
        [[FREE, FREE, FREE, FREE, FREE]],  # rays went on below the floor: a hole three columns wide
        [[FREE, FREE, FREE, FREE, FREE]],
        [[FREE, FREE, FREE, FREE, FREE]],
        [[UNKNOWN, UNKNOWN, UNKNOWN, UNKNOWN, UNKNOWN]],
    ]).reshape(6, 1, 5)
    out = classify_columns(cols, z, 0.0, 0.15, 0.45)
    assert out[0, 0] == TRAVERSABLE and out[1, 0] == BLOCKED
    # A hole's edge column borrows ground from its neighbour; beyond it, blocked.
    assert out[2, 0] == TRAVERSABLE
    assert out[3, 0] == BLOCKED and out[4, 0] == BLOCKED
    alone = classify_columns(cols[5:], z, 0.0, 0.15, 0.45)
    assert alone[0, 0] == TRAV_UNKNOWN


def test_floor_band_freed_by_grazing_rays_is_not_a_drop() -> None:
    """A floor band seen free, nothing below it seen: rays that end on the floor cross the
    band at a grazing angle over their last metre, wider than the gap a ring's neighbours
    cover beyond 3 m. Not a drop (a closed loop blocked most of the floor that way)."""
    z = np.array([-0.3, -0.1, 0.1, 0.3, 0.5])
    ring = [[UNKNOWN, OCCUPIED, FREE, FREE, FREE]]
    between = [[UNKNOWN, FREE, FREE, FREE, FREE]]
    cols = np.array([ring, between, between, between, ring]).reshape(5, 1, 5)
    out = classify_columns(cols, z, 0.0, 0.15, 0.45)
    assert out[0, 0] == out[1, 0] == out[3, 0] == out[4, 0] == TRAVERSABLE
    assert out[2, 0] == TRAV_UNKNOWN  # no ground seen near it, but no drop either


def test_lidar_rings_on_a_flat_floor_leave_no_drops() -> None:
    """A 16-beam LiDAR 0.43 m above a flat floor, scanned through the OctoMap: no column is
    blocked (there is nothing but floor), and the floor near the robot is traversable."""
    occ = small_map()
    world = BoxWorld(np.array([wall(30.0, 30.0, 30.1, 30.1)]))  # out of range: the floor alone
    origin = np.array([0.0, 0.0, 0.43])
    pts = cast_rays(world, origin, lidar_directions(azimuth_steps=360), 10.0)
    occ.update(pts, origin)
    cls, _ = occ.grid.lookup(np.array([[x, 0.0] for x in np.arange(-5.0, 5.01, 0.1)]))
    assert not np.any(cls == BLOCKED)
    near, _ = occ.grid.lookup(np.array([[1.6, 0.0], [0.0, 2.0], [-2.2, 0.0]]))
    assert np.all(near == TRAVERSABLE)


def test_scan_through_pose_lands_in_world() -> None:
    """A wall 3 m ahead of a robot at (1, 2) facing +y shows up at y = 5 in the world."""
    world_in_sensor = BoxWorld(np.array([wall(3.0, -1.0, 3.0, 1.0)]))  # x = 3 m ahead of the sensor
    pts = cast_rays(world_in_sensor, np.zeros(3), lidar_directions(azimuth_steps=360), 10.0)
    scan = LidarScan(0.0, pts, np.zeros(len(pts)), np.zeros(len(pts)), np.zeros(len(pts), np.uint16))
    T = np.eye(4)
    T[:2, :2] = [[0, -1], [1, 0]]  # yaw +90°
    T[:3, 3] = (1.0, 2.0, 0.35)
    occ = small_map()
    occ.update_from_scan(scan, PoseEstimate(0.0, T), np.eye(4))
    assert occ.occupancy_at(np.array([[1.0, 4.95, 0.4]]))[0] == OCCUPIED
    assert occ.occupancy_at(np.array([[1.0, 3.5, 0.4]]))[0] == FREE  # the ray passed here
    assert occ.occupancy_at(np.array([[-3.0, -3.0, 0.4]]))[0] == UNKNOWN  # never seen


def test_rays_clear_a_removed_obstacle_and_respect_max_range() -> None:
    occ = small_map()
    o = np.array([0.0, 0.0, 0.4])
    occ.update(np.array([[2.0, 0.0, 0.4]]), o)
    assert occ.occupancy_at(np.array([[2.0, 0.0, 0.4]]))[0] == OCCUPIED
    for _ in range(6):  # the obstacle is gone: returns from behind it clear the cell
        occ.update(np.array([[4.0, 0.0, 0.4]]), o)
    assert occ.occupancy_at(np.array([[2.0, 0.0, 0.4]]))[0] == FREE
    cfg = CFG.occupancy.model_copy(update={"max_range_m": 3.0, "bounds_min_m": (-6.0, -6.0, -0.4),
                                           "bounds_max_m": (6.0, 6.0, 1.2)})
    short = OccupancyMap.from_config(cfg)
    short.update(np.array([[5.0, 0.0, 0.4]]), o)
    assert short.occupancy_at(np.array([[5.0, 0.0, 0.4]]))[0] == UNKNOWN  # beyond max range: not a hit
    assert short.occupancy_at(np.array([[2.0, 0.0, 0.4]]))[0] == FREE  # but the ray clears up to it
    # A noisier sensor's cloud (the depth camera) can stop its rays shorter than the map's
    # cut-off, and the cache (`_core.ray_cells`) follows the tree.
    occ = small_map()
    occ.update(np.array([[5.0, 0.0, 0.4], [0.0, 3.0, 0.4]]), o, max_range_m=4.0)
    occ.refresh()
    probe = np.array([[5.0, 0.0, 0.4], [3.5, 0.0, 0.4], [4.5, 0.0, 0.4], [0.0, 3.0, 0.4]])
    assert occ.occupancy_at(probe).tolist() == [UNKNOWN, FREE, UNKNOWN, OCCUPIED]
    assert [occ.tree.getLabels(probe[i:i + 1])[0] for i in range(4)] == occ.occupancy_at(probe).tolist()



def test_tracked_target_points_stay_out_of_the_map() -> None:
    """The points around the tracked target are left out, so a moving target leaves no
    trail of occupied cells; every other hit of the same cloud goes in."""
    occ = small_map()
    o = np.array([0.0, 0.0, 0.4])
    target = np.array([[2.0, 0.0, 0.3], [2.3, 0.2, 0.4], [1.85, -0.25, 0.35]])
    wall_pt = np.array([[4.0, 3.0, 0.4]])
    occ.update(np.vstack([target, wall_pt]), o, exclude_xy_m=np.array([2.05, 0.0]), exclude_radius_m=0.75)
    assert np.all(occ.occupancy_at(target) != OCCUPIED)
    assert occ.occupancy_at(wall_pt)[0] == OCCUPIED
    occ.update(target, o)  # no exclusion: the same points are hits
    assert np.all(occ.occupancy_at(target) == OCCUPIED)


def test_the_exclusion_can_stop_above_the_targets_height() -> None:
    """With `exclude_below_z_m` (`Mission` passes the target's height plus
    `mission.target_map_exclusion_top_margin_m`), a block beside the track goes into the map
    above that height, where nothing is the target, and stays out below it, as the target does."""
    occ = small_map()
    o = np.array([0.0, 0.0, 0.4])
    target = np.array([[2.0, 0.0, 0.3], [2.3, 0.2, 0.4], [1.85, -0.25, 0.35]])
    block_face = np.array([[2.7, 0.5, z] for z in (0.15, 0.3, 0.45, 0.65, 0.85)])
    occ.update(np.vstack([target, block_face]), o, exclude_xy_m=np.array([2.05, 0.0]), exclude_radius_m=1.1,
               exclude_below_z_m=0.51)
    assert np.all(occ.occupancy_at(target) != OCCUPIED)
    assert np.all(occ.occupancy_at(block_face[:3]) != OCCUPIED)
    assert np.all(occ.occupancy_at(block_face[3:]) == OCCUPIED)


def test_the_default_exclusion_keeps_a_target_out_whose_track_is_off_by_its_error_near_the_robot() -> None:
    """`Mission` excludes `mission.target_map_exclusion_radius_m` around the track. With the
    track 0.44 m off the target's centre (its 95th-percentile error within 1.5 m of the A1 in
    the closed loop: the config's comment), no point of the target's outline may go into the
    map, whichever way the error points: a mapped corner is an obstacle beside a waiting
    target that blocks every way out of its path."""
    from msotq.config import load_config

    cfg = load_config()
    length_m, width_m = cfg.perception.target.target_length_m, cfg.perception.target.target_width_m
    u = np.linspace(-0.5, 0.5, 21)
    outline = np.vstack([np.column_stack([u * length_m, np.full_like(u, s * width_m / 2)]) for s in (-1, 1)]
                        + [np.column_stack([np.full_like(u, s * length_m / 2), u * width_m]) for s in (-1, 1)])
    yaw = np.radians(30.0)
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    centre = np.array([2.5, 0.0])
    points = np.column_stack([outline @ R.T + centre, np.full(len(outline), 0.3)])
    o = np.array([0.0, 0.0, 0.4])
    for err_yaw in np.radians(np.arange(0.0, 360.0, 15.0)):
        occ = small_map()
        track_xy = centre + 0.44 * np.array([np.cos(err_yaw), np.sin(err_yaw)])
        occ.update(points, o, exclude_xy_m=track_xy, exclude_radius_m=cfg.mission.target_map_exclusion_radius_m)
        assert np.all(occ.occupancy_at(points) != OCCUPIED), np.degrees(err_yaw)


def test_a_copy_of_the_cache_answers_for_the_map_as_it_was() -> None:
    """What `Mission`'s LiDAR search asks: the world before the target went out of sight.
    A copy taken then still reads the target's later cells as it read them, while the map
    now holds them; and a copy of another shape is refused."""
    occ = small_map()
    o = np.array([0.0, 0.0, 0.4])
    occ.update(np.array([[4.0, 3.0, 0.4]]), o)
    occ.refresh()
    before = occ.cells.copy()
    target = np.array([[2.0, 0.0, 0.3], [2.3, 0.2, 0.4]])
    occ.update(target, o)
    occ.refresh()
    assert np.all(occ.occupancy_at(target) == OCCUPIED)
    assert np.all(occ.occupancy_at(target, before) != OCCUPIED)
    assert occ.occupancy_at(np.array([[4.0, 3.0, 0.4]]), before)[0] == OCCUPIED
    with pytest.raises(InputError, match="'cells'"):
        occ.occupancy_at(target, before[:-1])


def test_the_floors_cells_can_be_left_out_of_what_is_occupied() -> None:
    """What `Mission` gives the LiDAR follower as the static world: the ground's hits make the
    cells that reach down to the floor occupied, and with the pose's z a few centimetres low
    the target's lowest points fall in them. Above `above_z_m` (the floor plus the ground
    clearance), a cell that reaches the floor is not counted; a block's cell above it is."""
    occ = small_map()  # cells from z = -0.4 in 0.2 m steps; the floor here is at z = -0.3
    o = np.array([0.0, 0.0, 0.13])
    xs, ys = np.meshgrid(np.arange(1.0, 3.5, 0.1), np.arange(-0.5, 0.5, 0.1))
    floor_hits = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, -0.3)])
    block = np.array([[3.0, 0.0, -0.1], [3.0, 0.0, 0.1]])
    occ.update(np.vstack([floor_hits, block]), o)
    husky_low = np.array([[2.0, 0.0, -0.22]])  # 0.14 m above the floor: the Husky's lowest points
    assert occ.occupied_above(husky_low)[0] and occ.occupied_above(block).all()
    above_z_m = -0.3 + 0.06
    assert not occ.occupied_above(husky_low, above_z_m)[0]
    assert occ.occupied_above(block, above_z_m).all()
    # As `occupancy_at`, it answers for an earlier copy of the cache too.
    assert not occ.occupied_above(block, above_z_m, np.full_like(occ.cells, FREE)).any()


def test_prune_and_bt_export_keep_the_map(tmp_path) -> None:
    world = BoxWorld(np.array([wall(2.0, -1.0, 2.0, 1.0), wall(-3.0, -2.0, 3.0, -2.0)]))
    occ = small_map()
    for o in ([0.0, 0.0, 0.35], [0.5, 0.5, 0.35]):
        occ.update(cast_rays(world, np.array(o), lidar_directions(azimuth_steps=360), 8.0), np.array(o))
    before = occ.cells.copy()
    occ.prune()
    occ.rebuild()
    np.testing.assert_array_equal(occ.cells, before)
    leaves = occ.tree.getNumLeafNodes()
    p = occ.write_bt(tmp_path / "map.bt")
    assert occ.tree.getNumLeafNodes() == leaves  # the live tree is not converted in place
    loaded = pyoctomap.OcTree(str(p).encode())
    probe = np.array([1.9, 0.0, 0.4])
    node = loaded.search(probe)
    assert node is not None and loaded.isNodeOccupied(node)
    free = loaded.search(np.array([1.0, 0.0, 0.4]))
    assert free is not None and not loaded.isNodeOccupied(free)


def test_lazy_inner_updates_give_the_same_map(tmp_path) -> None:
    """Insertion with OctoMap's lazy_eval (the default) against inner nodes updated at once:
    the same scans, including an obstacle taken away and scanned again, give the same cache
    cell for cell, and the lazy tree's .bt export reads back with the same leaves' states."""
    world = BoxWorld(np.array([wall(2.0, -1.0, 2.0, 1.0), wall(-3.0, -2.0, 3.0, -2.0)]))
    moved = BoxWorld(world.boxes_m[1:])
    maps = {lazy: OccupancyMap.from_config(small_map().cfg.model_copy(update={"lazy_inner_updates": lazy}))
            for lazy in (False, True)}
    for n, o in enumerate(([0.0, 0.0, 0.35], [0.5, 0.5, 0.35], [0.0, -0.5, 0.35])):
        w = world if n < 2 else moved
        for occ in maps.values():
            occ.update(cast_rays(w, np.array(o), lidar_directions(azimuth_steps=360), 8.0), np.array(o))
    np.testing.assert_array_equal(maps[True].cells, maps[False].cells)
    assert np.count_nonzero(maps[True].cells == OCCUPIED) > 50
    loaded = pyoctomap.OcTree(str(maps[True].write_bt(tmp_path / "lazy.bt")).encode())
    check = OccupancyMap.from_config(maps[True].cfg)
    check.tree = loaded
    check.rebuild()
    np.testing.assert_array_equal(check.cells, maps[False].cells)


def test_incremental_cache_equals_a_full_leaf_walk() -> None:
    """The incremental cache against the reference (every leaf of the tree read back):
    scans from several places, two insertions per refresh, an obstacle that is removed and
    scanned again, rays cut at the maximum range and a short-range depth-like cloud; the
    two must agree cell for cell (exactly: both hold OctoMap's own states)."""
    from msotq.planning.synthetic import arena

    world = arena(12.0, blocks=8, seed=3)
    cfg = CFG.occupancy.model_copy(update={"bounds_min_m": (-8.0, -8.0, -0.4), "bounds_max_m": (8.0, 8.0, 1.2),
                                           "max_range_m": 6.0})
    occ = OccupancyMap.from_config(cfg)
    ref = OccupancyMap.from_config(cfg)
    rng = np.random.default_rng(0)
    dirs = lidar_directions(azimuth_steps=360)
    moved = BoxWorld(world.boxes_m[:-1])  # the last block taken away
    for n, o in enumerate(rng.uniform([-4, -4, 0.2], [4, 4, 0.5], (6, 3))):
        w = world if n < 3 else moved
        occ.update(cast_rays(w, o, dirs, 9.0), o, refresh=n % 2 == 1)  # some beyond max range
        cam = rng.normal(size=(400, 3)) * [0.3, 0.3, 0.1] + o + [1.5, 0.0, -0.2]
        occ.update(cam, o, refresh=False)
        if n % 2 == 1:
            occ.refresh()
            ref.tree = occ.tree
            ref.rebuild()
            assert np.count_nonzero(occ.cells != UNKNOWN) > 1000
            np.testing.assert_array_equal(occ.cells, ref.cells)
            np.testing.assert_array_equal(occ.grid.classes, ref.grid.classes)
            from msotq.planning.occupancy import clearance_field

            np.testing.assert_array_equal(occ.grid.clearance_m,
                                          clearance_field(occ.grid.classes, cfg.resolution_m, cfg.clearance_cap_m))


def test_incremental_clearance_equals_the_full_field() -> None:
    """The capped clearance recomputed around changed blocked cells equals the full EDT
    capped the same way, after random changes (some near the grid's edges)."""
    from msotq.planning.occupancy import clearance_field, update_clearance

    rng = np.random.default_rng(4)
    classes = np.where(rng.random((90, 70)) < 0.02, BLOCKED, TRAVERSABLE).astype(np.int8)
    clr = clearance_field(classes, 0.2, 1.0)
    for _ in range(6):
        before = classes == BLOCKED
        new = classes.copy()
        i, j = rng.integers(0, 90), rng.integers(0, 70)
        new[max(0, i - 2): i + 3, max(0, j - 1): j + 2] = BLOCKED if rng.random() < 0.6 else TRAVERSABLE
        clr = update_clearance(clr, before, new, 0.2, 1.0)
        classes = new
        np.testing.assert_array_equal(clr, clearance_field(classes, 0.2, 1.0))
    assert clr.max() == pytest.approx(1.0)


def test_ray_cells_rejects_bad_input() -> None:
    from msotq import _core

    good = dict(points=np.zeros((2, 3)), origin=np.ones(3), max_range_m=5.0, resolution_m=0.2,
                key_lo=[0, 0, 0], shape=[10, 10, 10], tolerance_m=1e-4)
    for over in (dict(points=np.zeros((2, 2))), dict(origin=np.array([np.nan, 0, 0])), dict(resolution_m=0.0),
                 dict(shape=[0, 10, 10]), dict(key_lo=[0, 0]), dict(tolerance_m=-1.0)):
        with pytest.raises(ValueError):
            _core.ray_cells(**{**good, **over})
    miss, hit, query = _core.ray_cells(**good)
    assert len(set(miss) & set(hit)) == 0 and len(set(hit) & set(query)) == 0


def test_update_rejects_bad_input() -> None:
    occ = small_map()
    with pytest.raises(InputError):
        occ.update(np.zeros((5, 2)), np.zeros(3))
    with pytest.raises(InputError):
        occ.update(np.zeros((5, 3)), np.array([np.nan, 0, 0]))


def test_peacock_library_within_limits_and_consistent() -> None:
    lib = PeacockLibrary.from_config(CFG.peacock, CFG.mpc)
    n_rows = len(CFG.peacock.speed_classes_mps) + len(CFG.peacock.lateral_rows_mps)
    assert lib.shape == (n_rows, 37) and lib.valid.all()
    v, s, w = lib.inputs[..., 0], lib.inputs[..., 1], lib.inputs[..., 2]
    m = CFG.mpc
    assert v.min() >= m.v_bounds_mps[0] and v.max() <= m.v_bounds_mps[1] + 1e-9
    assert np.abs(s).max() <= m.s_bounds_mps[1] and np.abs(w).max() <= m.omega_bounds_radps[1] + 1e-9
    # Mirror symmetry: column c and its mirror differ only in the sign of y and yaw (the
    # lateral rows s and -s mirror into each other).
    fwd = np.nonzero(lib.lateral_mps == 0)[0]
    np.testing.assert_allclose(lib.poses_body[fwd, 0, :, 1], -lib.poses_body[fwd, -1, :, 1], atol=1e-9)
    left, right = np.argmax(lib.lateral_mps), np.argmin(lib.lateral_mps)
    np.testing.assert_allclose(lib.poses_body[left, ::-1, :, 1], -lib.poses_body[right, :, :, 1], atol=1e-9)
    # End headings span −90°…+90°.
    np.testing.assert_allclose(lib.poses_body[1, [0, 18, 36], -1, 2], np.deg2rad([-90, 0, 90]), atol=1e-9)
    # The inputs drive the MPC's model along the poses (forward Euler on the sampled inputs:
    # within 0.15 m after 3.5–5 s is the discretisation, not a mismatch of the model).
    for r, c in [(0, 0), (1, 18), (2, 30)]:
        t = lib.t_s[r, c]
        x = rollout(np.zeros(3), lib.inputs[r, c, :-1], float(t[1] - t[0]))
        assert np.max(np.linalg.norm(x[:, :2] - lib.poses_body[r, c, 1:, :2], axis=1)) < 0.15
    # Cached: built once per configuration.
    assert PeacockLibrary.from_config(CFG.peacock, CFG.mpc) is lib


def test_depth_image_back_projects_through_the_pose() -> None:
    """A flat wall 2 m in front of the camera (optical z forward) lands 2 m ahead of it."""
    from msotq.types import CameraInfo, DepthImage

    info = CameraInfo(64, 48, np.array([[40.0, 0, 32], [0, 40.0, 24], [0, 0, 1]]))
    depth = np.full((48, 64), 2.0, np.float32)
    depth[:5] = np.nan  # no return
    occ = small_map()
    # optical frame → base: z_opt = x_base, x_opt = −y_base, y_opt = −z_base
    T_base_cam = np.eye(4)
    T_base_cam[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
    T_base_cam[:3, 3] = (0.0, 0.0, 0.4)
    occ.update_from_depth(DepthImage(0.0, depth), info, PoseEstimate(0.0, np.eye(4)), T_base_cam, stride=2)
    assert occ.occupancy_at(np.array([[2.05, 0.0, 0.4]]))[0] == OCCUPIED
    assert occ.occupancy_at(np.array([[1.0, 0.0, 0.4]]))[0] == FREE


def test_the_projections_dilation_is_scipys_3x3_maximum_filter() -> None:
    # classify_columns spreads ground returns to the neighbouring columns with a 3 x 3 OR;
    # scipy's maximum_filter (its 'reflect' edges add nothing to a maximum) is the reference.
    from scipy.ndimage import maximum_filter

    from msotq.planning.occupancy import _dilate3

    rng = np.random.default_rng(7)
    for shape in [(1, 1), (1, 7), (6, 1), (2, 2), (13, 9), (40, 40)]:
        for density in (0.02, 0.3):
            a = rng.random(shape) < density
            np.testing.assert_array_equal(_dilate3(a), maximum_filter(a, size=3))


def test_the_footprint_clears_a_phantom_under_the_robot_and_nothing_beyond() -> None:
    """A flat floor scanned through a pose pitched 3° nose down (a pitch error): the floor
    4–6 m ahead reads low, rays pass below it, and the map holds drops there; a floor return
    read high puts an obstacle in the body band. Where the robot then stands, its footprint
    makes the column traversable (floor under the feet, the body's volume free); the phantom
    columns beyond `footprint_radius_m` (and its floor's 3 × 3 neighbourhood) and a real
    wall stay as they were; and the cache still equals a full walk of the tree's leaves."""
    occ = small_map()
    world = BoxWorld(np.array([wall(1.0, 1.0, 1.4, 1.0)]))  # a wall 1 m to the left, 1–1.4 m ahead
    origin = np.array([0.0, 0.0, 0.43])
    pts = cast_rays(world, origin, lidar_directions(azimuth_steps=720), 10.0)
    pitch = np.deg2rad(3.0)
    R = np.array([[np.cos(pitch), 0.0, np.sin(pitch)], [0.0, 1.0, 0.0], [-np.sin(pitch), 0.0, np.cos(pitch)]])
    occ.update((pts - origin) @ R.T + origin, origin)
    occ.update(np.array([[4.1, -1.9, 0.3]]), origin)  # a return read high, in the body band
    drops = np.argwhere(occ.grid.classes == BLOCKED)
    centres = occ.grid.cell_centre(drops[:, 0], drops[:, 1])
    ahead = centres[(centres[:, 0] > 3.0) & (np.abs(centres[:, 1]) < 3.0)]
    assert len(ahead) > 5  # the phantoms this test is about
    stand = ahead[np.argmin(np.linalg.norm(ahead - [4.1, -1.9], axis=1))]
    T = np.eye(4)
    T[:3, 3] = (stand[0] + 0.03, stand[1] - 0.04, 0.3)
    before = occ.grid.classes.copy()
    assert occ.update_from_footprint(PoseEstimate(1.0, T)) >= 1
    cls, _ = occ.grid.lookup(T[:2, 3][None])
    assert cls[0] == TRAVERSABLE
    r = CFG.occupancy.footprint_radius_m
    ii, jj = np.meshgrid(np.arange(before.shape[0]), np.arange(before.shape[1]), indexing="ij")
    d = np.linalg.norm(occ.grid.cell_centre(ii.ravel(), jj.ravel()) - T[:2, 3], axis=1).reshape(before.shape)
    # The footprint's columns, and their neighbours, which borrow its floor (a 3 × 3 neighbourhood).
    reach_m = r + np.sqrt(2.0) * occ.cfg.resolution_m + 1e-9
    changed = occ.grid.classes != before
    assert changed.any() and np.all(d[changed] <= reach_m)
    far = d > reach_m
    np.testing.assert_array_equal(occ.grid.classes[far], before[far])
    assert occ.grid.lookup(np.array([[1.2, 0.9]]))[0][0] == BLOCKED  # the real wall's face
    ref = OccupancyMap.from_config(occ.cfg)
    ref.tree = occ.tree
    ref.rebuild()
    np.testing.assert_array_equal(occ.cells, ref.cells)
    off = occ.cfg.model_copy(update={"footprint_radius_m": 0.0})
    assert OccupancyMap.from_config(off).update_from_footprint(PoseEstimate(1.0, T)) == 0
    with pytest.raises(InputError, match="T_world_base"):
        occ.update_from_footprint(PoseEstimate(1.0, np.full((4, 4), np.nan)))
