"""A timed sequence of poses: what every odometry writes and every metric reads."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Trajectory:
    """Poses `T_world_<frame>` at times `stamps_s` (seconds, float64).

    `poses[i]` maps points in the tracked frame (usually `base`) at `stamps_s[i]` to the world.
    Arrays are read-only copies; construction checks shapes and finiteness.
    """

    stamps_s: np.ndarray  # (N,)
    poses: np.ndarray  # (N, 4, 4)

    def __post_init__(self) -> None:
        t = np.array(self.stamps_s, dtype=np.float64)
        if t.ndim != 1:
            raise ValueError(f"Trajectory.stamps_s: expected shape (N,), got {t.shape}")
        P = np.array(self.poses, dtype=np.float64)
        if P.size == 0 and t.shape[0] == 0:
            P = P.reshape(0, 4, 4)
        if P.ndim != 3 or P.shape[1:] != (4, 4) or P.shape[0] != t.shape[0]:
            raise ValueError(f"Trajectory.poses: expected shape ({t.shape[0]}, 4, 4), got {P.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(P))):
            raise ValueError("Trajectory: stamps and poses must be finite")
        t.setflags(write=False)
        P.setflags(write=False)
        object.__setattr__(self, "stamps_s", t)
        object.__setattr__(self, "poses", P)

    def __len__(self) -> int:
        return int(self.stamps_s.shape[0])

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) translations of the poses, in the world frame."""
        return self.poses[:, :3, 3]

    def path_length_m(self) -> float:
        """Sum of the distances between consecutive positions."""
        if len(self) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())

    @staticmethod
    def empty() -> "Trajectory":
        return Trajectory(np.zeros(0), np.zeros((0, 4, 4)))

    @staticmethod
    def from_poses(stamps_s: "list[float] | np.ndarray", poses: "list[np.ndarray] | np.ndarray") -> "Trajectory":
        """From a list of stamps and a list of 4x4 poses (e.g. collected from PoseEstimates)."""
        if len(poses) == 0:
            return Trajectory.empty()
        return Trajectory(np.asarray(stamps_s, dtype=np.float64), np.stack([np.asarray(T) for T in poses]))

    def transformed(self, T_left: np.ndarray | None = None, T_right: np.ndarray | None = None) -> "Trajectory":
        """Poses `T_left @ pose @ T_right`: a change of world frame (left) or of tracked frame (right).

        E.g. `traj_base.transformed(T_right=T_base_lidar)` gives `T_world_lidar`.
        """
        P = self.poses
        if T_left is not None:
            P = np.asarray(T_left, dtype=np.float64) @ P
        if T_right is not None:
            P = P @ np.asarray(T_right, dtype=np.float64)
        return Trajectory(self.stamps_s, P)
