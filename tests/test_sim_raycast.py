"""The Embree caster against exact geometry (a box, the Husky's wheel hull, the floor) and against
PyBullet's ray test and renderer, the references, on the seeded world with the Husky in view."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest
from scipy.spatial import ConvexHull

from msotq.config import load_config
from msotq.geometry.se3 import exp_so3, make_T
from msotq.sim.fault_injection import TargetHider
from msotq.sim.raycast import EmbreeCaster, PybulletCaster, RayHits, link_pose
from msotq.sim.robots import SENSOR_RAY_MASK, load_husky
from msotq.sim.sensors import (RENDER_FAR_M, StereoCamera, camera_info, cast_depth, cast_image, lidar_directions,
                               pixel_rays, render)
from msotq.sim.simulation import Simulation
from msotq.sim.world_spec import FLOOR_MESH_Z_M


def _polytope_range(eq: np.ndarray, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Exact entry distance of rays into the convex polytope {x: A x + b <= 0} (inf: missed)."""
    den = dirs @ eq[:, :3].T
    num = -(origin @ eq[:, :3].T + eq[:, 3])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num / den
    t_in = np.where(den < 0, t, -np.inf).max(axis=1)
    t_out = np.where(den > 0, t, np.inf).min(axis=1)
    parallel_outside = ((den == 0) & (num < 0)).any(axis=1)
    return np.where((t_in <= t_out) & (t_in > 0) & ~parallel_outside, t_in, np.inf)


def _rays_at(rng: np.random.Generator, origin: np.ndarray, target: np.ndarray, spread_m: float, n: int) -> np.ndarray:
    d = target + rng.uniform(-spread_m, spread_m, (n, 3)) - origin
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_embree_hits_a_box_and_the_husky_wheels_where_exact_geometry_does() -> None:
    """A yawed box and the Husky's wheel hulls (grown by Bullet's 1 mm collision margin): Embree's
    ranges match the exact ray-polytope entry to 0.01 mm, misses included."""
    c = pb.connect(pb.DIRECT)
    try:
        he, yaw, centre = np.array([0.4, 0.7, 0.5]), 0.6, np.array([2.0, 1.0, 0.5])
        box = pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_BOX, halfExtents=he.tolist(), physicsClientId=c),
                                 -1, centre.tolist(), pb.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=c)
        husky = load_husky(c, (-2.0, 0.5), 0.4).body_id
        caster = EmbreeCaster.from_collision_shapes(c, [box], [husky])
        rng = np.random.default_rng(0)
        origin = np.array([0.1, -0.2, 0.6])

        R = link_pose(c, box, -1)[:3, :3]
        d = _rays_at(rng, origin, centre, 1.2, 2000)
        eq_box = np.vstack([np.c_[R.T * s, -he - s * (R.T @ centre)] for s in (1.0, -1.0)])
        exact = _polytope_range(eq_box, origin, d)
        hits = caster.cast(origin, d, 0.0, 20.0)
        assert 0.2 < np.isfinite(exact).mean() < 0.95  # edges and misses are both exercised
        assert np.array_equal(np.isfinite(exact), hits.hit)
        assert np.max(np.abs(hits.range_m[hits.hit] - exact[hits.hit])) < 1e-5

        for wheel in (2, 5):
            _, verts = pb.getMeshData(husky, wheel, physicsClientId=c)
            eq = ConvexHull(np.array(verts)).equations.copy()
            eq[:, 3] -= pb.getDynamicsInfo(husky, wheel, physicsClientId=c)[-1]
            T = link_pose(c, husky, wheel)
            d = _rays_at(rng, origin, T[:3, 3], 0.2, 1000)
            exact = _polytope_range(eq, (origin - T[:3, 3]) @ T[:3, :3], d @ T[:3, :3])
            hits = caster.cast(origin, d, 0.0, 20.0)
            on_wheel = hits.link == wheel
            assert on_wheel.sum() > 50
            # Elsewhere the ray meets another link first or passes the wheel.
            assert np.all(hits.range_m[~on_wheel] <= exact[~on_wheel] + 1e-5)
            assert np.max(np.abs(hits.range_m[on_wheel] - exact[on_wheel])) < 1e-5
    finally:
        pb.disconnect(physicsClientId=c)


