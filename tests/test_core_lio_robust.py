"""The C++ kernel's adaptive gate and Geman-McClure weights against the NumPy reference, and
the LiDAR-only pieces built on them: the adaptive threshold and the degeneracy measure."""

from __future__ import annotations

import numpy as np
import pytest

from msotq.geometry import exp_so3
from msotq.slam.ikdtree import IkdTree
from msotq.slam.lio import AdaptiveThreshold, degeneracy
from msotq.slam.lio_kernel import iekf_update, point_to_plane_terms
from msotq.slam.lio_reference import point_to_plane_terms as numpy_terms
from tests.test_core_lio_kernel import room_surfaces


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(1)
    tree = IkdTree(0.1)
    tree.add_points(room_surfaces(rng, 20000))
    R, p = exp_so3(np.array([0.02, -0.01, 0.3])), np.array([0.4, -0.2, 1.1])
    world = room_surfaces(rng, 200)
    world += rng.normal(scale=0.01, size=world.shape)
    body = (world - p) @ R
    return tree, body, R, p


@pytest.mark.parametrize("gate_m, kernel_m", [(0.3, 0.0), (0.0, 0.05), (0.5, 0.1), (2.0, 0.02)])
def test_gate_and_kernel_match_the_reference(scene, gate_m: float, kernel_m: float) -> None:
    """Same residuals kept and the same weighted normal equations on both backends, also off the
    true pose (so that the gate and the weights matter)."""
    tree, body, R, p = scene
    p_off = p + np.array([0.15, -0.1, 0.05])
    kw = dict(max_correspondence_m=gate_m, kernel_scale_m=kernel_m)
    a = point_to_plane_terms(tree, body, R, p_off, **kw)
    b = numpy_terms(tree, body, R, p_off, **kw)
    assert a.n_valid == b.n_valid > 100
    np.testing.assert_allclose(a.HtRinvH, b.HtRinvH, rtol=1e-8, atol=1e-6)
    np.testing.assert_allclose(a.HtRinvz, b.HtRinvz, rtol=1e-8, atol=1e-6)


def test_the_gate_keeps_only_residuals_within_it(scene) -> None:
    tree, body, R, p = scene
    t = point_to_plane_terms(tree, body, R, p + np.array([0.3, 0.0, 0.0]), max_correspondence_m=0.1,
                             return_rows=True)
    assert t.n_valid > 0 and np.all(np.abs(t.residual_m[t.valid.astype(bool)]) <= 0.1)


def test_robust_update_converges_from_half_a_metre(scene) -> None:
    """With a wide gate and a kernel, the iterated update reaches the true pose from 0.5 m and 5°
    off, where FAST-LIO2's range score rejects most pairs (1 cm: the points' noise)."""
    tree, body, R, p = scene
    R0, p0 = R @ exp_so3(np.array([0.0, 0.0, np.radians(5.0)])), p + np.array([0.4, -0.3, 0.05])
    P0 = np.diag([0.05**2] * 3 + [0.5**2] * 3)
    out = iekf_update(tree, body, R0, p0, np.zeros(0), P0, max_iterations=50, convergence_threshold=1e-5,
                      max_correspondence_m=1.5, kernel_scale_m=0.5)
    out = iekf_update(tree, body, out["R"], out["p"], np.zeros(0), P0, max_iterations=50,
                      convergence_threshold=1e-5, max_correspondence_m=0.15, kernel_scale_m=0.05)
    assert np.linalg.norm(out["p"] - p) < 0.01
    assert np.degrees(np.linalg.norm(exp_log(R.T @ out["R"]))) < 0.1
    np.testing.assert_allclose(out["information"], out["information"].T, atol=1e-6)


def exp_log(R: np.ndarray) -> np.ndarray:
    from msotq.slam.imu_propagation import log_so3
    return log_so3(R)


@pytest.mark.parametrize("kwargs", [dict(max_correspondence_m=-1.0), dict(kernel_scale_m=np.nan),
                                    dict(kernel_scale_m=np.inf)])
def test_bad_gate_raises(scene, kwargs) -> None:
    tree, body, R, p = scene
    with pytest.raises(ValueError):
        point_to_plane_terms(tree, body, R, p, **kwargs)
    with pytest.raises(ValueError):
        iekf_update(tree, body, R, p, np.zeros(0), np.eye(6), **kwargs)


def test_adaptive_threshold_follows_the_observed_prior_error() -> None:
    th = AdaptiveThreshold(initial_m=2.0, min_motion_m=0.1)
    assert th.sigma_m() == 2.0
    th.update(np.eye(3), np.array([0.05, 0.0, 0.0]), 50.0)  # below min motion: not counted
    assert th.sigma_m() == 2.0
    th.update(np.eye(3), np.array([0.3, 0.0, 0.0]), 50.0)
    th.update(np.eye(3), np.array([0.0, 0.4, 0.0]), 50.0)
    assert th.sigma_m() == pytest.approx(np.sqrt((0.09 + 0.16) / 2))
    th2 = AdaptiveThreshold(2.0, 0.1)
    th2.update(exp_so3(np.array([0.0, 0.0, 0.01])), np.zeros(3), 20.0)  # rotation counts at the range
    assert th2.sigma_m() == pytest.approx(2 * 20.0 * np.sin(0.005), rel=1e-9)


def _information(normals: np.ndarray, pts: np.ndarray) -> np.ndarray:
    H = np.hstack([np.cross(pts, normals), normals])
    return H.T @ H


def test_degeneracy_sees_one_plane_and_a_corridor() -> None:
    rng = np.random.default_rng(2)
    floor = np.c_[rng.uniform(-10, 10, (500, 2)), np.zeros(500)]
    up = np.tile([0.0, 0.0, 1.0], (500, 1))
    eig, _ = degeneracy(_information(up, floor), 10.0)
    assert np.sum(eig < 1e-9) >= 2  # x, y and yaw unobserved

    # A corridor along x: floor, ceiling and two walls, nothing across it.
    walls = [np.c_[rng.uniform(-20, 20, 400), np.full(400, s * 1.5), rng.uniform(0, 3, 400)] for s in (-1, 1)]
    ny = [np.tile([0.0, 1.0, 0.0], (400, 1))] * 2
    ceil = np.c_[rng.uniform(-20, 20, (400, 1)), rng.uniform(-1.5, 1.5, (400, 1)), np.full((400, 1), 3.0)]
    pts = np.vstack([floor[:400] * [2, 0.075, 0], *walls, ceil])
    nrm = np.vstack([up[:400], *ny, up[:400]])
    eig, vec = degeneracy(_information(nrm, pts), 10.0)
    assert eig[0] < 1e-9 and abs(vec[3, 0]) > 0.99  # the weak direction is translation along x

    # A 10 x 10 x 3 m room: walls across both axes, nothing weak at its 5 m scale.
    u = rng.uniform(-5, 5, (300, 2))
    faces = [(np.c_[u, np.zeros(300)], [0, 0, 1]), (np.c_[u, np.full(300, 3.0)], [0, 0, 1])]
    for axis in (0, 1):
        for side in (-5.0, 5.0):
            q = np.c_[rng.uniform(-5, 5, 300), rng.uniform(-5, 5, 300), rng.uniform(0, 3, 300)]
            q[:, axis] = side
            faces.append((q, np.eye(3)[axis]))
    room_pts = np.vstack([f[0] for f in faces])
    room_n = np.vstack([np.tile(f[1], (300, 1)) for f in faces])
    assert degeneracy(_information(room_n, room_pts), 5.0)[0][0] > 0.02
