"""Sensor geometry against ground truth: LiDAR ranges in a known room, depth against ray casts,
stereo disparity against depth (Z = B f / d), the IMU at rest and integrated over a known motion."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from msotq.config import load_config
from msotq.config.sim import ImuConfig, LidarConfig, RgbdConfig, StereoConfig
from msotq.geometry.se3 import make_T
from msotq.sim.raycast import EmbreeCaster, PybulletCaster, RayCaster
from msotq.sim.robots import ALL_GROUPS, SENSOR_RAY_MASK, load_a1
from msotq.sim.sensors import GRAVITY_MPS2, Imu, ImuTruth, Lidar, R_base_optical, RgbdCamera, StereoCamera
from msotq.sim.world_spec import make_texture

ROOM_HALF_M = (3.0, 2.0)  # inner half size of the test room in x and y
ROOM_HEIGHT_M = 2.5


@pytest.fixture()
def client():
    c = pb.connect(pb.DIRECT)
    yield c
    pb.disconnect(physicsClientId=c)


def _room(c: int) -> list[int]:
    """A closed box room: floor at z=0, ceiling, and four walls with inner faces at +-hx, +-hy."""
    hx, hy = ROOM_HALF_M
    t = 0.1
    parts = [((0, 0, -t), (hx + t, hy + t, t)), ((0, 0, ROOM_HEIGHT_M + t), (hx + t, hy + t, t)),
             ((hx + t, 0, ROOM_HEIGHT_M / 2), (t, hy + t, ROOM_HEIGHT_M / 2)),
             ((-hx - t, 0, ROOM_HEIGHT_M / 2), (t, hy + t, ROOM_HEIGHT_M / 2)),
             ((0, hy + t, ROOM_HEIGHT_M / 2), (hx + t, t, ROOM_HEIGHT_M / 2)),
             ((0, -hy - t, ROOM_HEIGHT_M / 2), (hx + t, t, ROOM_HEIGHT_M / 2))]
    bodies = []
    for pos, he in parts:
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=he, physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=he, rgbaColor=[0.7, 0.6, 0.5, 1], physicsClientId=c)
        bodies.append(pb.createMultiBody(0, col, vis, pos, physicsClientId=c))
    return bodies


def _caster(backend: str, c: int, bodies: list[int], ray_mask: int = SENSOR_RAY_MASK) -> RayCaster:
    return PybulletCaster(c, ray_mask) if backend == "pybullet" else EmbreeCaster.from_collision_shapes(c, bodies, [])


def _room_range(origin: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Exact distance from `origin` along unit rays `d` (N, 3) to the room's inner faces."""
    lo = np.array([-ROOM_HALF_M[0], -ROOM_HALF_M[1], 0.0])
    hi = np.array([ROOM_HALF_M[0], ROOM_HALF_M[1], ROOM_HEIGHT_M])
    with np.errstate(divide="ignore"):
        t = np.where(d > 0, (hi - origin) / d, (lo - origin) / d)
    t[~np.isfinite(t)] = np.inf
    return t.min(axis=1)


def _sweep(lidar: Lidar, T_world_lidar: np.ndarray):
    for tick in range(lidar.ticks_per_sweep):
        scan = lidar.process(tick, T_world_lidar, {})
    return scan


@pytest.mark.parametrize("backend", ["pybullet", "embree"])
def test_lidar_in_a_box_measures_the_walls(client: int, backend: str) -> None:
    caster = _caster(backend, client, _room(client))
    T = make_T(np.eye(3), np.array([0.4, -0.3, 1.0]))
    cfg = LidarConfig(range_noise_m=0.0)
    scan = _sweep(Lidar(cfg, 500.0, np.random.default_rng(0), caster), T)
    # A closed room returns every ray: 16 beams x 1024 azimuths.
    assert len(scan) == cfg.n_beams * cfg.azimuth_steps
    r = np.linalg.norm(scan.points_m, axis=1)
    expected = _room_range(T[:3, 3], scan.points_m / r[:, None])
    # Noise off: ray casts are exact up to Bullet's float precision (well under a millimetre).
    assert np.max(np.abs(r - expected)) < 1e-3
    # Point times span the 100 ms sweep: slices at every 2 ms tick from 0 to 98 ms.
    assert scan.time_offset_s.min() == 0.0 and 0.095 <= scan.time_offset_s.max() < 0.1
    assert set(np.unique(scan.ring)) == set(range(16))

    noisy = _sweep(Lidar(LidarConfig(), 500.0, np.random.default_rng(1), caster), T)
    rn = np.linalg.norm(noisy.points_m, axis=1)
    err = rn - _room_range(T[:3, 3], noisy.points_m / rn[:, None])
    # 16k samples: the mean within 5 standard errors of 0 and the std within 5 % of 2 cm.
    assert abs(err.mean()) < 5 * 0.02 / np.sqrt(len(err))
    assert abs(err.std() - 0.02) < 0.001