@pytest.fixture(scope="module")
def sim():
    s = Simulation(load_config(), seed=1, horizon_s=5.0, sensors=frozenset())
    yield s
    s.close()


def _sweep_both(sim: Simulation, T_world_lidar: np.ndarray) -> tuple[RayHits, RayHits]:
    c = sim.cfg.lidar
    d = lidar_directions(c.n_beams, c.vertical_fov_deg, c.azimuth_steps).reshape(-1, 3) @ T_world_lidar[:3, :3].T
    b = sim.bodies
    embree = EmbreeCaster.from_collision_shapes(sim.client, [b.floor_id, *b.wall_ids, *b.block_ids], [sim.husky.body_id])
    ref = PybulletCaster(sim.client, SENSOR_RAY_MASK)
    return (ref.cast(T_world_lidar[:3, 3], d, c.min_range_m, c.max_range_m),
            embree.cast(T_world_lidar[:3, 3], d, c.min_range_m, c.max_range_m))


def _exact_world_range(sim: Simulation, origin: np.ndarray, dirs: np.ndarray, near_m: float) -> np.ndarray:
    """Exact range to the nearest of the floor (z = 0) and the world spec's boxes, for rays that start
    `near_m` out; a box that a ray starts inside does not count, as in Bullet (inf: nothing)."""
    start = origin + dirs * near_m
    with np.errstate(divide="ignore"):
        t = np.where(dirs[:, 2] < 0, -start[:, 2] / dirs[:, 2], np.inf)
    for box in sim.spec.boxes:
        cy, sy = np.cos(box.yaw_rad), np.sin(box.yaw_rad)
        R = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        he, c = np.array(box.half_extents_m), np.array(box.center_m)
        eq = np.vstack([np.c_[R.T * s, -he - s * (R.T @ c)] for s in (1.0, -1.0)])
        t = np.minimum(t, _polytope_range(eq, start, dirs))
    return near_m + t


@pytest.mark.parametrize("pose", ["start", "beside_wall"])
def test_lidar_sweep_agrees_with_pybullet(sim: Simulation, pose: str) -> None:
    """A whole 16 x 1024 sweep against PyBullet. Agreement is not total: Bullet's convex cast stops
    within a few mm and now and then reports a body the ray passes; where the two differ on the
    world, Embree agrees with the exact geometry."""
    lc = sim.cfg.lidar
    T = sim.ground_truth().T_world_lidar
    if pose == "beside_wall":
        # 0.15 m from the west wall's inner face: rays toward it start inside it (min range 0.3 m).
        x_inner = -sim.spec.arena_size_m / 2 + 0.1
        T = make_T(T[:3, :3], np.array([x_inner + 0.15, 1.0, T[2, 3]]))
    ref, emb = _sweep_both(sim, T)
    both = ref.hit & emb.hit
    husky = both & (ref.body_id == sim.husky.body_id)
    if pose == "start":
        assert husky.sum() > 100  # the Husky is 3 m ahead
    assert np.mean(ref.hit == emb.hit) >= 0.999
    assert np.mean(ref.body_id[both] == emb.body_id[both]) >= 0.999
    same = both & (ref.body_id == emb.body_id)
    err = np.abs(ref.range_m[same] - emb.range_m[same])
    assert np.mean(err <= 1e-3) >= 0.995
    if pose == "start":
        # On the Husky's wheel hulls Bullet's cast stops 1-10 mm short on up to one ray in ten.
        assert np.mean(err[husky[same]] <= 1e-3) >= 0.9
    # Embree is exact on the world (1e-4 m: float32 at tens of metres), where Bullet is off by more
    # than 1 mm too: the rays where the two differ are Bullet's error.
    d = lidar_directions(lc.n_beams, lc.vertical_fov_deg, lc.azimuth_steps).reshape(-1, 3) @ T[:3, :3].T
    world = np.flatnonzero(emb.hit & (emb.body_id != sim.husky.body_id))
    exact = _exact_world_range(sim, T[:3, 3], d[world], lc.min_range_m)
    assert np.max(np.abs(emb.range_m[world] - exact)) < 1e-4


