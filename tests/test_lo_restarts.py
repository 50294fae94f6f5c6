"""The LO's restarts: a robust cost that ranks registrations, a correlative search that finds a start metres
off, and keyframes whose steps jump from 0.5 to 4 m tracked where the motion prior alone loses them."""

from __future__ import annotations

import numpy as np
from tests.lio_synth import ray_cast, sample_box_surfaces, yard_boxes

from msotq.calibration import Calibration
from msotq.config.lio import LioConfig
from msotq.geometry import exp_so3
from msotq.slam.ikdtree import IkdTree
from msotq.slam.imu_propagation import log_so3
from msotq.slam.lio import LioOdometry
from msotq.slam.lo_robust import robust_cost, search_pose
from msotq.types import ImuBatch, LidarScan

_YARD = yard_boxes()


def _round_scan(T_world_sensor: np.ndarray, stamp_s: float) -> LidarScan:
    """A static 360 x 30 degree, 16-ring scan of the yard, in the sensor frame."""
    az, el = np.meshgrid(np.radians(np.arange(0.0, 360.0, 1.5)), np.radians(np.linspace(-15, 15, 16)))
    d = np.c_[(np.cos(el) * np.cos(az)).ravel(), (np.cos(el) * np.sin(az)).ravel(), np.sin(el).ravel()]
    r = ray_cast(np.repeat(T_world_sensor[None, :3, 3], d.shape[0], axis=0), d @ T_world_sensor[:3, :3].T, _YARD)
    pts = d[np.isfinite(r)] * r[np.isfinite(r), None]
    n = pts.shape[0]
    return LidarScan(stamp_s, pts, np.ones(n, np.float32), np.zeros(n), np.zeros(n, np.uint16))


def _pose(x: float, y: float, yaw_deg: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = exp_so3(np.array([0.0, 0.0, np.radians(yaw_deg)]))
    T[:3, 3] = [x, y, 0.8]
    return T


def test_robust_cost_is_zero_on_a_perfect_fit_and_one_with_nothing_matched() -> None:
    r = np.array([0.0, 0.1, 0.5, 2.0])
    assert robust_cost(np.ones(4, bool), np.zeros(4), 0.3) == 0.0
    assert robust_cost(np.zeros(4, bool), r, 0.3) == 1.0
    costs = [robust_cost(np.ones(4, bool), s * r, 0.3) for s in (0.5, 1.0, 2.0)]
    assert costs[0] < costs[1] < costs[2] < 1.0


def test_correlative_search_finds_a_start_metres_off() -> None:
    """A scan 3.5 m and 7.5 degrees from its start is placed within one search voxel (0.5 m) and one yaw step."""
    tree = IkdTree(0.25)
    tree.add_points(sample_box_surfaces(_YARD, 0.25))
    truth = _pose(2.0, -1.0, 20.0)
    scan = _round_scan(truth, 0.0).points_m
    start = _pose(-1.0, 0.8, 12.5)
    R, p = search_pose(tree, np.array([start[:3, 3], truth[:3, 3] + [0.5, 0.5, 0.0]]), start[:3, :3], scan, 0.5,
                       20.0, np.radians(np.arange(-10.0, 10.1, 2.5)))
    assert np.linalg.norm(p[:2] - truth[:2, 3]) <= 0.5
    assert np.degrees(np.linalg.norm(log_so3(R.T @ truth[:3, :3]))) <= 2.5


def _worst_step_error_m(restarts: str, backend: str = "core") -> float:
    """Keyframes on a straight line whose steps jump between 0.5 and 4 m, one a second."""
    steps = [0.5, 0.5, 4.0, 0.5, 0.5, 3.5, 0.5, 4.0, 0.5]
    truth = [_pose(x - 6.0, 0.5, 0.0) for x in np.r_[0.0, np.cumsum(steps)]]
    odo = LioOdometry(LioConfig(lo_restarts=restarts), Calibration(), mode="lo", backend=backend)
    est = [odo.process(_round_scan(T, float(k)), ImuBatch.empty()).T_world_base for k, T in enumerate(truth)]
    return max(np.linalg.norm((np.linalg.inv(np.linalg.inv(truth[k - 1]) @ truth[k])
                               @ (np.linalg.inv(est[k - 1]) @ est[k]))[:3, 3]) for k in range(1, len(truth)))


def test_steps_that_jump_from_half_a_metre_to_four_are_tracked() -> None:
    """The repeated last step is 3.5 m off at each jump: with restarts every step is within 10 cm; without, one
    is off by more than half a metre (the failure the restarts are for)."""
    assert _worst_step_error_m("on") < 0.10
    assert _worst_step_error_m("off") > 0.5


def test_the_numpy_reference_restarts_too() -> None:
    """The same keyframes on the NumPy reference backend (its map has the box search the restarts use)."""
    assert _worst_step_error_m("on", backend="reference") < 0.10
