"""Sensor calibration: every extrinsic (as T_base_<sensor>) and intrinsic, with YAML I/O.

The simulator writes one of these next to each recording; the loaders build one from a
dataset's own calibration files (KITTI calib.txt, EuRoC sensor.yaml).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from msotq.errors import DataError
from msotq.types import CameraInfo

# A forward-looking optical frame (z forward, x right, y down) in a base frame (x forward, y left, z up).
R_BASE_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

_EXTRINSICS = ("T_base_imu", "T_base_lidar", "T_base_cam_left", "T_base_cam_right", "T_base_cam_rgbd")


def T_base_mount(xyz_m: tuple[float, float, float], rpy_deg: tuple[float, float, float],
                 R_base_frame0: np.ndarray = np.eye(3)) -> np.ndarray:
    """T_base_sensor of a mount at `xyz_m`: the frame `R_base_frame0` turned by roll, pitch, yaw about the
    base's fixed x, y, z axes (zero angles leave `R_base_frame0` exactly as it is)."""
    T = np.eye(4)
    T[:3, :3] = (Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix() if any(rpy_deg) else np.eye(3)) @ R_base_frame0
    T[:3, 3] = xyz_m
    return T


@dataclass(frozen=True)
class Calibration:
    T_base_imu: np.ndarray = field(default_factory=lambda: np.eye(4))
    T_base_lidar: np.ndarray = field(default_factory=lambda: np.eye(4))
    T_base_cam_left: np.ndarray = field(default_factory=lambda: np.eye(4))
    T_base_cam_right: np.ndarray = field(default_factory=lambda: np.eye(4))
    T_base_cam_rgbd: np.ndarray = field(default_factory=lambda: np.eye(4))
    cam_left: CameraInfo | None = None  # rectified intrinsics of the stereo pair (left = right)
    cam_rgbd: CameraInfo | None = None
    stereo_baseline_m: float = 0.0
    lidar_sweep_s: float = 0.1

    def __post_init__(self) -> None:
        for name in _EXTRINSICS:
            T = np.array(getattr(self, name), dtype=np.float64)
            if T.shape != (4, 4):
                raise ValueError(f"Calibration.{name}: expected 4x4, got {T.shape}")
            T.setflags(write=False)
            object.__setattr__(self, name, T)

    def T_sensor(self, a: str, b: str) -> np.ndarray:
        """T_a_b between two sensor frames (or 'base'), e.g. T_sensor('imu', 'lidar')."""
        def T_base(x: str) -> np.ndarray:
            return np.eye(4) if x == "base" else getattr(self, f"T_base_{x}")
        return np.linalg.inv(T_base(a)) @ T_base(b)

    def to_dict(self) -> dict:
        out: dict = {name: np.asarray(getattr(self, name)).tolist() for name in _EXTRINSICS}
        for name in ("cam_left", "cam_rgbd"):
            cam: CameraInfo | None = getattr(self, name)
            out[name] = None if cam is None else {
                "width": cam.width, "height": cam.height, "K": cam.K.tolist(),
                "distortion": cam.distortion.tolist(), "frame_id": cam.frame_id,
            }
        out["stereo_baseline_m"] = float(self.stereo_baseline_m)
        out["lidar_sweep_s"] = float(self.lidar_sweep_s)
        return out

    def save_yaml(self, path: str | Path) -> Path:
        p = Path(path)
        p.write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))
        return p

    @staticmethod
    def load_yaml(path: str | Path) -> "Calibration":
        p = Path(path)
        try:
            d = yaml.safe_load(p.read_text())
        except (OSError, yaml.YAMLError) as e:
            raise DataError(f"{p}: cannot read calibration ({e})") from e
        if not isinstance(d, dict):
            raise DataError(f"{p}: expected a mapping of calibration fields")
        kwargs: dict = {}
        for name in _EXTRINSICS:
            if name in d:
                T = np.asarray(d[name], dtype=np.float64)
                if T.shape != (4, 4):
                    raise DataError(f"{p}: field '{name}': expected a 4x4 matrix, got shape {T.shape}")
                kwargs[name] = T
        for name in ("cam_left", "cam_rgbd"):
            c = d.get(name)
            if c is not None:
                try:
                    kwargs[name] = CameraInfo(int(c["width"]), int(c["height"]), np.asarray(c["K"]),
                                              np.asarray(c.get("distortion", [0.0] * 5)),
                                              c.get("frame_id", name))
                except (KeyError, ValueError, TypeError) as e:
                    raise DataError(f"{p}: field '{name}': expected width, height and a 3x3 K ({e})") from e
        for name in ("stereo_baseline_m", "lidar_sweep_s"):
            if name in d:
                kwargs[name] = float(d[name])
        return Calibration(**kwargs)
