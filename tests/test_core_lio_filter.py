"""The C++ LIO filter steps (msotq.slam.lio_kernel) against their NumPy references:
preprocessing, IMU propagation with covariance, backward de-skew, the whole iterated update,
the map insert into empty voxels and the bounded kNN; finite differences for the propagation
Jacobian; bad input raises ValueError."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from msotq.calibration import Calibration
from msotq.config.lio import LioConfig
from msotq.geometry.se3 import exp_so3
from msotq.slam import imu_propagation as ip
from msotq.slam import lio_kernel as lk
from msotq.slam.ikdtree import IkdTree
from msotq.slam.lio import LioOdometry, iterated_update
from msotq.slam.lio_reference import ReferenceMap
from msotq.slam.lio_reference import point_to_plane_terms as numpy_terms
from msotq.types import ImuBatch, LidarScan
from tests.lio_synth import Motion, make_imu, make_scan, room_boxes, sample_box_surfaces


def _state(rng: np.random.Generator) -> ip.NavState:
    return ip.NavState(exp_so3(rng.normal(scale=0.5, size=3)), rng.normal(size=3), rng.normal(scale=0.5, size=3),
                       rng.normal(scale=0.01, size=3), rng.normal(scale=0.05, size=3), np.array([0.05, -0.1, -9.8]))


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return A @ A.T * 1e-3 + np.eye(n) * 1e-4


@pytest.mark.parametrize("cov_step_s", [0.02, 0.0])
def test_propagation_matches_numpy(cov_step_s: float) -> None:
    rng = np.random.default_rng(0)
    imu = make_imu(Motion(), 0.0, 2.0, rng=rng)
    # A 0.6 s hole in the samples: a coasting segment of its own.
    keep = (imu.stamp_s < 1.0) | (imu.stamp_s > 1.6)
    imu = ImuBatch(imu.stamp_s[keep], imu.gyro_radps[keep], imu.accel_mps2[keep])
    x, P, noise = _state(rng), _spd(rng, 18), ip.ImuNoise(0.2, 0.05, 2e-4, 3e-4)
    for t0, t1 in [(0.003, 0.1031), (0.9, 1.72), (0.2, 0.2)]:
        a = ip.propagate(x, P, t0, t1, imu.gyro_radps[0], imu.accel_mps2[0], imu, noise, 0.5, cov_step_s)
        b = lk.propagate(x, P, t0, t1, imu.gyro_radps[0], imu.accel_mps2[0], imu, noise, 0.5, cov_step_s)
        # The same algebra in a different order of operations: rounding only.
        for f in ("R", "p", "v", "bg", "ba", "g"):
            np.testing.assert_allclose(getattr(b[0], f), getattr(a[0], f), atol=1e-12)
        np.testing.assert_allclose(b[1], a[1], rtol=1e-10, atol=1e-15)
        for f in ("t_s", "R", "p", "v", "omega_imu", "acc_world"):
            np.testing.assert_allclose(getattr(b[2], f), getattr(a[2], f), atol=1e-12)
        assert b[3] == a[3]
    assert lk.propagate(x, P, 0.9, 1.72, imu.gyro_radps[0], imu.accel_mps2[0], imu, noise)[3] == 1


def test_propagation_jacobian_matches_finite_differences() -> None:
    """With Q = 0 and P0 = e_i e_iᵀ, one segment gives P1 = F e_i (F e_i)ᵀ: column i of F up to
    sign, against the nominal propagation of x ⊞ ε e_i differenced with ⊟."""
    rng = np.random.default_rng(1)
    x = _state(rng)
    dt = 0.005
    gyro, acc = np.array([0.3, -0.2, 0.5]), np.array([0.4, 0.1, 9.6])
    empty = ImuBatch.empty()
    zero = ip.ImuNoise(0.0, 0.0, 0.0, 0.0)
    base = lk.propagate(x, np.zeros((18, 18)), 0.0, dt, gyro, acc, empty, zero, cov_step_s=0.0)[0]
    eps = 1e-6
    for i in range(18):
        if i >= 15:  # gravity keeps its norm under ⊞: its radial direction is not a state
            continue
        e = np.zeros(18)
        e[i] = 1.0
        P1 = lk.propagate(x, np.outer(e, e), 0.0, dt, gyro, acc, empty, zero, cov_step_s=0.0)[1]
        j = int(np.argmax(np.diag(P1)))
        col = P1[:, j] / np.sqrt(P1[j, j])
        xp = lk.propagate(ip.boxplus(x, eps * e), np.zeros((18, 18)), 0.0, dt, gyro, acc, empty, zero)[0]
        xm = lk.propagate(ip.boxplus(x, -eps * e), np.zeros((18, 18)), 0.0, dt, gyro, acc, empty, zero)[0]
        fd = (ip.boxminus(xp, base) - ip.boxminus(xm, base)) / (2 * eps)
        # F is FAST-LIO2's first-order transition: it leaves out the dt²/2 terms by which
        # attitude and accel bias move the position through the acceleration, |a| dt²/2 =
        # 1.2e-4 here; twice that bounds the difference, against O(1) and O(dt) entries.
        sign = np.sign(col @ fd) or 1.0
        np.testing.assert_allclose(sign * col, fd, atol=np.linalg.norm(acc) * dt**2)


def test_deskew_matches_numpy() -> None:
    rng = np.random.default_rng(2)
    imu = make_imu(Motion(), 0.0, 1.0, rng=rng)
    x, P = _state(rng), _spd(rng, 18)
    x1, _, trace, _ = ip.propagate(x, P, 0.5, 0.6, imu.gyro_radps[0], imu.accel_mps2[0], imu, ip.ImuNoise())
    pts = rng.normal(size=(2000, 3)) * 10
    t = rng.uniform(0.48, 0.6, 2000)  # some before the trace: its first segment extrapolates
    np.testing.assert_allclose(lk.deskew_to_end(pts, t, trace, x1.R, x1.p),
                               ip.deskew_to_end(pts, t, trace, x1.R, x1.p), atol=1e-10)


def test_preprocess_matches_numpy() -> None:
    rng = np.random.default_rng(3)
    n = 5000
    pts = rng.normal(size=(n, 3)) * 20
    pts[rng.choice(n, 200, replace=False)] = np.nan
    pts[rng.choice(n, 50, replace=False), 1] = np.inf
    off = rng.uniform(0, 0.1, n)
    off[rng.choice(n, 30, replace=False)] = np.nan
    scan = LidarScan(10.0, pts, np.zeros(n, np.float32), off, np.zeros(n, np.uint16))
    cal = Calibration()
    cfg = LioConfig(point_decimation=3, min_range_m=2.0, max_range_m=40.0)
    core = LioOdometry(cfg, cal, backend="core")
    ref = LioOdometry(cfg, cal, backend="reference")
    a, ta = core._preprocess(scan)
    b, tb = ref._preprocess(scan)
    np.testing.assert_allclose(a, b, atol=1e-12)
    np.testing.assert_array_equal(ta, tb)
    assert core.stats["nan_points_dropped"] == ref.stats["nan_points_dropped"] > 0


@pytest.fixture(scope="module")
def room_map():
    boxes = room_boxes()
    surface = sample_box_surfaces(boxes, 0.05)
    tree, ref = IkdTree(0.1), ReferenceMap(0.1)
    tree.add_points(surface)
    ref.add_points(surface)
    m = Motion()
    t = 2.5
    scan, _ = make_scan(m, t, boxes, moving=False)
    return tree, ref, scan.points_m[::3], m.R(t), m.position(t)


@pytest.mark.parametrize("dim", [18, 6])
def test_iekf_update_matches_numpy(room_map, dim: int) -> None:
    """The whole update in one core call against iterated_update over the NumPy terms, from a
    prior 10 cm / 2° off. With reuse_radius_m = 0 the core's neighbour reuse is exact."""
    tree, ref, pts, R_true, p_true = room_map
    np.testing.assert_allclose(np.sort(tree.points(), axis=0), np.sort(ref.points(), axis=0))
    rng = np.random.default_rng(4)
    R0 = R_true @ exp_so3(np.deg2rad([1.0, -1.5, 2.0]))
    p0 = p_true + np.array([0.08, -0.06, 0.04])
    P0 = _spd(rng, dim)
    P0[:3, :3] += np.eye(3) * np.deg2rad(3.0) ** 2
    P0[3:6, 3:6] += np.eye(3) * 0.2**2
    cfg = LioConfig(max_iterations=6, convergence_threshold=1e-4)
    if dim == 18:
        x0 = ip.NavState(R0, p0, np.array([0.3, 0.0, 0.1]), np.zeros(3), np.zeros(3), np.array([0.0, 0.1, -9.81]))
        extra0 = np.concatenate([x0.v, x0.bg, x0.ba, x0.g])
        boxplus, boxminus = ip.boxplus, ip.boxminus
    else:
        from msotq.slam.lio import _Pose, _pose_boxminus, _pose_boxplus

        x0, extra0, boxplus, boxminus = _Pose(R0, p0), np.zeros(0), _pose_boxplus, _pose_boxminus

    def terms(p_body, R, p):
        return numpy_terms(ref, p_body, R, p)

    x_ref, P_ref, info = iterated_update(x0, P0, pts, lambda s: (s.R, s.p), boxplus, boxminus, terms, cfg)
    out = lk.iekf_update(tree, pts, R0, p0, extra0, P0, max_iterations=6, convergence_threshold=1e-4,
                         reuse_radius_m=0.0)
    assert out["iterations"] == info.iterations and out["converged"] == info.converged
    assert out["n_valid"] == info.n_valid and not out["degenerate"]
    # The same iterates up to rounding: 1e-9 m and rad after several iterations.
    np.testing.assert_allclose(out["R"], x_ref.R, atol=1e-9)
    np.testing.assert_allclose(out["p"], x_ref.p, atol=1e-9)
    if dim == 18:
        np.testing.assert_allclose(out["extra"], np.concatenate([x_ref.v, x_ref.bg, x_ref.ba, x_ref.g]), atol=1e-9)
        assert abs(np.linalg.norm(out["extra"][9:]) - np.linalg.norm(x0.g)) < 1e-12
    np.testing.assert_allclose(out["P"], P_ref, rtol=1e-7, atol=1e-14)
    # And it did its job: millimetres, hundredths of a degree (noise-free scan, exact surfaces).
    assert np.linalg.norm(out["p"] - p_true) < 0.01
    # Later iterations reused some neighbours, exactly.
    assert out["n_searched"] < out["iterations"] * len(pts)


