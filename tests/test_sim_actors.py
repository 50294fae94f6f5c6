"""Actors (pedestrians and the look-alike Husky): routes free of the static world and of the A1's
start, speeds within their ranges, seeded determinism, and bodies that the LiDAR and camera see."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from msotq.config import load_config
from msotq.config.sim import SimConfig
from msotq.sim.actors import Actors, gait_angles
from msotq.sim.robots import PEDESTRIAN_SWING_JOINTS
from msotq.sim.simulation import Simulation
from msotq.sim.target_motion import target_path
from msotq.sim.world_spec import build_world_spec


def _sim_cfg(scenario: str = "default", **actors: object) -> SimConfig:
    over = {"n_pedestrians": 4, "distractor": True, **actors}
    return load_config(overrides={"sim": {"world": {"scenario": scenario}, "actors": over}}).sim


def _actors(cfg: SimConfig, seed: int, horizon_s: float = 60.0) -> tuple[Actors, int]:
    """The actors alone in a bare client (their routes need the world spec only, not its bodies)."""
    client = pb.connect(pb.DIRECT)
    spec = build_world_spec(cfg.world, seed)
    _, route = target_path(spec, cfg.target, np.random.default_rng(seed), horizon_s)
    return Actors(client, spec, cfg.actors, cfg.target, route, 0.2, np.random.default_rng([seed, 7]), horizon_s), client


@pytest.mark.parametrize("scenario,seed", [("default", 1), ("blocks", 2), ("corridor", 3), ("crowd", 4)])
def test_actor_routes_are_free_of_the_world_and_the_a1_start(scenario: str, seed: int) -> None:
    """Every 10 ms sample of every actor's trajectory keeps its planner clearance from walls and
    blocks (less one grid cell: the A* grid tests cell centres) and stays off the A1's start disc."""
    cfg = _sim_cfg(scenario)
    actors, client = _actors(cfg, seed)
    try:
        spec = build_world_spec(cfg.world, seed)
        res = cfg.target.grid_resolution_m
        assert len(actors.body_ids) == 5 and len(set(actors.body_ids)) == 5
        assert sorted(actors.body_kinds.values()) == ["distractor"] + ["pedestrian"] * 4
        a1 = np.array(spec.a1_start_xyyaw[:2])
        for kind, m in zip(actors.kinds, actors.motions):
            clear = cfg.actors.pedestrian_clearance_m if kind == "pedestrian" else cfg.target.inflation_m
            assert np.all(spec.is_free(m.path.xy_m, clear - 1.5 * res))
            assert np.min(np.linalg.norm(m.path.xy_m - a1, axis=1)) >= cfg.actors.start_clearance_m - 1.5 * res
            assert m.path.s_m[-1] > 20.0  # it really walks: 60 s at ~1 m/s, stops included
        starts = actors.positions_xy()
        gaps = np.linalg.norm(starts[:, None] - starts[None], axis=-1)[np.triu_indices(5, 1)]
        assert gaps.min() >= cfg.actors.start_separation_m
    finally:
        pb.disconnect(client)


def test_actors_move_at_their_configured_speeds() -> None:
    """Pedestrians cruise within 0.8-1.5 m/s and never exceed it; the distractor keeps to its range."""
    cfg = _sim_cfg()
    actors, client = _actors(cfg, 5, 120.0)
    try:
        for kind, m in zip(actors.kinds, actors.motions):
            lo, hi = cfg.actors.pedestrian_speed_mps if kind == "pedestrian" else cfg.actors.distractor_speed_mps
            v = np.diff(m.path.s_m) / np.diff(m.path.t_s)
            assert v.max() <= hi + 1e-6
            # Cruising samples (beyond the speed-up and braking ramps) lie within the range.
            cruising = np.abs(np.diff(m.path.v_mps, prepend=0.0)) < 1e-9
            moving = v[cruising[1:] & (v > 0.05)]
            assert len(moving) > 1000
            assert np.percentile(moving, 5) >= lo - 1e-6
    finally:
        pb.disconnect(client)


def test_actors_are_deterministic_per_seed() -> None:
    cfg = _sim_cfg()
    paths = []
    for seed in (3, 3, 4):
        actors, client = _actors(cfg, seed, 20.0)
        paths.append(np.concatenate([m.path.xy_m for m in actors.motions]))
        pb.disconnect(client)
    assert np.array_equal(paths[0], paths[1])
    assert not np.array_equal(paths[0], paths[2])


def test_no_actors_by_default_and_the_crowd_preset() -> None:
    """By default there are no actors; `crowd` implies 4 pedestrians, the distractor and the fast
    target on default's layout, in place of defaults but under any other value given."""
    assert load_config().sim.actors.n_pedestrians == 0 and not load_config().sim.actors.distractor
    crowd = load_config(overrides={"sim": {"world": {"scenario": "crowd"}}}).sim
    assert (crowd.actors.n_pedestrians, crowd.actors.distractor, crowd.target.profile) == (4, True, "fast")
    mixed = load_config(overrides={"sim": {"world": {"scenario": "crowd"}, "actors": {"n_pedestrians": 1}}}).sim
    assert (mixed.actors.n_pedestrians, mixed.actors.distractor) == (1, True)
    # A dumped config holds every default: the preset still takes their place.
    dumped = load_config().model_dump(mode="json")
    dumped["sim"]["world"]["scenario"] = "crowd"
    assert load_config(overrides=dumped).sim.actors.n_pedestrians == 4
    a, b = build_world_spec(crowd.world, 7), build_world_spec(load_config().sim.world, 7)
    assert a.blocks == b.blocks and a.walls == b.walls
    with Simulation(load_config(), seed=1, horizon_s=1.0, sensors=frozenset()) as sim:
        assert sim.actors.body_ids == () and sim.actors.positions_xy().shape == (0, 2)


