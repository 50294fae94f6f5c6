"""Safety from ground truth, tick by tick: contact episodes per category, falls of the trunk,
and the least clearance to static obstacles and to people. Evaluation only."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# What the A1 can touch, as the report counts it: walls and blocks are one category.
OBSTACLE, PEDESTRIAN, DISTRACTOR, TARGET = "obstacle", "pedestrian", "distractor", "target"
CONTACT_CATEGORIES = (OBSTACLE, PEDESTRIAN, DISTRACTOR, TARGET)


class EpisodeCounter:
    """Episodes of a per-tick flag: each rise from False to True starts one, unless the flag was off for
    fewer than `min_off_ticks` since the last true tick (the same episode); true ticks are counted too."""

    def __init__(self, min_off_ticks: int = 1) -> None:
        self.episodes = 0
        self.ticks = 0
        self.min_off_ticks = max(1, int(min_off_ticks))
        self._off_ticks = self.min_off_ticks  # ticks off since the last true one

    def update(self, on: bool) -> bool:
        """Feed one tick; True when an episode starts at it."""
        onset = on and self._off_ticks >= self.min_off_ticks
        self.episodes += int(onset)
        self.ticks += int(on)
        self._off_ticks = 0 if on else self._off_ticks + 1
        return onset


def roll_pitch_rad(R_world_base: np.ndarray) -> tuple[float, float]:
    """Roll and pitch of a rotation (Z-Y-X Euler angles); scalar math, as it runs every tick."""
    r20, r21, r22 = (float(x) for x in np.asarray(R_world_base)[2, :3])
    return math.atan2(r21, r22), -math.asin(min(1.0, max(-1.0, r20)))


def fallen(T_world_base: np.ndarray, max_tilt_rad: float, min_trunk_height_m: float) -> bool:
    """The trunk has fallen: rolled or pitched past `max_tilt_rad`, or its origin below `min_trunk_height_m`."""
    roll, pitch = roll_pitch_rad(T_world_base[:3, :3])
    return max(abs(roll), abs(pitch)) > max_tilt_rad or float(T_world_base[2, 3]) < min_trunk_height_m


@dataclass
class SafetyTally:
    """What the per-tick checks found over a run."""

    dt_s: float
    clearance_rate_hz: float
    clearance_range_m: float
    has_people: bool
    contacts: dict[str, EpisodeCounter] = field(default_factory=lambda: {k: EpisodeCounter() for k in CONTACT_CATEGORIES})
    fall_recovery_s: float = 1.0  # a fall ends once the trunk has been upright this long
    falls: EpisodeCounter = field(init=False)
    min_clearance_static_m: float = float("inf")
    min_clearance_people_m: float = float("inf")
    cpu_s: float = 0.0  # CPU time of the checks themselves (their thread's)

    def __post_init__(self) -> None:
        self.falls = EpisodeCounter(int(round(self.fall_recovery_s / self.dt_s)))

    @property
    def collisions(self) -> int:
        """Collision episodes with static obstacles (walls and blocks); actors and the target apart."""
        return self.contacts[OBSTACLE].episodes

    def report(self, controller_falls: int, duration_s: float) -> dict:
        """The report's "safety" entries."""
        c = self.contacts
        people = min(self.min_clearance_people_m, self.clearance_range_m) if self.has_people else None
        return {
            "collisions": self.collisions,
            "people_collisions": c[PEDESTRIAN].episodes,
            "actor_collisions": {PEDESTRIAN: c[PEDESTRIAN].episodes, DISTRACTOR: c[DISTRACTOR].episodes},
            "target_contacts": c[TARGET].episodes,
            "time_in_collision_s": c[OBSTACLE].ticks * self.dt_s,
            "falls": self.falls.episodes,
            "controller_falls": controller_falls,
            "min_clearance_static_m": min(self.min_clearance_static_m, self.clearance_range_m),
            "min_clearance_people_m": people,
            "clearance_range_m": self.clearance_range_m,
            "clearance_rate_hz": self.clearance_rate_hz,
            "monitor_cpu_s_per_sim_s": self.cpu_s / max(duration_s, 1e-9),
        }
