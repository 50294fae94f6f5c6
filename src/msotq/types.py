"""Typed messages passed between pipeline stages.

Each message is a frozen dataclass of NumPy arrays with shapes checked on construction.
Frames follow docs/architecture.md: a transform `T_a_b` maps points in frame b to frame a.
Times are seconds on the simulator's (or recording's) one clock, float64.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np


def _as(arr: object, dtype: type, shape: tuple[int | None, ...], name: str) -> np.ndarray:
    """Convert to a read-only array of `dtype` and check its shape (None = any length)."""
    a = np.ascontiguousarray(arr, dtype=dtype)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    a.setflags(write=False)
    return a


def _set(obj: object, name: str, value: object) -> None:
    object.__setattr__(obj, name, value)


@dataclass(frozen=True)
class ImuSample:
    stamp_s: float
    gyro_radps: np.ndarray  # (3,) angular velocity in the imu frame
    accel_mps2: np.ndarray  # (3,) specific force in the imu frame

    def __post_init__(self) -> None:
        _set(self, "gyro_radps", _as(self.gyro_radps, np.float64, (3,), "gyro_radps"))
        _set(self, "accel_mps2", _as(self.accel_mps2, np.float64, (3,), "accel_mps2"))


@dataclass(frozen=True)
class ImuBatch:
    """IMU samples in time order, as arrays: the form the filters consume."""

    stamp_s: np.ndarray  # (N,)
    gyro_radps: np.ndarray  # (N, 3)
    accel_mps2: np.ndarray  # (N, 3)

    def __post_init__(self) -> None:
        t = _as(self.stamp_s, np.float64, (None,), "stamp_s")
        n = t.shape[0]
        _set(self, "stamp_s", t)
        _set(self, "gyro_radps", _as(self.gyro_radps, np.float64, (n, 3), "gyro_radps"))
        _set(self, "accel_mps2", _as(self.accel_mps2, np.float64, (n, 3), "accel_mps2"))
        if n > 1 and np.any(np.diff(t) < 0):
            raise ValueError("ImuBatch: stamps must be non-decreasing")

    def __len__(self) -> int:
        return int(self.stamp_s.shape[0])

    @staticmethod
    def empty() -> "ImuBatch":
        return ImuBatch(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))

    @staticmethod
    def from_samples(samples: list[ImuSample]) -> "ImuBatch":
        if not samples:
            return ImuBatch.empty()
        return ImuBatch(
            np.array([s.stamp_s for s in samples]),
            np.stack([s.gyro_radps for s in samples]),
            np.stack([s.accel_mps2 for s in samples]),
        )

    def between(self, t0_s: float, t1_s: float) -> "ImuBatch":
        """Samples with t0 < stamp <= t1."""
        m = (self.stamp_s > t0_s) & (self.stamp_s <= t1_s)
        return ImuBatch(self.stamp_s[m], self.gyro_radps[m], self.accel_mps2[m])


@dataclass(frozen=True)
class LidarScan:
    """One sweep in the lidar frame. `stamp_s` is the sweep start; point time = stamp + time_offset."""

    stamp_s: float
    points_m: np.ndarray  # (N, 3)
    intensity: np.ndarray  # (N,)
    time_offset_s: np.ndarray  # (N,) seconds since stamp_s, in [0, sweep period)
    ring: np.ndarray  # (N,) beam index, uint16
    frame_id: str = "lidar"

    def __post_init__(self) -> None:
        p = _as(self.points_m, np.float64, (None, 3), "points_m")
        n = p.shape[0]
        _set(self, "points_m", p)
        _set(self, "intensity", _as(self.intensity, np.float32, (n,), "intensity"))
        _set(self, "time_offset_s", _as(self.time_offset_s, np.float64, (n,), "time_offset_s"))
        _set(self, "ring", _as(self.ring, np.uint16, (n,), "ring"))

    def __len__(self) -> int:
        return int(self.points_m.shape[0])

    @property
    def end_stamp_s(self) -> float:
        return float(self.stamp_s + (self.time_offset_s.max() if len(self) else 0.0))


@dataclass(frozen=True)
class CameraInfo:
    """Pinhole intrinsics (rectified, no distortion unless `distortion` is non-zero)."""

    width: int
    height: int
    K: np.ndarray  # (3, 3)
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))  # k1 k2 p1 p2 k3
    frame_id: str = "cam_rgbd"

    def __post_init__(self) -> None:
        _set(self, "K", _as(self.K, np.float64, (3, 3), "K"))
        _set(self, "distortion", _as(self.distortion, np.float64, (None,), "distortion"))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])


@dataclass(frozen=True)
class Image:
    """An 8-bit image: (H, W, 3) RGB or (H, W) grey."""

    stamp_s: float
    pixels: np.ndarray
    frame_id: str = "cam_rgbd"

    def __post_init__(self) -> None:
        a = np.ascontiguousarray(self.pixels)
        if a.dtype != np.uint8 or not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 3)):
            raise ValueError(f"Image: expected uint8 (H,W) or (H,W,3), got {a.dtype} {a.shape}")
        a.setflags(write=False)
        _set(self, "pixels", a)


@dataclass(frozen=True)
class DepthImage:
    """Depth along the optical axis in metres, (H, W) float32; NaN where there is no return."""

    stamp_s: float
    depth_m: np.ndarray
    frame_id: str = "cam_rgbd"

    def __post_init__(self) -> None:
        _set(self, "depth_m", _as(self.depth_m, np.float32, (None, None), "depth_m"))


@dataclass(frozen=True)
class StereoPair:
    """A rectified stereo pair (grey or RGB) taken at one time."""

    stamp_s: float
    left: np.ndarray
    right: np.ndarray

    def __post_init__(self) -> None:
        for name in ("left", "right"):
            a = np.ascontiguousarray(getattr(self, name))
            if a.dtype != np.uint8 or a.ndim not in (2, 3):
                raise ValueError(f"StereoPair.{name}: expected uint8 image, got {a.dtype} {a.shape}")
            a.setflags(write=False)
            _set(self, name, a)
        if self.left.shape != self.right.shape:
            raise ValueError(f"StereoPair: left {self.left.shape} and right {self.right.shape} differ")


@dataclass(frozen=True)
class RgbdFrame:
    """A colour image with its registered depth (same size, same camera) and the intrinsics."""

    image: Image
    depth: DepthImage
    info: CameraInfo

    @property
    def stamp_s(self) -> float:
        return self.image.stamp_s


@dataclass(frozen=True)
class PoseEstimate:
    """An estimate of the base pose in the world frame, with a 6x6 covariance (rot, trans)."""

    stamp_s: float
    T_world_base: np.ndarray  # (4, 4)
    covariance: np.ndarray = field(default_factory=lambda: np.eye(6) * 1e-6)
    velocity_world_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    valid: bool = True

    def __post_init__(self) -> None:
        _set(self, "T_world_base", _as(self.T_world_base, np.float64, (4, 4), "T_world_base"))
        _set(self, "covariance", _as(self.covariance, np.float64, (6, 6), "covariance"))
        _set(self, "velocity_world_mps", _as(self.velocity_world_mps, np.float64, (3,), "velocity_world_mps"))


@dataclass(frozen=True)
class Detection:
    """An axis-aligned box in pixels with a confidence and a class id."""

    box_xyxy: np.ndarray  # (4,) x0 y0 x1 y1
    score: float
    class_id: int = 0

    def __post_init__(self) -> None:
        _set(self, "box_xyxy", _as(self.box_xyxy, np.float64, (4,), "box_xyxy"))


class TrackStatus(str, Enum):
    VISIBLE = "visible"
    PREDICTED = "predicted"
    LOST = "lost"


@dataclass(frozen=True)
class TargetState:
    stamp_s: float
    status: TrackStatus
    position_world_m: np.ndarray  # (3,), NaN when never seen
    velocity_world_mps: np.ndarray  # (3,)
    covariance: np.ndarray  # (6, 6) position + velocity
    last_seen_stamp_s: float
    last_seen_position_world_m: np.ndarray  # (3,)

    def __post_init__(self) -> None:
        _set(self, "position_world_m", _as(self.position_world_m, np.float64, (3,), "position_world_m"))
        _set(self, "velocity_world_mps", _as(self.velocity_world_mps, np.float64, (3,), "velocity_world_mps"))
        _set(self, "covariance", _as(self.covariance, np.float64, (6, 6), "covariance"))
        _set(self, "last_seen_position_world_m",
             _as(self.last_seen_position_world_m, np.float64, (3,), "last_seen_position_world_m"))


@dataclass(frozen=True)
class VelocityCommand:
    """Body-frame command: forward v, lateral s (left positive), yaw rate omega."""

    v_mps: float
    s_mps: float
    omega_radps: float
    stamp_s: float = 0.0
    # False when the MPC could not follow its reference within the bounds; the command is
    # then the best bounded one (control.mpc).
    feasible: bool = True


@dataclass(frozen=True)
class ReferenceTrajectory:
    """Planner output: poses (x, y, yaw) in the world frame at times `stamp_s`."""

    stamp_s: np.ndarray  # (N,)
    poses_xyyaw: np.ndarray  # (N, 3)

    def __post_init__(self) -> None:
        t = _as(self.stamp_s, np.float64, (None,), "stamp_s")
        _set(self, "stamp_s", t)
        _set(self, "poses_xyyaw", _as(self.poses_xyyaw, np.float64, (t.shape[0], 3), "poses_xyyaw"))

@dataclass(frozen=True)
class Trajectory:
    """Poses `T_world_<frame>` (usually `base`) at times `stamps_s` (seconds, float64).
    Arrays are read-only copies; construction checks shapes and finiteness."""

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
        """Poses `T_left @ pose @ T_right`: a new world frame (left) or tracked frame (right).
        E.g. `traj_base.transformed(T_right=T_base_lidar)` gives `T_world_lidar`."""
        P = self.poses
        if T_left is not None:
            P = np.asarray(T_left, dtype=np.float64) @ P
        if T_right is not None:
            P = P @ np.asarray(T_right, dtype=np.float64)
        return Trajectory(self.stamps_s, P)


@dataclass(frozen=True)
class LidarSpec:
    """A spinning LiDAR's ring geometry: `n_beams` rings spread evenly over `vertical_fov_deg`."""

    n_beams: int
    vertical_fov_deg: float

    @property
    def ring_spacing_deg(self) -> float:
        """The elevation between neighbouring rings."""
        return self.vertical_fov_deg / max(self.n_beams - 1, 1)
