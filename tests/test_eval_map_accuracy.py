"""The map-accuracy metric against points placed at known distances from a world's surfaces."""

import numpy as np
import pytest

from msotq.errors import InputError
from msotq.eval.map_accuracy import map_accuracy, surface_distance_m
from msotq.sim.world_spec import Box


def test_distances_to_a_yawed_box_and_the_floor_are_exact() -> None:
    box = Box((2.0, 1.0, 0.5), (0.5, 0.25, 0.5), yaw_rad=np.pi / 2)  # its long side along y
    points = np.array([
        [2.0, 1.0 + 0.5 + 0.07, 0.4],   # 7 cm off the end face (long axis along y after the yaw)
        [2.0 + 0.25 + 0.03, 1.0, 0.6],  # 3 cm off the side face
        [2.0, 1.0, 0.5],                # the centre: 0.25 m inside, to the nearest face
        [2.0, 1.0, 1.2],                # 0.2 m above the top
        [6.0, 6.0, 0.04],               # 4 cm above the floor, far from the box
    ])
    assert surface_distance_m(points, [box]) == pytest.approx([0.07, 0.03, 0.25, 0.2, 0.04], abs=1e-12)
    # A corner: the Euclidean distance to the edge, not the larger of the two face distances.
    corner = np.array([[2.0 + 0.25 + 0.03, 1.0 + 0.5 + 0.04, 0.5]])
    assert surface_distance_m(corner, [box])[0] == pytest.approx(0.05, abs=1e-12)


def test_the_summary_counts_the_points_near_a_surface() -> None:
    box = Box((0.0, 0.0, 0.75), (1.0, 1.0, 0.75))
    rng = np.random.default_rng(0)
    face = np.column_stack([np.full(900, 1.0), rng.uniform(-1, 1, 900), rng.uniform(0.3, 1.4, 900)])
    face[:, 0] += rng.normal(0.0, 0.02, 900)  # 2 cm of noise across the face
    trail = np.column_stack([rng.uniform(3, 4, 100), rng.uniform(3, 4, 100), np.full(100, 0.3)])  # 0.3 m up
    acc = map_accuracy(np.vstack([face, trail]), [box])
    assert acc["n_points"] == 1000 and acc["within_fraction"] == pytest.approx(0.9, abs=0.005)
    # The median of all is the face's 0.5 / 0.9 quantile: |N(0, 2 cm)| at 55.6 %, 0.765 sigma.
    assert acc["median_m"] == pytest.approx(0.02 * 0.765, rel=0.1)
    assert acc["p95_m"] == pytest.approx(0.3, abs=1e-9)  # the trail's tenth
    assert map_accuracy(np.zeros((0, 3)), [box]) == {"n_points": 0}
    with pytest.raises(InputError, match="'points_m'"):
        surface_distance_m(np.zeros((4, 2)), [box])
