"""The C++ point-to-plane kernel against references: a NumPy brute-force plane fit and
neighbour search, finite differences of its own residuals for the Jacobian, and the LIO
engineer's NumPy backend (`msotq.slam.lio_reference`).

These are unit tests of one stage: they feed a known pose to isolate the kernel from the filter.
"""

from __future__ import annotations

import numpy as np
import pytest

from msotq.geometry import exp_so3
from msotq.slam.ikdtree import IkdTree
from msotq.slam.lio_kernel import fit_plane, point_to_plane_terms


def room_surfaces(rng: np.random.Generator, n: int) -> np.ndarray:
    """Points on a 12 x 8 x 3 m room (floor, ceiling, four walls) and a 1 m crate."""
    u = rng.uniform(size=(n, 2))
    faces = [
        np.c_[u[:, 0] * 12 - 6, u[:, 1] * 8 - 4, np.zeros(n)],
        np.c_[u[:, 0] * 12 - 6, u[:, 1] * 8 - 4, np.full(n, 3.0)],
        np.c_[np.full(n, -6.0), u[:, 0] * 8 - 4, u[:, 1] * 3],
        np.c_[np.full(n, 6.0), u[:, 0] * 8 - 4, u[:, 1] * 3],
        np.c_[u[:, 0] * 12 - 6, np.full(n, -4.0), u[:, 1] * 3],
        np.c_[u[:, 0] * 12 - 6, np.full(n, 4.0), u[:, 1] * 3],
        np.c_[np.full(n // 4, 2.0), u[: n // 4, 0] + 1, u[: n // 4, 1]],  # crate face
    ]
    return np.vstack(faces)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(0)
    tree = IkdTree(0.1)
    tree.add_points(room_surfaces(rng, 20000))
    R = exp_so3(np.array([0.05, -0.03, 0.4]))
    p = np.array([0.5, -0.3, 1.2])
    world = room_surfaces(rng, 160)
    world += rng.normal(scale=0.01, size=world.shape)
    world = np.vstack([world, rng.uniform([-5, -3, 0.5], [5, 3, 2.5], size=(60, 3))])  # off-plane clutter
    body = (world - p) @ R  # known pose: the kernel alone is under test
    return tree, body, R, p


def numpy_reference(tree: IkdTree, pts: np.ndarray, R: np.ndarray, p: np.ndarray, k: int = 5,
                    max_sq: float = 5.0, thresh: float = 0.1):
    """Brute force: exhaustive kNN over the map's points, SVD plane, FAST-LIO2's three rules."""
    m = tree.points()
    world = pts @ R.T + p
    valid = np.zeros(len(pts), bool)
    r = np.zeros(len(pts))
    normals = np.zeros((len(pts), 3))
    for i, q in enumerate(world):
        d2 = ((m - q) ** 2).sum(axis=1)
        idx = np.argpartition(d2, k)[:k]
        idx = idx[np.argsort(d2[idx])]
        if d2[idx[-1]] > max_sq:
            continue
        nb = m[idx]
        c = nb.mean(axis=0)
        n = np.linalg.svd(nb - c)[2][-1]
        d = -n @ c
        if np.any(np.abs(nb @ n + d) > thresh):
            continue
        ri = n @ q + d
        if 1 - 0.9 * abs(ri) / np.sqrt(np.linalg.norm(pts[i])) <= 0.9:
            continue
        valid[i], r[i], normals[i] = True, ri, n
    return valid, r, normals


def test_plane_fit_matches_numpy_svd() -> None:
    rng = np.random.default_rng(1)
    for _ in range(200):
        n_true = rng.normal(size=3)
        n_true /= np.linalg.norm(n_true)
        basis = np.linalg.svd(n_true[None, :])[2][1:]
        pts = rng.normal(size=(5, 2)) @ basis + rng.normal(scale=0.01, size=(5, 1)) * n_true + rng.normal(size=3)
        n, d = fit_plane(pts)
        c = pts.mean(axis=0)
        n_ref = np.linalg.svd(pts - c)[2][-1]
        sign = np.sign(n @ n_ref)
        np.testing.assert_allclose(sign * n, n_ref, atol=1e-9)
        np.testing.assert_allclose(sign * d, -n_ref @ c, atol=1e-9)


def test_residuals_and_rejections_match_brute_force(scene) -> None:
    tree, body, R, p = scene
    t = point_to_plane_terms(tree, body, R, p, return_rows=True)
    valid, r, normals = numpy_reference(tree, body, R, p)
    np.testing.assert_array_equal(t.valid, valid)
    assert 0.8 * len(body) < t.n_valid < len(body)  # most on planes, the clutter rejected
    sign = np.sign(np.einsum("ij,ij->i", t.normal_world, normals))[valid]
    np.testing.assert_allclose(sign * t.residual_m[valid], r[valid], atol=1e-9)
    np.testing.assert_allclose(sign[:, None] * t.normal_world[valid], normals[valid], atol=1e-9)
    assert t.sum_sq_residual_m2 == pytest.approx(float(r @ r), rel=1e-9)
    # The sums are the rows' normal equations.
    np.testing.assert_allclose(t.HtRinvH, t.H.T @ t.H / 0.001, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(t.HtRinvz, t.H.T @ t.residual_m / 0.001, rtol=1e-9, atol=1e-9)
    assert np.all(t.H[~t.valid] == 0) and np.all(t.residual_m[~t.valid] == 0)


def test_far_points_and_curved_neighbourhoods_are_rejected() -> None:
    rng = np.random.default_rng(2)
    tree = IkdTree(0.05)
    tree.add_points(np.c_[rng.uniform(-2, 2, size=(4000, 2)), np.zeros(4000)])  # a floor
    # An octahedron's corners around (10, 0, 0): no plane passes within 0.1 m of any five.
    tree.add_points(np.array([10.0, 0, 0]) + 0.5 * np.vstack([np.eye(3), -np.eye(3)]))
    pts = np.array([[0.0, 0.0, 0.01], [0.0, 0.0, 5.0], [10.0, 0.0, 0.0], [1.0, 1.0, 0.3]])
    t = point_to_plane_terms(tree, pts, np.eye(3), np.zeros(3), return_rows=True)
    # on the floor | 5 m above it (5th neighbour 25 m² away) | amid the octahedron | 0.3 m off a floor
    # seen at range 1.45 m: s = 1 - 0.9*0.3/sqrt(1.45) = 0.78
    np.testing.assert_array_equal(t.valid, [True, False, False, False])


def residuals_at(tree, pts, R, p, Rbl=None, pbl=None, ext=False):
    t = point_to_plane_terms(tree, pts, R, p, R_body_lidar=Rbl, p_body_lidar=pbl,
                             estimate_extrinsic=ext, return_rows=True)
    return t


@pytest.mark.parametrize("with_extrinsic", [False, True])
def test_jacobian_matches_finite_differences(scene, with_extrinsic: bool) -> None:
    """Central differences of the kernel's own residuals under the right perturbation; at a step
    of 1e-6 the neighbour sets, hence the planes, do not change."""
    tree, body, R, p = scene
    if with_extrinsic:
        Rbl, pbl = exp_so3(np.array([0.02, 0.1, -0.05])), np.array([0.1, -0.05, 0.2])
        pts = (body - pbl) @ Rbl  # the same world points, now given in the lidar frame
    else:
        Rbl = pbl = None
        pts = body
    base = residuals_at(tree, pts, R, p, Rbl, pbl, with_extrinsic)
    dim = 12 if with_extrinsic else 6
    assert base.H.shape == (len(pts), dim)
    eps = 1e-6
    fd = np.zeros((len(pts), dim))
    both = base.valid.copy()
    for j in range(dim):
        out = []
        for s in (+eps, -eps):
            e = np.zeros(dim)
            e[j] = s
            R_, p_ = R @ exp_so3(e[0:3]), p + e[3:6]
            Rbl_ = pbl_ = None
            if with_extrinsic:
                Rbl_, pbl_ = Rbl @ exp_so3(e[6:9]), pbl + e[9:12]
            t = residuals_at(tree, pts, R_, p_, Rbl_, pbl_, with_extrinsic)
            # Align the normal's sign with the base call's, so r is the same function.
            sign = np.sign(np.einsum("ij,ij->i", t.normal_world, base.normal_world))
            both &= t.valid & (sign != 0)
            out.append(sign * t.residual_m)
        fd[:, j] = (out[0] - out[1]) / (2 * eps)
    assert both.sum() > 0.8 * base.valid.sum()
    np.testing.assert_allclose(base.H[both], fd[both], atol=1e-6)


def test_agrees_with_the_numpy_backend(scene) -> None:
    """The LIO filter may run on either backend; both must give the same normal equations."""
    from msotq.slam.lio_reference import point_to_plane_terms as numpy_terms

    tree, body, R, p = scene
    Rbl, pbl = exp_so3(np.array([0.0, 0.05, 0.02])), np.array([0.05, 0.0, 0.1])
    pts = (body - pbl) @ Rbl
    a = point_to_plane_terms(tree, pts, R, p, R_body_lidar=Rbl, p_body_lidar=pbl, estimate_extrinsic=True)
    b = numpy_terms(tree, pts, R, p, R_body_lidar=Rbl, p_body_lidar=pbl, estimate_extrinsic=True)
    assert a.n_valid == b.n_valid
    np.testing.assert_allclose(a.HtRinvH, b.HtRinvH, rtol=1e-8, atol=1e-6)
    np.testing.assert_allclose(a.HtRinvz, b.HtRinvz, rtol=1e-8, atol=1e-6)


def test_empty_map_gives_no_terms() -> None:
    t = point_to_plane_terms(IkdTree(0.1), np.ones((10, 3)), np.eye(3), np.zeros(3))
    assert t.n_valid == 0 and np.all(t.HtRinvH == 0) and t.HtRinvH.shape == (6, 6)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(points_body=np.array([[np.nan, 0, 0]])),
        dict(points_body=np.zeros((3, 2))),
        dict(R_world_body=2 * np.eye(3)),
        dict(R_world_body=-np.eye(3)),
        dict(R_world_body=np.eye(2)),
        dict(p_world_body=np.array([0, 0, np.inf])),
        dict(n_neighbours=2),
        dict(point_noise_m2=0.0),
        dict(R_body_lidar=np.eye(3)[:2]),
    ],
)
def test_bad_input_raises_value_error(kwargs) -> None:
    tree = IkdTree(0.1)
    tree.add_points(np.random.default_rng(3).uniform(size=(50, 3)))
    args = dict(points_body=np.ones((4, 3)), R_world_body=np.eye(3), p_world_body=np.zeros(3))
    args.update(kwargs)
    pts, R, p = args.pop("points_body"), args.pop("R_world_body"), args.pop("p_world_body")
    with pytest.raises(ValueError):
        point_to_plane_terms(tree, pts, R, p, **args)
