"""The C++ ikd-tree against references: scipy's cKDTree for kNN, brute force for radius and
box queries, and the downsampling and balance invariants of the paper."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from msotq.slam.ikdtree import IkdTree


def assert_knn_exact(tree: IkdTree, queries: np.ndarray, k: int) -> None:
    """Same neighbour sets as cKDTree over the tree's valid points, distances to 1e-9."""
    pts = tree.points()
    ref_d, ref_i = cKDTree(pts).query(queries, k)
    ref_d, ref_i = ref_d.reshape(len(queries), k), ref_i.reshape(len(queries), k)
    d, nb = tree.knn(queries, k)
    assert d.shape == (len(queries), k) and nb.shape == (len(queries), k, 3)
    # Exact squared distances of the reference's neighbours (cKDTree returns sqrt'ed ones).
    ref_sq = ((pts[ref_i] - queries[:, None, :]) ** 2).sum(axis=2)
    np.testing.assert_allclose(d, ref_sq, rtol=0, atol=1e-9)
    np.testing.assert_allclose(((nb - queries[:, None, :]) ** 2).sum(axis=2), d, rtol=0, atol=1e-9)
    # Neighbour sets, as coordinates (random continuous data: no ties).
    for i in range(len(queries)):
        got = {tuple(p) for p in nb[i]}
        want = {tuple(p) for p in pts[ref_i[i]]}
        assert got == want, f"query {i}"


@pytest.mark.parametrize("k", [1, 5, 12])
def test_knn_exact_after_random_inserts_and_deletes(k: int) -> None:
    rng = np.random.default_rng(k)
    tree = IkdTree(0.05)
    for step in range(12):
        tree.add_points(rng.uniform(-8, 8, size=(3000, 3)), downsample=bool(step % 2))
        if step % 3 == 2:
            lo = rng.uniform(-8, 4, size=3)
            tree.delete_box(lo, lo + rng.uniform(0.5, 6, size=3))
        if step % 4 == 3:
            tree.crop_outside(rng.uniform(-2, 2, size=3), 6.5)
        assert_knn_exact(tree, rng.uniform(-9, 9, size=(300, 3)), k)


def test_knn_exact_far_from_the_origin() -> None:
    """Subtree boxes are stored in float (rounded outward); 5 km out, a float's step is 0.5 mm,
    coarser than the spacing of these points, and the results must still be exact."""
    rng = np.random.default_rng(11)
    tree = IkdTree(0.0001)
    offset = np.array([5000.0, -3000.0, 20.0])
    tree.add_points(offset + rng.uniform(0, 0.05, size=(4000, 3)), downsample=False)
    tree.delete_box(offset, offset + 0.01)
    assert_knn_exact(tree, offset + rng.uniform(-0.01, 0.06, size=(300, 3)), 5)


def test_delete_box_removes_exactly_the_box() -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-5, 5, size=(20000, 3))
    tree = IkdTree(0.01)
    tree.add_points(pts, downsample=False)
    lo, hi = np.array([-1.0, -2.0, -3.0]), np.array([2.0, 1.0, 0.5])
    inside = np.all((pts >= lo) & (pts <= hi), axis=1)
    assert tree.delete_box(lo, hi) == inside.sum()
    assert len(tree) == (~inside).sum()
    kept = tree.points()
    assert {tuple(p) for p in kept} == {tuple(p) for p in pts[~inside]}
    assert tree.box_search(lo, hi).shape == (0, 3)
    assert tree.delete_box(lo, hi) == 0  # deleting again deletes nothing


def test_crop_outside_keeps_the_cube_and_bounds_memory() -> None:
    """A robot driving 200 m with crop_outside every scan: the tree's node count stays near the
    number of points in the local cube (deleted nodes are freed by rebuilds)."""
    rng = np.random.default_rng(4)
    tree = IkdTree(0.2)
    half = 10.0
    node_counts = []
    for x in np.arange(0.0, 200.0, 4.0):
        centre = np.array([x, 0.0, 0.0])
        tree.add_points(centre + rng.uniform(-12, 12, size=(2000, 3)))
        tree.crop_outside(centre, half)
        pts = tree.points()
        assert np.all(np.abs(pts - centre) <= half)
        node_counts.append(tree.n_nodes)
    # Nodes alive include lazily deleted ones up to alpha_del of each subtree: at most 1/(1-0.5)x.
    assert max(node_counts[5:]) <= 2.2 * np.median([len(tree)] + node_counts[5:])
    # No growth with distance travelled: the second half needs no more nodes than the first.
    assert max(node_counts[25:]) <= 1.3 * max(node_counts[5:25])


def test_radius_search_matches_brute_force() -> None:
    rng = np.random.default_rng(5)
    pts = rng.uniform(-3, 3, size=(5000, 3))
    tree = IkdTree(0.01)
    tree.add_points(pts, downsample=False)
    tree.delete_box([0, 0, 0], [3, 3, 3])
    valid = pts[~np.all(pts >= 0, axis=1)]
    for _ in range(50):
        q, r = rng.uniform(-3, 3, size=3), rng.uniform(0.05, 1.5)
        got = tree.radius_search(q, r)
        d2 = ((valid - q) ** 2).sum(axis=1)
        want = valid[d2 <= r * r]
        assert {tuple(p) for p in got} == {tuple(p) for p in want}
        assert np.all(np.diff(((got - q) ** 2).sum(axis=1)) >= 0)  # nearest first


