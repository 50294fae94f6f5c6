"""Moving actors in the world (pedestrians, a look-alike robot): ground truth for evaluation only."""

from __future__ import annotations

import numpy as np


class Actors:
    """The actors' PyBullet bodies, their kinds and true positions; empty when none are configured."""

    def __init__(self) -> None:
        self.body_ids: tuple[int, ...] = ()
        self.body_kinds: dict[int, str] = {}  # body id -> "pedestrian" | "distractor"

    def positions_xy(self) -> np.ndarray:
        """Each actor's true position in the plane, (N, 2), in the order of `body_ids`."""
        return np.zeros((0, 2))
