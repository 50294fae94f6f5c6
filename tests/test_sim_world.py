"""World generator and target routes: seeded, free start poses, routes clear of obstacles."""

import numpy as np
import pytest

from msotq.config import load_config
from msotq.errors import SimError
from msotq.sim.target_motion import astar, drive_polyline, target_path
from msotq.sim.world_spec import Box, build_world_spec

SCENARIOS = ["default", "corridor", "blocks", "open"]
HUSKY_HALF_WIDTH_M = 0.34  # husky.urdf: 0.67 m over the wheels


def _cfg(scenario: str):
    return load_config(overrides={"sim": {"world": {"scenario": scenario}}}).sim


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_world_is_seeded_and_starts_are_free(scenario: str) -> None:
    cfg = _cfg(scenario)
    a, b = build_world_spec(cfg.world, 4), build_world_spec(cfg.world, 4)
    assert a == b
    assert build_world_spec(cfg.world, 5) != a or scenario == "corridor" and not a.blocks
    starts = np.array([a.a1_start_xyyaw[:2], a.husky_start_xyyaw[:2]])
    assert a.is_free(starts, 0.6).all()
    # The Husky starts about 3 m ahead of the A1 (along the A1's heading, +x).
    assert np.isclose(starts[1, 0] - starts[0, 0], 3.0) and np.isclose(starts[1, 1], starts[0, 1])
    # Long walls come in segments no longer than configured, so textures keep their detail.
    assert max(2 * w.half_extents_m[0] for w in a.walls) <= cfg.world.wall_segment_m + 1e-9
    pts = a.sample_free_points(200, np.random.default_rng(0), 0.5)
    assert a.is_free(pts, 0.5).all() and np.all(np.abs(pts) < cfg.world.arena_size_m / 2)


def test_box_contains_matches_brute_force() -> None:
    """The rotated-rectangle distance test against sampling the footprint densely."""
    b = Box((1.0, -2.0, 0.5), (0.8, 0.3, 0.5), 0.7)
    rng = np.random.default_rng(1)
    q = rng.uniform(-3, 3, (2000, 2)) + [1.0, -2.0]
    u, v = np.meshgrid(np.linspace(-0.8, 0.8, 161), np.linspace(-0.3, 0.3, 61))
    c, s = np.cos(0.7), np.sin(0.7)
    dense = np.column_stack([u.ravel() * c - v.ravel() * s + 1.0, u.ravel() * s + v.ravel() * c - 2.0])
    from scipy.spatial import cKDTree

    d = cKDTree(dense).query(q)[0]
    inside = b.contains_xy(q, 0.0)
    near = b.contains_xy(q, 0.25)
    # Away from the boundary (brute-force grid resolution 0.01 m), the two must agree.
    assert np.all(near[d < 0.22]) and not np.any(near[d > 0.28])
    assert np.all(~inside[d > 0.03])


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_target_route_never_crosses_obstacles(scenario: str, seed: int = 2) -> None:
    cfg = _cfg(scenario)
    spec = build_world_spec(cfg.world, seed)
    path, route = target_path(spec, cfg.target, np.random.default_rng(seed), 30.0)
    # Every pose of the drive (10 ms apart, < 1 cm at 1 m/s) clears every box by the Husky's
    # half width: the grid plan inflates by 0.55 m, less up to a cell diagonal of discretisation.
    assert spec.is_free(path.xy_m, HUSKY_HALF_WIDTH_M).all()
    assert path.duration_s >= 30.0
    assert path.v_mps.max() <= cfg.target.max_speed_mps + 1e-9
    moving = path.v_mps > 0
    assert moving.any() and (~moving).any()  # it drives and it stops/turns in place
    # Turns in place: heading changes while the speed is zero (abrupt turns).
    dyaw = np.abs(np.diff(path.yaw_rad))
    assert np.any((dyaw > 1e-3) & (path.v_mps[1:] == 0))


def test_scripted_route_is_followed_and_checked() -> None:
    cfg = _cfg("open")
    spec = build_world_spec(cfg.world, 1)
    wps = spec.sample_free_points(3, np.random.default_rng(3), 1.0)
    tcfg = cfg.target.model_copy(update={"scripted_waypoints_m": tuple(map(tuple, wps.tolist()))})
    path, route = target_path(spec, tcfg, np.random.default_rng(0), 5.0)
    for w in wps:  # the route passes through each scripted waypoint
        assert np.min(np.linalg.norm(route - w, axis=1)) < 1e-9
    bad = cfg.target.model_copy(update={"scripted_waypoints_m": ((spec.walls[0].center_m[0], spec.walls[0].center_m[1]),)})
    with pytest.raises(SimError, match="scripted_waypoints_m"):
        target_path(spec, bad, np.random.default_rng(0), 5.0)


