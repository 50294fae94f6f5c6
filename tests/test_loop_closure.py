"""Loop closure: Scan Context against a rotated copy, and a square route of synthetic scans with drift."""

from __future__ import annotations

import numpy as np
from tests.lio_synth import narrow_scan, turning_route

from msotq.config import load_config
from msotq.config.lio import LoopClosureConfig
from msotq.io import open_dataset
from msotq.io.pcd import write_pcd
from msotq.slam import pose_graph
from msotq.slam.loop_closure import detect_loops, sc_distance, scan_context, within_drift
from msotq.slam.runner import run_odometry


def _yaw_T(yaw: float, x: float, y: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = x, y
    return T


def _world(rng: np.random.Generator) -> np.ndarray:
    """Ground, and pillars of random height and width scattered over 120 m x 120 m."""
    ground = np.c_[rng.uniform(-60, 60, (20000, 2)), np.zeros(20000)]
    pillars = []
    for cx, cy in rng.uniform(-60, 60, (150, 2)):
        h, w = rng.uniform(1, 8), rng.uniform(0.3, 2.0)
        n = int(200 * h * w)
        pillars.append(np.c_[cx + rng.uniform(-w, w, n), cy + rng.uniform(-w, w, n), rng.uniform(0, h, n)])
    return np.vstack([ground, *pillars])


def _scan(world: np.ndarray, T_world_sensor: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    local = (world - T_world_sensor[:3, 3]) @ T_world_sensor[:3, :3]
    local[:, 2] -= 1.0  # the sensor 1 m above the ground
    keep = np.hypot(local[:, 0], local[:, 1]) < 50.0
    return local[keep] + rng.normal(0.0, 0.02, (int(keep.sum()), 3))


def _square_route(side_m: float = 40.0, step_m: float = 2.0, extra: int = 12) -> list[np.ndarray]:
    """Counter-clockwise around a square from its corner, then `extra` steps along the first side again."""
    poses, per_side = [], int(side_m / step_m)
    for k in range(4 * per_side + extra):
        side, s = divmod(k % (4 * per_side), per_side)
        yaw = side * np.pi / 2
        corner = [(0, 0), (side_m, 0), (side_m, side_m), (0, side_m)][side]
        poses.append(_yaw_T(yaw, corner[0] + s * step_m * np.cos(yaw), corner[1] + s * step_m * np.sin(yaw)))
    return [_yaw_T(0, -side_m / 2, -side_m / 2) @ T for T in poses]


def test_scan_context_finds_a_rotated_copy_and_its_yaw():
    rng = np.random.default_rng(1)
    world = _world(rng)
    a = _scan(world, _yaw_T(0.0, 0, 0), rng)
    b = _scan(world, _yaw_T(np.radians(90), 0, 0), rng)  # the same place, turned 90 degrees
    far = _scan(world, _yaw_T(0.0, 35, -30), rng)
    sc = [scan_context(p, 20, 60, 50.0) for p in (a, b, far)]
    d_same, shift = sc_distance(sc[0], sc[1])
    d_far, _ = sc_distance(sc[0], sc[2])
    assert d_same < 0.1 < d_far  # a revisit scores far below another place
    assert shift * 6 in (90, 84, 96)  # 6 degree sectors: the shift is the turn, to one sector


def test_square_route_loops_remove_the_drift():
    """A 0.3 degree-per-step yaw drift puts the route's end 11 m off; with the loops the revisited poses are back
    within 1 m, and mid-route, where a pose graph can only spread the yaw error, within a fifth of the drift."""
    rng = np.random.default_rng(0)
    world = _world(rng)
    truth = _square_route()
    scans = [_scan(world, T, rng) for T in truth]
    drifted = [truth[0]]
    for k in range(1, len(truth)):
        rel = np.linalg.inv(truth[k - 1]) @ truth[k]
        drifted.append(drifted[-1] @ _yaw_T(np.radians(0.3), 0.02, 0.0) @ rel)
    drifted = np.array(drifted)
    cfg = LoopClosureConfig(enabled=True, max_radius_m=50.0)
    edges = detect_loops(scans, cfg, drifted[:, :3, 3])
    assert len(edges) >= 3
    for e in edges:  # every accepted loop is a true one, to 0.3 m and 2 degrees
        true_rel = np.linalg.inv(truth[e.i]) @ truth[e.j]
        err = np.linalg.inv(true_rel) @ e.T_i_j
        assert np.linalg.norm(err[:3, 3]) < 0.3
        assert np.degrees(np.arccos(np.clip((np.trace(err[:3, :3]) - 1) / 2, -1, 1))) < 2.0
    solved = pose_graph.optimise(drifted, edges, cfg)
    pos_err = np.linalg.norm(solved[:, :3, 3] - np.array(truth)[:, :3, 3], axis=1)
    drift = np.linalg.norm(drifted[:, :3, 3] - np.array(truth)[:, :3, 3], axis=1)
    assert drift.max() > 5.0  # the test has drift to remove
    assert pos_err[[e.j for e in edges]].max() < 1.0
    assert pos_err.max() < 0.2 * drift.max()


def test_look_alike_places_far_apart_by_odometry_are_not_candidates():
    """A revisit must lie within 10 m plus 10 % of the path between by odometry: 30 m after 100 m does not."""
    cfg = LoopClosureConfig()
    line = np.c_[np.arange(0.0, 200.0, 2.0), np.zeros(100), np.zeros(100)]
    ok = within_drift(line, cfg)
    assert ok[0, 5] and not ok[0, 50]  # 10 m apart: yes; 100 m along a straight road: no
    square = np.array([T[:3, 3] for T in _square_route()])
    assert within_drift(square + np.linspace(0, 8, len(square))[:, None], cfg)[0, 80]  # 8 m of drift after 160 m


def test_no_loops_leaves_the_odometry_as_it_is():
    poses = np.array(_square_route()[:10])
    solved = pose_graph.optimise(poses, [], LoopClosureConfig())
    assert np.allclose(solved, poses, atol=1e-9)


def test_lo_run_with_loop_closure_writes_the_graph_and_its_edges(tmp_path):
    """`--mode lo` with `lio.loop_closure.enabled`: pose_graph.g2o (one vertex a scan), loop_edges.csv, and a
    smoothed trajectory equal to the online one where no loop was found."""
    data = tmp_path / "scans"
    data.mkdir()
    for k, T in enumerate(turning_route(4)):
        write_pcd(data / f"{k:06d}.pcd", narrow_scan(T, 0.0).points_m)
    cfg = load_config(None)
    cfg = cfg.model_copy(update={"lio": cfg.lio.model_copy(update={"loop_closure": LoopClosureConfig(enabled=True)})})
    res = run_odometry(open_dataset(data), "lo", cfg, tmp_path / "out", progress=False)
    g2o = (tmp_path / "out" / "pose_graph.g2o").read_text().splitlines()
    assert sum(line.startswith("VERTEX_SE3") for line in g2o) == 4
    assert (tmp_path / "out" / "loop_edges.csv").read_text().startswith("i,j,descriptor_distance")
    assert res.stats["odometry_loop_edges"] == 0
    assert np.allclose(res.smoothed.poses, res.trajectory().poses, atol=1e-6)