@pytest.mark.parametrize("backend", ["pybullet", "embree"])
def test_moving_lidar_scan_is_distorted_by_its_motion(client: int, backend: str) -> None:
    """A sensor moving at 1 m/s during the sweep: each slice is cast from its own pose, so the
    points deskewed with the true pose at their time land on the walls, unlike the raw scan."""
    caster = _caster(backend, client, _room(client))
    lidar = Lidar(LidarConfig(range_noise_m=0.0), 500.0, np.random.default_rng(0), caster)
    v = np.array([1.0, 0.0, 0.0])
    p0 = np.array([-0.5, 0.0, 1.0])
    for tick in range(lidar.ticks_per_sweep):
        scan = lidar.process(tick, make_T(np.eye(3), p0 + v * tick / 500.0), {})
    world = scan.points_m + p0 + v * scan.time_offset_s[:, None]
    raw = scan.points_m + p0

    def wall_dist(p: np.ndarray) -> np.ndarray:
        lo = np.array([-ROOM_HALF_M[0], -ROOM_HALF_M[1], 0.0])
        hi = np.array([ROOM_HALF_M[0], ROOM_HALF_M[1], ROOM_HEIGHT_M])
        return np.minimum(np.abs(p - lo), np.abs(p - hi)).min(axis=1)

    assert np.max(wall_dist(world)) < 1e-3
    assert np.percentile(wall_dist(raw), 90) > 0.02  # the raw sweep is smeared by up to 0.1 m


def test_lidar_mask_leaves_out_the_robot(client: int) -> None:
    """Rays cast from inside the A1's trunk: without the mask they hit the trunk, with it none do."""
    _room(client)
    a1 = load_a1(client, (0.0, 0.0))
    pos, q = pb.getBasePositionAndOrientation(a1.body_id, physicsClientId=client)
    T = make_T(np.array(pb.getMatrixFromQuaternion(q)).reshape(3, 3), np.array(pos))
    cfg = LidarConfig(min_range_m=0.0, range_noise_m=0.0)
    hit_all = _sweep(Lidar(cfg, 500.0, np.random.default_rng(0), PybulletCaster(client, ALL_GROUPS)), T)
    masked = _sweep(Lidar(cfg, 500.0, np.random.default_rng(0), PybulletCaster(client, SENSOR_RAY_MASK)), T)
    r_all = np.linalg.norm(hit_all.points_m, axis=1)
    r_masked = np.linalg.norm(masked.points_m, axis=1)
    # Rays that start inside a convex shape do not report it, but hips, thighs and the trunk's
    # neighbours all around the origin do: a third of the sweep hits the robot itself.
    assert np.mean(r_all < 0.3) > 0.2
    expected = _room_range(T[:3, 3], masked.points_m / r_masked[:, None])
    assert np.max(np.abs(r_masked - expected)) < 1e-3  # every ray reaches the room