def test_iekf_update_degenerate_keeps_the_prior(room_map) -> None:
    tree, _, pts, R_true, p_true = room_map
    P0 = np.eye(6) * 1e-2
    out = lk.iekf_update(tree, pts[:10], R_true, p_true, np.zeros(0), P0, min_points=20)
    assert out["degenerate"] and out["iterations"] == 1
    np.testing.assert_array_equal(out["P"], P0)
    np.testing.assert_array_equal(out["p"], p_true)


def test_add_points_to_empty_voxels_matches_numpy() -> None:
    rng = np.random.default_rng(5)
    tree, ref = IkdTree(0.2), ReferenceMap(0.2)
    for _ in range(5):
        pts = rng.uniform(-3, 3, size=(800, 3))
        assert tree.add_points_to_empty_voxels(pts) == ref.add_points_to_empty_voxels(pts)
        np.testing.assert_allclose(np.sort(tree.points(), axis=0), np.sort(ref.points(), axis=0))
    # After a delete the freed voxels take points again (the occupancy set is rebuilt).
    assert tree.crop_outside(np.zeros(3), 1.5) == ref.crop_outside(np.zeros(3), 1.5) > 0
    pts = rng.uniform(-3, 3, size=(800, 3))
    assert tree.add_points_to_empty_voxels(pts) == ref.add_points_to_empty_voxels(pts) > 0
    np.testing.assert_allclose(np.sort(tree.points(), axis=0), np.sort(ref.points(), axis=0))
    # One point per voxel.
    keys = np.floor(tree.points() / 0.2).astype(np.int64)
    assert len(np.unique(keys, axis=0)) == len(keys)