@pytest.mark.parametrize("res", [0.1, 0.35])
def test_downsampling_keeps_one_point_per_voxel_nearest_centre(res: float) -> None:
    rng = np.random.default_rng(6)
    batches = [rng.normal(scale=2.0, size=(4000, 3)) for _ in range(5)]
    tree = IkdTree(res)
    for b in batches:
        tree.add_points(b)
    kept = tree.points()
    keys = np.floor(kept / res).astype(np.int64)
    assert len(np.unique(keys, axis=0)) == len(kept)  # at most one point per voxel
    # The kept point of each voxel is the one of all inserted points nearest its centre.
    allp = np.vstack(batches)
    akeys = np.floor(allp / res).astype(np.int64)
    d = (((akeys + 0.5) * res - allp) ** 2).sum(axis=1)
    order = np.lexsort((d, akeys[:, 2], akeys[:, 1], akeys[:, 0]))
    first = np.ones(len(order), bool)
    first[1:] = np.any(np.diff(akeys[order], axis=0) != 0, axis=1)
    best = allp[order[first]]
    assert len(best) == len(kept)
    assert {tuple(p) for p in best} == {tuple(p) for p in kept}


def test_add_points_counts_what_entered_the_map() -> None:
    tree = IkdTree(1.0)
    assert tree.add_points(np.array([[0.2, 0.2, 0.2]])) == 1
    assert tree.add_points(np.array([[0.9, 0.9, 0.9]])) == 0  # farther from the centre: refused
    assert tree.add_points(np.array([[0.5, 0.5, 0.45]])) == 1  # nearer: replaces
    np.testing.assert_array_equal(tree.points(), [[0.5, 0.5, 0.45]])
    assert len(tree) == 1


def depth_bound(n: int, alpha: float) -> float:
    """Subtrees above kMinCheckedSize (10) nodes are alpha-balanced, so the depth is at most
    log_{1/alpha}(n / 10) + 1 levels above them, plus at most 10 below."""
    return math.log(max(n, 10) / 10) / math.log(1 / alpha) + 1 + 10


@pytest.mark.parametrize("alpha_bal", [0.6, 0.75])
def test_rebalancing_bounds_depth_on_sorted_inserts(alpha_bal: float) -> None:
    """Sorted input degenerates a plain k-d tree into a list; the scapegoat rebuilds keep it
    logarithmic."""
    tree = IkdTree(0.01, alpha_bal=alpha_bal)
    x = np.arange(20000, dtype=float) * 0.05
    line = np.stack([x, 0.3 * x, np.zeros_like(x)], axis=1)
    for chunk in np.array_split(line, 40):
        tree.add_points(chunk, downsample=False)
    assert len(tree) == 20000
    assert tree.depth() <= depth_bound(tree.n_nodes, alpha_bal)
    assert tree.rebuild_count > 0
    assert_knn_exact(tree, line[::97] + 0.01, 5)


def test_lazy_deletes_are_reclaimed_by_rebuilds() -> None:
    rng = np.random.default_rng(7)
    tree = IkdTree(0.01, alpha_del=0.5)
    tree.add_points(rng.uniform(0, 10, size=(20000, 3)), downsample=False)
    for x0 in np.arange(0, 8, 1.0):
        tree.delete_box([x0, 0, 0], [x0 + 1, 10, 10])
    assert len(tree) < 5000
    # Without rebuilds the tree would still hold all 20000 nodes.
    assert tree.n_nodes <= 2 * len(tree) + 11
    assert tree.depth() <= depth_bound(tree.n_nodes, 0.6)


def test_empty_tree_and_k_above_size() -> None:
    tree = IkdTree(0.1)
    d, nb = tree.knn(np.zeros((2, 3)), 3)
    assert np.all(np.isinf(d)) and np.all(np.isnan(nb))
    tree.add_points(np.array([[1.0, 0, 0], [2.0, 0, 0]]))
    d, nb = tree.knn(np.zeros((1, 3)), 3)
    np.testing.assert_allclose(d[0, :2], [1.0, 4.0])
    assert np.isinf(d[0, 2]) and np.all(np.isnan(nb[0, 2]))
    assert tree.delete_box([-5, -5, -5], [5, 5, 5]) == 2
    assert len(tree) == 0 and tree.n_nodes == 0 and tree.points().shape == (0, 3)


@pytest.mark.parametrize(
    "call",
    [
        lambda t: t.add_points(np.array([[0.0, np.nan, 0.0]])),
        lambda t: t.add_points(np.array([[0.0, np.inf, 0.0]])),
        lambda t: t.add_points(np.zeros((3, 2))),
        lambda t: t.knn(np.zeros((1, 3)), 0),
        lambda t: t.knn(np.array([[np.nan, 0, 0]]), 5),
        lambda t: t.delete_box([1, 0, 0], [0, 1, 1]),
        lambda t: t.delete_box([0, 0, np.nan], [1, 1, 1]),
        lambda t: t.delete_box([0, 0], [1, 1]),
        lambda t: t.crop_outside([0, 0, 0], 0.0),
        lambda t: t.crop_outside([0, 0, np.inf], 1.0),
        lambda t: t.radius_search([0, 0, 0], -1.0),
        lambda t: IkdTree(0.0),
        lambda t: IkdTree(0.1, alpha_bal=0.4),
        lambda t: IkdTree(0.1, alpha_del=1.0),
    ],
)
def test_bad_input_raises_value_error(call) -> None:
    tree = IkdTree(0.1)
    tree.add_points(np.zeros((1, 3)))
    with pytest.raises(ValueError):
        call(tree)
    assert len(tree) == 1  # a refused call leaves the map as it was


def test_failed_batch_inserts_nothing() -> None:
    tree = IkdTree(0.1)
    pts = np.random.default_rng(8).uniform(size=(100, 3))
    pts[57, 0] = np.nan
    with pytest.raises(ValueError, match="row 57"):
        tree.add_points(pts)
    assert len(tree) == 0