def test_simulation_sweeps_agree_across_backends() -> None:
    """`sim.backend` picks the LiDAR's caster: the first sweep, noise stream and all, on both."""
    cfg = load_config()
    scans = {}
    for backend in ("pybullet", "embree"):
        c = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"backend": backend})})
        with Simulation(c, seed=1, horizon_s=1.0, sensors=frozenset({"lidar"})) as s:
            scans[backend] = next(st.lidar for st in iter(s.step, None) if st.lidar is not None)
    a, b = scans["pybullet"], scans["embree"]
    assert abs(len(a) - len(b)) <= 0.001 * len(a)
    assert np.array_equal(np.unique(a.time_offset_s), np.unique(b.time_offset_s))
    # The same noise per ray: the range distributions agree to a few mm (a median moves between neighbours).
    r_a, r_b = np.linalg.norm(a.points_m, axis=1), np.linalg.norm(b.points_m, axis=1)
    assert np.max(np.abs(np.percentile(r_a, [10, 50, 90]) - np.percentile(r_b, [10, 50, 90]))) < 5e-3
    assert abs(a.intensity.mean() - b.intensity.mean()) < 0.01 * a.intensity.mean()


@pytest.mark.parametrize("pose", ["start", "turned"])
def test_camera_depth_and_segmentation_agree_with_the_renderer(sim: Simulation, pose: str) -> None:
    """One Embree ray per pixel over the visual meshes against the tiny renderer's depth and mask on
    the same world and pose; on the floor, Embree's depth equals the exact plane's."""
    rc = sim.cfg.rgbd
    info = camera_info(rc.width, rc.height, rc.hfov_deg, "cam_rgbd")
    T = sim.ground_truth().T_world_cam_rgbd
    if pose == "turned":  # away from the Husky, toward blocks and walls
        T = make_T(T[:3, :3] @ make_T(exp_so3(np.array([0.0, 1.2, 0.0])), np.zeros(3))[:3, :3], T[:3, 3])
    _, d_ref, s_ref = render(sim.client, info, T, rc.near_m, RENDER_FAR_M)
    rays = pixel_rays(info)
    d_emb, s_emb = cast_depth(sim.visual_caster(), info, rays, T, rc.near_m, RENDER_FAR_M)
    if pose == "start":
        assert np.sum(s_ref == sim.husky.body_id) > 500  # the Husky 3 m ahead
    assert np.mean(s_ref == s_emb) >= 0.995
    same = (s_ref == s_emb) & np.isfinite(d_ref) & np.isfinite(d_emb)
    assert np.mean(np.abs(d_ref[same] - d_emb[same]) <= 1e-3) >= 0.995
    floor = (s_emb == sim.bodies.mesh_ids[0]).reshape(-1)
    d_w = rays[0][floor] @ T[:3, :3].T
    exact = (FLOOR_MESH_Z_M - T[2, 3]) / d_w[:, 2] * rays[1][floor]
    assert floor.sum() > 1000
    assert np.max(np.abs(d_emb.reshape(-1)[floor] - exact)) < 1e-4


@pytest.mark.parametrize("pose", ["start", "turned"])
def test_camera_colour_by_rays_agrees_with_the_renderer(sim: Simulation, pose: str) -> None:
    """Colour, depth and mask from one cast against the tiny renderer's on the same world and pose: per-pixel
    mean absolute difference (0-255, over RGB) at most 0.5 on the Husky, the floor, the boxes and the
    background each (texels at a tile's edge may swap), and at most 0.5 % of a part's pixels off by over 8."""
    rc = sim.cfg.rgbd
    info = camera_info(rc.width, rc.height, rc.hfov_deg, "cam_rgbd")
    T = sim.ground_truth().T_world_cam_rgbd
    if pose == "turned":
        T = make_T(T[:3, :3] @ make_T(exp_so3(np.array([0.0, 1.2, 0.0])), np.zeros(3))[:3, :3], T[:3, 3])
    rgb_ref, d_ref, s_ref = render(sim.client, info, T, rc.near_m, RENDER_FAR_M)
    caster = sim.visual_caster()
    d_emb, s_emb, rgb_emb = cast_image(caster, info, pixel_rays(info), T, rc.near_m, RENDER_FAR_M,
                                       sim.colour_shader(caster))
    assert np.mean(s_ref == s_emb) >= 0.995
    same = (s_ref == s_emb) & np.isfinite(d_ref) & np.isfinite(d_emb)
    assert np.mean(np.abs(d_ref[same] - d_emb[same]) <= 1e-3) >= 0.995
    err = np.abs(rgb_ref.astype(int) - rgb_emb.astype(int))
    parts = {"background": -1, "floor": sim.bodies.mesh_ids[0], "boxes": sim.bodies.mesh_ids[1], "husky": sim.husky.body_id}
    for name, body in parts.items():
        m = s_ref == body
        if name == "husky" and pose == "start":
            assert m.sum() > 500
        if m.sum() == 0:
            continue
        assert err[m].mean() <= 0.5, name
        assert np.mean(err[m].max(axis=1) > 8) <= 0.005, name