def test_astar_against_brute_force_bfs() -> None:
    """A* path length equals the shortest 8-connected path found by Dijkstra over all cells."""
    import heapq

    rng = np.random.default_rng(0)
    occ = rng.random((30, 30)) < 0.25
    occ[0, 0] = occ[29, 29] = False
    path = astar(occ, (0, 0), (29, 29))
    dist = {(0, 0): 0.0}
    heap = [(0.0, (0, 0))]
    while heap:
        d, (i, j) = heapq.heappop(heap)
        if d > dist[(i, j)]:
            continue
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                ni, nj = i + di, j + dj
                if (di or dj) and 0 <= ni < 30 and 0 <= nj < 30 and not occ[ni, nj]:
                    if di and dj and (occ[i + di, j] or occ[i, j + dj]):
                        continue
                    nd = d + (2**0.5 if di and dj else 1.0)
                    if nd < dist.get((ni, nj), np.inf):
                        dist[(ni, nj)] = nd
                        heapq.heappush(heap, (nd, (ni, nj)))
    if (29, 29) not in dist:
        assert path is None
        return
    length = sum(np.hypot(a[0] - b[0], a[1] - b[1]) for a, b in zip(path, path[1:]))
    assert np.isclose(length, dist[(29, 29)])
    assert all(not occ[c] for c in path)


def test_drive_polyline_reaches_corners_and_limits_accel() -> None:
    cfg = _cfg("open").target
    route = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 2.0]])
    p = drive_polyline(route, 0.0, cfg.model_copy(update={"stop_probability": 0.0}), np.random.default_rng(0), 30.0)
    assert np.allclose(p.xy_m[-1], [3.0, 2.0])
    assert np.min(np.linalg.norm(p.xy_m - [3.0, 0.0], axis=1)) < 1e-9
    acc = np.diff(p.v_mps) / np.diff(p.t_s)
    # Speeding up is limited exactly. Braking follows v = sqrt(2 a d) sampled every 10 ms, which
    # overshoots a by a few per cent, and the last step onto a corner stops outright.
    assert np.all(acc <= cfg.max_accel_mps2 + 1e-6)
    assert np.percentile(-acc, 99.5) <= 1.1 * cfg.max_accel_mps2


def test_target_waits_for_an_a1_in_its_way() -> None:
    """The Husky driving +x toward an A1 standing at x = 4 stops `yield_distance_m` from it (within one
    2 ms step), waits, and drives on once the A1 has stepped aside; it does not turn beside it."""
    from msotq.sim.target_motion import TargetMotion

    cfg = load_config().sim.target.model_copy(update={"stop_probability": 0.0})
    route = np.array([[0.0, 0.0], [8.0, 0.0], [8.0, 4.0]])
    path = drive_polyline(route, 0.0, cfg, np.random.default_rng(0), 40.0)
    tm = TargetMotion(path, route, 0.2, yield_distance_m=1.0)
    a1 = np.array([4.0, 0.0])
    dt = 0.002
    for _ in range(int(15.0 / dt)):
        tm.advance(dt, a1)
    x = tm.pose()[0, 3]
    assert 4.0 - x == pytest.approx(1.0, abs=0.01)
    assert tm.yielded_s > 5.0
    for _ in range(int(30.0 / dt)):  # the A1 has moved 2 m aside: on to the corner
        tm.advance(dt, np.array([4.0, 2.0]))
    assert tm.pose()[0, 3] > 7.9
    # At the corner (8, 0) the Husky turns in place to +y: not while an A1 is 0.8 m off.
    tm2 = TargetMotion(path, route, 0.2, yield_distance_m=1.0)
    corner_t = float(path.t_s[np.argmax(path.xy_m[:, 0] > 7.999)])
    tm2.clock_s = corner_t
    yaw0 = float(path.at(corner_t)[2])
    for _ in range(int(3.0 / dt)):
        tm2.advance(dt, np.array([8.0, -0.8]))
    assert float(path.at(tm2.clock_s)[2]) == pytest.approx(yaw0, abs=1e-6)
    # Without a yield distance it drives through.
    tm3 = TargetMotion(path, route, 0.2)
    for _ in range(int(30.0 / dt)):
        tm3.advance(dt, a1)
    assert tm3.pose()[0, 3] > 7.9
