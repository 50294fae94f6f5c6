"""What the modes share: the mode enum, the plan result, one cycle's inputs and the hand-offs."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from msotq.planning.scoring import Scores
from msotq.types import ReferenceTrajectory


class PlannerMode(str, Enum):
    TRACK = "track"
    RECOVER = "recover"
    SEARCH = "search"
    STOP = "stop"
    ESCAPE = "escape"  # tracking with no valid peacock trajectory
    GIVE_WAY = "give_way"  # the target came too close: step out of its way


@dataclass(frozen=True)
class PlanResult:
    mode: PlannerMode
    reference: ReferenceTrajectory  # world-frame poses for the MPC
    reason: str  # why this mode, in words (logged and shown)
    scores: Scores | None = None  # TRACK: M, D, S and the selection
    path_xy: np.ndarray | None = None  # RECOVER: the A* path


@dataclass(frozen=True)
class Cycle:
    """One planning cycle's inputs: time (s), pose (x, y, yaw), elapsed time (s), command
    (v, s, ω) and the mode the previous cycle ended in."""

    t: float
    x: np.ndarray
    dt: float
    u_now: np.ndarray
    prev: PlannerMode


@dataclass(frozen=True)
class ToGiveWay:
    """TRACK hands the cycle to GIVE_WAY: the target is too close."""

    target_xy: np.ndarray
    target_velocity_xy: np.ndarray | None


@dataclass(frozen=True)
class ToEscape:
    """TRACK hands the cycle to ESCAPE: no peacock trajectory is valid."""

    target_xy: np.ndarray
    scores: Scores


@dataclass(frozen=True)
class ToSearch:
    """Hand the cycle to SEARCH: scan in place for the lost target (goal: where it may be)."""

    goal_xy: np.ndarray | None
    why: str


@dataclass(frozen=True)
class ToRecover:
    """Hand the cycle to RECOVER: walk the A* path toward goal_xy."""

    goal_xy: np.ndarray


Handoff = ToGiveWay | ToEscape | ToSearch | ToRecover
Step = PlanResult | Handoff