def test_stereo_by_rays_agrees_with_the_renderer(sim: Simulation) -> None:
    """Both grey images of the pair from the shared caster against the renderer's: mean absolute difference
    at most 0.5 grey level, at most 0.5 % of pixels off by over 8."""
    gt = sim.ground_truth()
    caster = sim.visual_caster()
    ref = StereoCamera.from_config(sim.cfg).process(sim.client, 0.0, gt.T_world_cam_left, gt.T_world_cam_right)
    rays = StereoCamera.from_config(sim.cfg, caster, sim.colour_shader(caster)).process(
        sim.client, 0.0, gt.T_world_cam_left, gt.T_world_cam_right)
    for a, b in ((ref.left, rays.left), (ref.right, rays.right)):
        err = np.abs(a.astype(int) - b.astype(int))
        assert err.mean() <= 0.5 and np.mean(err > 8) <= 0.005


def test_a_hidden_target_is_hidden_from_both_casters(sim: Simulation) -> None:
    """The target-vanishing fault: neither caster's rays see the hidden Husky, and both do again after."""
    c = sim.cfg.lidar
    T = sim.ground_truth().T_world_lidar
    d = lidar_directions(c.n_beams, c.vertical_fov_deg, c.azimuth_steps).reshape(-1, 3) @ T[:3, :3].T
    b = sim.bodies
    embree = EmbreeCaster.from_collision_shapes(sim.client, [b.floor_id, *b.wall_ids, *b.block_ids], [sim.husky.body_id])
    casters = (embree, PybulletCaster(sim.client, SENSOR_RAY_MASK))
    hider = TargetHider(sim.client, sim.husky.body_id, (embree,))
    try:
        hider.set_hidden(True)
        for caster in casters:
            assert not np.any(caster.cast(T[:3, 3], d, c.min_range_m, c.max_range_m).body_id == sim.husky.body_id)
    finally:
        hider.set_hidden(False)
    for caster in casters:
        assert np.sum(caster.cast(T[:3, 3], d, c.min_range_m, c.max_range_m).body_id == sim.husky.body_id) > 100


@pytest.fixture(scope="module")
def crowd_sim():
    """A pedestrian crossing 2 m ahead of the A1 and the look-alike Husky behind it, on their scripted routes."""
    over = {"n_pedestrians": 1, "distractor": True, "stop_probability": 0.0,
            "scripted_routes_m": [[[-6.3, 0.6], [-6.3, -0.9]], [[-3.0, 2.5], [0.0, 2.5]]]}
    s = Simulation(load_config(overrides={"sim": {"actors": over}}), seed=1, horizon_s=5.0, sensors=frozenset())
    for _ in range(300):  # 0.6 s: the pedestrian is in mid-stride
        s.step()
    yield s
    s.close()