def test_bounded_knn_is_exact() -> None:
    rng = np.random.default_rng(6)
    pts = rng.uniform(-5, 5, size=(5000, 3))
    tree = IkdTree(0.01)
    tree.add_points(pts, downsample=False)
    q = rng.uniform(-6, 6, size=(300, 3))
    d_ref, _ = cKDTree(pts).query(q, k=5)
    d, nb = tree.knn(q, 5, max_dist_sq=0.5)
    within = d_ref**2 <= 0.5
    np.testing.assert_allclose(d[within], d_ref[within] ** 2, rtol=1e-12)
    assert np.all(np.isinf(d[~within])) and np.all(np.isnan(nb[~within]))


def test_core_filter_matches_the_numpy_filter() -> None:
    """LioOdometry end to end on the C++ path and on the NumPy path: the same poses."""
    rng = np.random.default_rng(7)
    m, boxes = Motion(), room_boxes()
    imu = make_imu(m, 0.0, 2.5, rng=rng, gyro_bias=np.array([0.003, -0.002, 0.004]))
    scans = [make_scan(m, k * 0.1, boxes, rng=rng, range_noise_m=0.02, n_azimuth=180)[0] for k in range(22)]
    cfg = LioConfig(point_decimation=1, reuse_neighbours_m=0.0)
    runs = []
    for backend in ("core", "reference"):
        odo = LioOdometry(cfg, Calibration(), backend=backend)
        runs.append([odo.process(s, imu.between(s.stamp_s - 0.1, s.end_stamp_s)) for s in scans])
    for a, b in zip(*runs):
        assert a.valid == b.valid
        # Rounding differences only, though they pass through 22 scans of kNN decisions.
        np.testing.assert_allclose(a.T_world_base, b.T_world_base, atol=1e-6)
        np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-4, atol=1e-12)