def _camera_pose(c: int) -> np.ndarray:
    """Pitched down 10 deg and turned 35 deg, so depth varies along both image axes."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("z", 35, degrees=True).as_matrix() @ R_base_optical(np.radians(10.0))
    return make_T(R, np.array([-1.5, 0.3, 1.0]))


def test_depth_agrees_with_ray_cast_range(client: int) -> None:
    _room(client)
    col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.3, 0.4, 0.5], physicsClientId=client)
    vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[0.3, 0.4, 0.5], rgbaColor=[0.2, 0.5, 0.8, 1],
                               physicsClientId=client)
    pb.createMultiBody(0, col, vis, [0.5, 0.0, 0.5], physicsClientId=client)
    cam = RgbdCamera(RgbdConfig(depth_noise_m=0.0), np.random.default_rng(0))
    T = _camera_pose(client)
    frame = cam.process(client, 0.0, T)
    K = cam.info.K
    vv, uu = np.mgrid[5:cam.info.height:12, 5:cam.info.width:12]
    rays_cam = np.linalg.inv(K) @ np.vstack([uu.ravel(), vv.ravel(), np.ones(uu.size)])  # z = 1
    rays_w = (T[:3, :3] @ rays_cam).T
    res = pb.rayTestBatch(np.tile(T[:3, 3], (len(rays_w), 1)), T[:3, 3] + 30 * rays_w, physicsClientId=client)
    frac = np.array([r[2] for r in res])
    z_ray = 30 * frac  # the ray's z component in the camera is 1 per unit of the scaled ray
    z_img = frame.depth.depth_m[vv.ravel(), uu.ravel()]
    err = np.abs(z_img - z_ray)
    # Off depth edges the depth matches the ray through the pixel to z-buffer precision (< 1 mm);
    # a principal point off by half a pixel gives ~5 mm median error on this tilted, turned view.
    assert np.median(err) < 0.001
    assert np.mean(err < 0.01) > 0.97


def test_depth_noise_grows_with_range_and_far_is_nan(client: int) -> None:
    _room(client)
    cam = RgbdCamera(RgbdConfig(far_m=3.0), np.random.default_rng(0))
    exact = RgbdCamera(RgbdConfig(far_m=3.0, depth_noise_m=0.0), np.random.default_rng(0))
    T = make_T(R_base_optical(0.0), np.array([-2.5, 0.0, 1.0]))  # looking +x: far wall at 5.5 m
    d, d0 = cam.process(client, 0.0, T).depth.depth_m, exact.process(client, 0.0, T).depth.depth_m
    assert np.isnan(d0[cam.info.height // 2, cam.info.width // 2])  # the wall is beyond far
    both = np.isfinite(d) & np.isfinite(d0)
    rel = (d[both] - d0[both]) / d0[both] ** 2
    assert abs(rel.std() - 0.01) < 0.002  # sigma = 1 cm at 1 m, growing with z^2


def test_stereo_disparity_agrees_with_depth(client: int) -> None:
    """A textured plane at known distances: block-matched disparity gives Z = B f / d."""
    import cv2

    tex = make_texture(np.random.default_rng(3), 256)
    path = "/tmp/msotq_test_stereo_tex.png"
    cv2.imwrite(path, cv2.cvtColor(tex, cv2.COLOR_RGB2BGR))
    tid = pb.loadTexture(path, physicsClientId=client)
    stereo = StereoCamera(StereoConfig())
    f = stereo.info_left.fx
    B = stereo.cfg.baseline_m
    for Z in (1.5, 2.5):
        body = pb.createMultiBody(0, -1, pb.createVisualShape(pb.GEOM_BOX, halfExtents=[0.01, 2.5, 2.0],
                                                             physicsClientId=client), [Z, 0, 0],
                                  physicsClientId=client)
        pb.changeVisualShape(body, -1, textureUniqueId=tid, physicsClientId=client)
        # Camera at the origin looking +x; the plane's face is at x = Z - 0.01.
        T_left = make_T(R_base_optical(0.0), np.zeros(3))
        T_right = T_left @ make_T(np.eye(3), np.array([B, 0, 0]))
        pair = stereo.process(client, 0.0, T_left, T_right)
        sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=32, blockSize=7, P1=8 * 49, P2=32 * 49,
                                     uniquenessRatio=5)
        disp = sgbm.compute(pair.left, pair.right).astype(np.float32) / 16.0
        valid = disp[40:-40, 60:-40]
        valid = valid[valid > 0]
        Z_est = B * f / np.median(valid)
        # Sub-pixel matching to ~0.1 px of a ~10 px disparity: within 3 % of the plane's depth.
        assert abs(Z_est - (Z - 0.01)) / Z < 0.03, (Z, Z_est)
        pb.removeBody(body, physicsClientId=client)


def test_imu_at_rest_reads_gravity_within_noise() -> None:
    cfg = ImuConfig()
    imu = Imu(cfg, np.random.default_rng(0))
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("xyz", [0.2, -0.1, 1.0]).as_matrix()  # tilted and turned
    samples = []
    for k in range(2001):  # 4 s at 500 Hz
        samples += imu.process(ImuTruth(k / 500.0, R, np.zeros(3), np.zeros(3)))
    acc = np.array([s.accel_mps2 for s in samples])
    gyr = np.array([s.gyro_radps for s in samples])
    assert len(samples) == 800 - 1 + 1  # 200 Hz over 4 s, the first sample at 5 ms
    expected = R.T @ np.array([0, 0, GRAVITY_MPS2])  # specific force at rest points up
    sigma_a = cfg.accel_noise_density * np.sqrt(cfg.rate_hz)
    sigma_g = cfg.gyro_noise_density * np.sqrt(cfg.rate_hz)
    # Mean within 5 standard errors plus the bias random walk's 3-sigma over 4 s.
    tol_a = 5 * sigma_a / np.sqrt(len(acc)) + 3 * cfg.accel_bias_random_walk * np.sqrt(4.0)
    tol_g = 5 * sigma_g / np.sqrt(len(gyr)) + 3 * cfg.gyro_bias_random_walk * np.sqrt(4.0)
    assert np.all(np.abs(acc.mean(axis=0) - expected) < tol_a)
    assert np.all(np.abs(gyr.mean(axis=0)) < tol_g)
    # The white noise is discretised as density * sqrt(rate): per-axis std within 10 %.
    assert np.allclose(acc.std(axis=0), sigma_a, rtol=0.1)
    assert np.allclose(gyr.std(axis=0), sigma_g, rtol=0.1)


def _integrate(samples, R0, p0, v0):
    """Strapdown integration (the samples are period means: rotate by exp(w dt), midpoint R)."""
    from scipy.spatial.transform import Rotation

    g = np.array([0, 0, -GRAVITY_MPS2])
    R, p, v = R0.copy(), p0.copy(), v0.copy()
    dt = 1.0 / 200.0
    for s in samples:
        dR = Rotation.from_rotvec(s.gyro_radps * dt).as_matrix()
        R_mid = R @ Rotation.from_rotvec(s.gyro_radps * dt / 2).as_matrix()
        a = R_mid @ s.accel_mps2 + g
        p = p + v * dt + 0.5 * a * dt * dt
        v = v + a * dt
        R = R @ dR
    return R, p, v


def test_imu_integrates_to_the_ground_truth_pose() -> None:
    """The simulator's IMU over 2 s of the kinematic A1's walk, from the true initial state (this
    isolates the IMU model): noise-free, then the same states through a noisy BMI088 `Imu`."""
    from msotq.sim.simulation import Simulation
    from scipy.spatial.transform import Rotation

    over = {"sim": {"world": {"scenario": "open", "n_blocks": 0}, "a1_motion": {"follow_distance_m": 1.0},
                    "imu": {"gyro_noise_density": 0.0, "accel_noise_density": 0.0,
                            "gyro_bias_random_walk": 0.0, "accel_bias_random_walk": 0.0}}}
    sim = Simulation(load_config(overrides=over), seed=2, horizon_s=3.0, sensors=frozenset({"imu"}))
    try:
        gts, samples, states = [], [], []
        for _ in range(1001):
            st = sim.step()
            gts.append(st.gt)
            samples += st.imu
            states.append(sim.imu_truth(st.gt))
    finally:
        sim.close()
    noisy_imu = Imu(ImuConfig(), np.random.default_rng(5))
    noisy = [s for x in states for s in noisy_imu.process(x)]
    assert [s.stamp_s for s in noisy] == [s.stamp_s for s in samples]
    t_gt = np.array([g.t_s for g in gts])
    k0 = int(np.searchsorted(t_gt, samples[0].stamp_s - 0.005 - 1e-9))
    k1 = int(np.searchsorted(t_gt, samples[-1].stamp_s - 1e-9))
    assert np.isclose(t_gt[k0], samples[0].stamp_s - 0.005) and np.isclose(t_gt[k1], samples[-1].stamp_s)
    G0, G1 = gts[k0].T_world_imu, gts[k1].T_world_imu
    v0 = states[k0].v_world_mps
    assert np.linalg.norm(G1[:3, 3] - G0[:3, 3]) > 0.3  # the A1 walked

    def errors(imu_samples):
        R, p, _ = _integrate(imu_samples, G0[:3, :3], G0[:3, 3], v0)
        rot = np.degrees(np.linalg.norm(Rotation.from_matrix(R.T @ G1[:3, :3]).as_rotvec()))
        return np.linalg.norm(p - G1[:3, 3]), rot

    pos_err, rot_err_deg = errors(samples)
    # Noise-free: the samples are exact period means of the sampled motion; what is left is
    # the linear interpolation of the 2 ms physics ticks at the 5 ms sample times.
    assert pos_err < 0.005 and rot_err_deg < 0.01
    pos_err, rot_err_deg = errors(noisy)
    # Over 2 s accel white noise gives ~2 mm, the bias walk ~0.4 mm, gyro noise ~0.005 deg:
    # 2 cm and 0.05 deg are several sigma above that.
    assert pos_err < 0.02 and rot_err_deg < 0.05
