"""STOP: hold the current pose (target within the following distance, no valid pose, or a
search that ended without the target under `recovery.after_search: stop`)."""

from __future__ import annotations

import numpy as np

from msotq.planning.modes.base import PlanResult, PlannerMode
from msotq.types import ReferenceTrajectory


def stop(t: float, x: np.ndarray, why: str) -> PlanResult:
    """Eleven copies of the pose, 0.1 s apart (NaN read as 0: an invalid pose stops too)."""
    n = 11
    poses = np.repeat(np.nan_to_num(x)[None], n, axis=0)
    return PlanResult(PlannerMode.STOP, ReferenceTrajectory(t + 0.1 * np.arange(n), poses), why)