@pytest.mark.parametrize("call", [
    lambda x, P, imu: lk.propagate(x, P, 0.2, 0.1, np.zeros(3), np.zeros(3), imu, ip.ImuNoise()),  # t1 < t0
    lambda x, P, imu: lk.propagate(x, P, 0.0, 0.1, np.zeros(3), np.zeros(3),
                                   ImuBatch(np.array([0.05, 0.02]), np.zeros((2, 3)), np.zeros((2, 3))),
                                   ip.ImuNoise()),  # stamps backwards
    lambda x, P, imu: lk.propagate(x, P, 0.0, 0.1, np.zeros(3), np.zeros(3),
                                   ImuBatch(np.array([0.05]), np.full((1, 3), np.nan), np.zeros((1, 3))),
                                   ip.ImuNoise()),  # NaN gyro
    lambda x, P, imu: lk.propagate(x, P[:6, :6], 0.0, 0.1, np.zeros(3), np.zeros(3), imu, ip.ImuNoise()),
    lambda x, P, imu: lk.propagate(ip.NavState(x.R * 2, x.p, x.v, x.bg, x.ba, x.g), P, 0.0, 0.1, np.zeros(3),
                                   np.zeros(3), imu, ip.ImuNoise()),  # not a rotation
    lambda x, P, imu: lk.deskew_to_end(np.zeros((3, 3)), np.zeros(2), ip.propagate(
        x, P, 0.0, 0.1, np.zeros(3), np.zeros(3), imu, ip.ImuNoise())[2], x.R, x.p),  # times vs points
    lambda x, P, imu: lk.iekf_update(IkdTree(0.1), np.zeros((5, 3)), x.R, x.p, np.zeros(0), -np.eye(6)),  # P0
    lambda x, P, imu: lk.iekf_update(IkdTree(0.1), np.zeros((5, 3)), x.R, x.p, np.zeros(5), np.eye(6)),  # extra
    lambda x, P, imu: lk.iekf_update(IkdTree(0.1), np.full((5, 3), np.inf), x.R, x.p, np.zeros(0), np.eye(6)),
    lambda x, P, imu: lk.preprocess_scan(np.zeros((4, 3)), np.zeros(4), 0.0, 0, 0.5, 50.0, np.eye(3), np.zeros(3)),
    lambda x, P, imu: lk.preprocess_scan(np.zeros((4, 3)), np.zeros(3), 0.0, 1, 0.5, 50.0, np.eye(3), np.zeros(3)),
])
def test_bad_input_raises_value_error(call) -> None:
    rng = np.random.default_rng(8)
    x = _state(rng)
    imu = ImuBatch(np.array([0.05]), np.zeros((1, 3)), np.full((1, 3), 9.8))
    with pytest.raises(ValueError):
        call(x, _spd(rng, 18), imu)
