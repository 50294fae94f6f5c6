"""The C++ voxel downsampler against a NumPy reference."""

import numpy as np
import pytest

from msotq.geometry import voxel_downsample


def numpy_voxel_reference(points: np.ndarray, voxel_m: float) -> np.ndarray:
    keys = np.floor(points / voxel_m).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    sums = np.zeros((first.size, 3))
    np.add.at(sums, inverse, points)
    counts = np.bincount(inverse, minlength=first.size)[:, None]
    centroids = sums / counts
    return centroids[np.argsort(first)]  # first-occurrence order, as the core returns


@pytest.mark.parametrize("voxel_m", [0.05, 0.2, 1.0])
def test_matches_numpy_reference(voxel_m: float) -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(-5, 5, size=(20000, 3))
    out = voxel_downsample(pts, voxel_m)
    ref = numpy_voxel_reference(pts, voxel_m)
    assert out.shape == ref.shape
    np.testing.assert_allclose(out, ref, atol=1e-12)


def test_one_point_per_voxel_and_inside_it() -> None:
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(5000, 3)) * 3
    out = voxel_downsample(pts, 0.5)
    keys = np.floor(out / 0.5)
    assert len(np.unique(keys, axis=0)) == len(out)  # a centroid stays in its voxel


def test_empty_input() -> None:
    assert voxel_downsample(np.zeros((0, 3)), 0.1).shape == (0, 3)


@pytest.mark.parametrize("voxel_m", [0.0, -1.0, float("nan")])
def test_bad_voxel_size_raises(voxel_m: float) -> None:
    with pytest.raises(ValueError, match="voxel_m"):
        voxel_downsample(np.zeros((3, 3)), voxel_m)


def test_non_finite_point_raises() -> None:
    pts = np.zeros((4, 3))
    pts[2, 1] = np.inf
    with pytest.raises(ValueError, match="row 2"):
        voxel_downsample(pts, 0.1)


def test_bad_shape_raises() -> None:
    with pytest.raises(ValueError, match="N x 3"):
        voxel_downsample(np.zeros((4, 2)), 0.1)
