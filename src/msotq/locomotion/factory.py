"""Chooses the trot controller's backend: the C++ core's ticks or the Python reference."""

from __future__ import annotations

from msotq.config.locomotion import LocomotionConfig
from msotq.locomotion.constants import SETTLE_S
from msotq.locomotion.controller import Locomotion
from msotq.locomotion.core_controller import CoreLocomotion


def make_locomotion(cfg: LocomotionConfig, startup_settle_s: float = SETTLE_S) -> Locomotion:
    """The controller `cfg.backend` names: `CoreLocomotion` for "core", else `Locomotion`."""
    if cfg.backend == "core":
        return CoreLocomotion(cfg, startup_settle_s)
    return Locomotion(cfg, startup_settle_s)