def test_gait_swings_in_phase_with_distance_and_rests_when_standing() -> None:
    still = gait_angles(3.7, 0.0, 1.3)
    assert len(still) == len(PEDESTRIAN_SWING_JOINTS)
    assert all(abs(v) < 1e-12 for v in still[:6])  # legs and arms straight at rest
    walking = [gait_angles(s, 1.3, 1.3) for s in np.linspace(0.0, 1.3, 27)]
    hip = np.array([w[0] for w in walking])
    assert hip.max() > 0.4 and hip.min() < -0.4 and abs(hip[0] - hip[-1]) < 1e-9  # one cycle per stride


@pytest.mark.parametrize("backend,depth_by_rays", [("pybullet", False), ("embree", True)])
def test_a_pedestrian_in_view_appears_in_the_scan_and_the_segmentation(backend: str, depth_by_rays: bool) -> None:
    """A pedestrian crossing 2 m ahead of the A1: LiDAR points land on it, the RGB-D segmentation shows
    its body id (not the target's), and the target keeps its own id; on both backends."""
    cfg = load_config(overrides={"sim": {"backend": backend, "rgbd": {"depth_by_rays": depth_by_rays},
                                         "actors": {"n_pedestrians": 1, "stop_probability": 0.0,
                                                    "scripted_routes_m": [[[-6.3, 1.2], [-6.3, -0.9]]]}}})
    with Simulation(cfg, seed=1, horizon_s=2.0, sensors=frozenset({"lidar", "rgbd"})) as sim:
        ped = sim.actors.body_ids[0]
        assert sim.actors.body_kinds == {ped: "pedestrian"} and ped != sim.husky.body_id
        scan = frame = None
        while scan is None or frame is None:
            st = sim.step()
            scan = scan or st.lidar
            frame = frame if frame is not None else st.rgbd
        assert np.sum(frame.gt_segmentation == ped) > 300
        assert np.sum(frame.gt_segmentation == sim.husky.body_id) > 300
        T = sim.ground_truth().T_world_lidar
        pts_w = scan.points_m @ T[:3, :3].T + T[:3, 3]
        xy = sim.actors.positions_xy()[0]
        on_ped = (np.linalg.norm(pts_w[:, :2] - xy, axis=1) < 0.5) & (pts_w[:, 2] > 0.1)
        assert on_ped.sum() > 50


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_distractor_passes_near_the_target(seed: int) -> None:
    """On their routes (yields aside) the look-alike comes within 2.5 m of the target in 120 s and spends
    a few per cent of the time within 3 m: near enough to pass beside it and between it and the A1."""
    cfg = _sim_cfg(n_pedestrians=0)
    spec = build_world_spec(cfg.world, seed)
    target, route = target_path(spec, cfg.target, np.random.default_rng(seed), 120.0)
    client = pb.connect(pb.DIRECT)
    try:
        actors = Actors(client, spec, cfg.actors, cfg.target, route, 0.2, np.random.default_rng([seed, 7]), 120.0)
        t = np.arange(0.0, 120.0, 0.1)
        gap = np.hypot(*(np.array([actors.motions[0].path.at(x)[:2] for x in t])
                         - np.array([target.at(x)[:2] for x in t])).T)
        assert gap.min() < 2.5 and np.mean(gap < 3.0) > 0.02
    finally:
        pb.disconnect(client)


def test_actors_mostly_keep_apart_and_never_hold_the_target_long() -> None:
    """20 s of `crowd` with the A1 following the target: footprints (pedestrian 0.3 m, Husky 0.6 m radius)
    overlap on under 15 % of samples (only in a squeeze after a standoff), and the actors hold the target
    up for under a quarter of the time, never longer than a standoff at a stretch."""
    from msotq.sim.actors import SQUEEZE_S, STANDOFF_S

    cfg = load_config(overrides={"sim": {"world": {"scenario": "crowd"}}})
    with Simulation(cfg, seed=2, horizon_s=21.0, sensors=frozenset()) as sim:
        r = np.array([0.3 if k == "pedestrian" else 0.6 for k in sim.actors.kinds] + [0.6])
        overlap, samples, stretch, longest = 0, 0, 0.0, 0.0
        for tick in range(int(20.0 / sim.dt_s)):
            sim.step()
            stretch = stretch + sim.dt_s if sim.target.waiting else 0.0
            longest = max(longest, stretch)
            if tick % 25:
                continue
            xy = np.vstack([sim.actors.positions_xy(), sim.target.pose()[:2, 3]])
            gap = np.linalg.norm(xy[:, None] - xy[None], axis=-1) - (r[:, None] + r[None])
            overlap += bool(gap[np.triu_indices(len(r), 1)].min() < 0.0)
            samples += 1
        assert overlap / samples < 0.15
        assert sim.target.yielded_s < 0.25 * 20.0
        assert longest <= STANDOFF_S + SQUEEZE_S + 0.01