def test_lidar_sweep_with_a_pedestrian_agrees_with_pybullet(crowd_sim: Simulation) -> None:
    """The walker's spheres and capsules, triangulated, and the look-alike: hit or miss agrees on 99.9 %
    of a sweep, body ids on 99.9 % of the common hits; on the walker, ranges within 1 mm on 80 % of rays
    and 5 mm on 99 % (near grazing both are off the exact sphere by mm: Bullet's GJK cast, Embree's facets)."""
    sim = crowd_sim
    c = sim.cfg.lidar
    T = sim.ground_truth().T_world_lidar
    d = lidar_directions(c.n_beams, c.vertical_fov_deg, c.azimuth_steps).reshape(-1, 3) @ T[:3, :3].T
    b = sim.bodies
    moving = [sim.husky.body_id, *sim.actors.body_ids]
    embree = EmbreeCaster.from_collision_shapes(sim.client, [b.floor_id, *b.wall_ids, *b.block_ids], moving,
                                                reach_m=sim.actors.reach_m)
    ref = PybulletCaster(sim.client, SENSOR_RAY_MASK).cast(T[:3, 3], d, c.min_range_m, c.max_range_m)
    emb = embree.cast(T[:3, 3], d, c.min_range_m, c.max_range_m)
    ped, look_alike = sim.actors.body_ids
    assert abs(pb.getJointState(ped, sim.actors.bodies[0].swing_joint_ids[0], physicsClientId=sim.client)[0]) > 0.05
    assert np.sum(ref.body_id == ped) > 200 and np.sum(ref.body_id == look_alike) > 50
    assert np.mean(ref.hit == emb.hit) >= 0.999
    both = ref.hit & emb.hit
    assert np.mean(ref.body_id[both] == emb.body_id[both]) >= 0.999
    on_ped = both & (ref.body_id == ped) & (emb.body_id == ped)
    err = np.abs(ref.range_m[on_ped] - emb.range_m[on_ped])
    assert np.mean(err <= 1e-3) >= 0.8 and np.mean(err <= 5e-3) >= 0.99


def test_camera_segmentation_with_a_pedestrian_agrees_with_the_renderer(crowd_sim: Simulation) -> None:
    """Embree over the walker's visual spheres, capsules and boxes against the tiny renderer's mask; its
    colour within 3 grey levels on mean (the renderer tessellates its primitives more coarsely)."""
    sim = crowd_sim
    rc = sim.cfg.rgbd
    info = camera_info(rc.width, rc.height, rc.hfov_deg, "cam_rgbd")
    T = sim.ground_truth().T_world_cam_rgbd
    rgb_ref, d_ref, s_ref = render(sim.client, info, T, rc.near_m, RENDER_FAR_M)
    caster = sim.visual_caster()
    d_emb, s_emb, rgb_emb = cast_image(caster, info, pixel_rays(info), T, rc.near_m, RENDER_FAR_M,
                                       sim.colour_shader(caster))
    ped = sim.actors.body_ids[0]
    assert np.sum(s_ref == ped) > 1000
    assert np.mean(s_ref == s_emb) >= 0.995
    both = (s_ref == ped) & (s_emb == ped)
    assert np.sum(both) >= 0.97 * np.sum(s_ref == ped)
    assert np.abs(rgb_ref[both].astype(int) - rgb_emb[both].astype(int)).mean() <= 3.0


def test_simulation_cameras_by_rays_draw_what_the_renderer_draws() -> None:
    """`sim.camera_colour: rays`: the RGB-D frame's colour and mask agree with the renderer's at the same pose."""
    s = Simulation(load_config(overrides={"sim": {"camera_colour": "rays"}}), seed=1, horizon_s=2.0,
                   sensors=frozenset({"rgbd", "stereo"}))
    try:
        assert s.rgbd.shader is not None and s.stereo.shader is not None
        T = s.ground_truth().T_world_cam_rgbd
        frame = s.rgbd.process(s.client, 0.0, T)
        rgb_ref, _, seg_ref = render(s.client, s.rgbd.info, T, s.cfg.rgbd.near_m, RENDER_FAR_M)
        assert np.mean(frame.gt_segmentation == seg_ref) >= 0.995
        assert np.abs(np.asarray(frame.color.pixels, int) - rgb_ref.astype(int)).mean() <= 0.5
    finally:
        s.close()


def _footprints_and_embree(sim: Simulation, T: np.ndarray) -> tuple[tuple, tuple]:
    """Depth, mask and colour of one RGB-D view, the static world by footprints and by Embree."""
    rc = sim.cfg.rgbd
    info = camera_info(rc.width, rc.height, rc.hfov_deg, "cam_rgbd")
    caster = sim.visual_caster()
    shader = sim.colour_shader(caster)
    ref = cast_image(caster, info, pixel_rays(info), T, rc.near_m, RENDER_FAR_M, shader)
    caster.world_by_footprints = True
    return cast_image(caster, info, pixel_rays(info), T, rc.near_m, RENDER_FAR_M, shader), ref


