"""The simulated RGB-D camera's pinhole model and pybullet's matrices for it.

Shared by the dataset renderer and by the evaluations that render depth: one place that
says how pybullet's OpenGL matrices relate to the intrinsics `K` the perception uses.
"""

from __future__ import annotations

import math

import numpy as np

from msotq.types import CameraInfo

# Optical frame (x right, y down, z forward) from the camera body frame (x forward, y left, z up).
R_body_optical = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def camera_info(width: int, height: int, hfov_deg: float, frame_id: str = "cam_rgbd") -> CameraInfo:
    """Square-pixel intrinsics for a horizontal field of view; pixel (u, v) centre at (u, v)."""
    fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    K = np.array([[fx, 0.0, width / 2.0 - 0.5], [0.0, fx, height / 2.0 - 0.5], [0.0, 0.0, 1.0]])
    return CameraInfo(width, height, K, frame_id=frame_id)


def vertical_fov_deg(width: int, height: int, hfov_deg: float) -> float:
    return math.degrees(2.0 * math.atan(math.tan(math.radians(hfov_deg) / 2.0) * height / width))


def view_matrix(T_world_optical: np.ndarray) -> list[float]:
    """pybullet's column-major view matrix (OpenGL camera: x right, y up, looking along -z)."""
    R_optical_gl = np.diag([1.0, -1.0, -1.0])
    T_world_gl = np.eye(4)
    T_world_gl[:3, :3] = T_world_optical[:3, :3] @ R_optical_gl
    T_world_gl[:3, 3] = T_world_optical[:3, 3]
    return np.linalg.inv(T_world_gl).T.reshape(-1).tolist()


def projection_matrix(width: int, height: int, hfov_deg: float, near_m: float, far_m: float) -> list[float]:
    f = 1.0 / math.tan(math.radians(vertical_fov_deg(width, height, hfov_deg)) / 2.0)
    a = width / height
    P = np.array([[f / a, 0, 0, 0], [0, f, 0, 0],
                  [0, 0, (far_m + near_m) / (near_m - far_m), 2 * far_m * near_m / (near_m - far_m)],
                  [0, 0, -1, 0]])
    return P.T.reshape(-1).tolist()


def depth_from_buffer(buffer: np.ndarray, near_m: float, far_m: float) -> np.ndarray:
    """Metric depth along the optical axis from pybullet's [0, 1] depth buffer; NaN at the far plane."""
    d = np.asarray(buffer, dtype=np.float64)
    z = far_m * near_m / (far_m - (far_m - near_m) * d)
    z[d >= 1.0 - 1e-7] = np.nan
    return z.astype(np.float32)
