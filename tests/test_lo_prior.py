"""The LO's motion prior on keyframes: steady steps at irregular stamps, seen by a narrow 70 degree field of view."""

from __future__ import annotations

import numpy as np
from tests.lio_synth import narrow_scan, turning_route

from msotq.calibration import Calibration
from msotq.config.lio import LioConfig
from msotq.slam.imu_propagation import log_so3
from msotq.slam.lio import LioOdometry
from msotq.types import ImuBatch


def _step_errors(prior: str) -> np.ndarray:
    """(steps, 2): each keyframe step's translation (m) and rotation (deg) error under the given prior."""
    rng = np.random.default_rng(3)
    truth = turning_route(25)
    stamps = np.cumsum(rng.uniform(0.2, 0.9, len(truth)))
    odo = LioOdometry(LioConfig(lo_motion_prior=prior), Calibration(), mode="lo")
    est = [odo.process(narrow_scan(T, t), ImuBatch.empty()).T_world_base for T, t in zip(truth, stamps)]
    errs = []
    for k in range(1, len(truth)):
        E = np.linalg.inv(np.linalg.inv(truth[k - 1]) @ truth[k]) @ (np.linalg.inv(est[k - 1]) @ est[k])
        errs.append((np.linalg.norm(E[:3, 3]), np.degrees(np.linalg.norm(log_so3(E[:3, :3])))))
    return np.array(errs)


def test_keyframes_at_irregular_stamps_are_tracked() -> None:
    """Keyframes 0.2-0.9 s apart with steady 10 degree steps: the default per-scan prior tracks every step to
    10 cm and 1 degree; the per-second prior, off by up to 35 degrees there, leaves a step over 2 degrees out."""
    per_scan = _step_errors("per_scan")
    assert per_scan[:, 0].max() < 0.10 and per_scan[:, 1].max() < 1.0
    assert _step_errors("per_second")[:, 1].max() > 2.0