@pytest.mark.parametrize("pose", ["start", "turned", "pedestrian"])
def test_camera_footprints_agree_with_embree(sim: Simulation, crowd_sim: Simulation, pose: str) -> None:
    """`sim.camera_world_cast: footprints` against Embree per ray, the same caster, world and pose: hit or
    miss and mask agree on 99.9 % of pixels, depth within 1 mm where both hit the same body, colour equal
    on 99.5 % (mean difference at most 0.1 of 255): they part only where a ray meets a shared edge or a
    texel border, in float32 in Embree and float64 here."""
    s = crowd_sim if pose == "pedestrian" else sim
    T = s.ground_truth().T_world_cam_rgbd
    if pose == "turned":
        T = make_T(T[:3, :3] @ make_T(exp_so3(np.array([0.0, 1.2, 0.0])), np.zeros(3))[:3, :3], T[:3, 3])
    (d_f, s_f, rgb_f), (d_e, s_e, rgb_e) = _footprints_and_embree(s, T)
    if pose == "pedestrian":
        assert np.sum(s_e == s.actors.body_ids[0]) > 1000
    assert np.mean(np.isfinite(d_f) == np.isfinite(d_e)) >= 0.999
    assert np.mean(s_f == s_e) >= 0.999
    same = (s_f == s_e) & np.isfinite(d_f) & np.isfinite(d_e)
    assert np.max(np.abs(d_f[same] - d_e[same])) <= 1e-3
    err = np.abs(rgb_f.astype(int) - rgb_e.astype(int))
    assert np.mean(np.all(err == 0, axis=2)) >= 0.995 and err.mean() <= 0.1


def test_footprint_cast_meets_a_triangle_where_the_exact_ray_does() -> None:
    """One triangle 2 m ahead, tilted: each pixel's hit (range, barycentric coordinates) against the exact
    ray-plane solution; nearer-than-near and beyond-far hits dropped; a bad camera refused."""
    from msotq import _core

    tri = np.array([[[-1.0, -1.0, 2.0], [1.5, -0.5, 2.5], [-0.5, 1.5, 1.5]]])
    fx, cx, w, h = 20.0, 9.5, 20, 16
    rng_m, idx, u, v = _core.cast_pinhole(tri, np.eye(3), np.zeros(3), fx, fx, cx, 7.5, w, h, 0.1, 50.0)
    r, c = np.divmod(np.arange(w * h), w)
    d = np.c_[(c - cx) / fx, (r - 7.5) / fx, np.ones(w * h)]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p0, e1, e2 = tri[0, 0], tri[0, 1] - tri[0, 0], tri[0, 2] - tri[0, 0]
    n = np.cross(e1, e2)
    t = (p0 @ n) / (d @ n)
    x = d * t[:, None] - p0
    bu, bv = np.linalg.lstsq(np.c_[e1, e2], x.T, rcond=None)[0]
    inside = (bu >= 0) & (bv >= 0) & (bu + bv <= 1)
    clear = np.minimum(np.minimum(np.abs(bu), np.abs(bv)), np.abs(1 - bu - bv)) > 1e-9  # not on an edge
    assert 50 < inside.sum() < w * h and clear.sum() > w * h - 10
    assert np.array_equal((idx >= 0)[clear], inside[clear])
    hit = inside & clear
    assert np.max(np.abs(rng_m[hit] - t[hit])) < 1e-9
    assert np.max(np.abs(u[hit] - bu[hit])) < 1e-6 and np.max(np.abs(v[hit] - bv[hit])) < 1e-6
    assert np.all(np.isinf(rng_m[~inside & clear]))
    assert np.all(_core.cast_pinhole(tri, np.eye(3), np.zeros(3), fx, fx, cx, 7.5, w, h, 3.0, 50.0)[1] == -1)
    assert np.all(_core.cast_pinhole(tri, np.eye(3), np.zeros(3), fx, fx, cx, 7.5, w, h, 0.1, 1.0)[1] == -1)
    with pytest.raises(ValueError):
        _core.cast_pinhole(tri, np.eye(3), np.zeros(3), 0.0, fx, cx, 7.5, w, h, 0.1, 50.0)
    with pytest.raises(ValueError):
        _core.cast_pinhole(tri[0], np.eye(3), np.zeros(3), fx, fx, cx, 7.5, w, h, 0.1, 50.0)
