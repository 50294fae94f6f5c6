"""SO(3)/SE(3) in the notation of the LIO papers: exp/log maps, hat, 4x4 transforms."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def hat(w: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix such that hat(w) @ v == cross(w, v)."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula; exact near zero via the Taylor series."""
    theta = float(np.linalg.norm(w))
    K = hat(w)
    if theta < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + np.sin(theta) / theta * K + (1 - np.cos(theta)) / theta**2 * K @ K


def log_so3(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_rotvec()


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def inv_se3(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return make_T(R.T, -R.T @ t)


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Map N x 3 points from frame b to frame a."""
    return points_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def R_from_quat_xyzw(q: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(q).as_matrix()


def quat_wxyz_from_R(R: np.ndarray) -> np.ndarray:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def R_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    return Rotation.from_euler("xyz", [roll, pitch, yaw]).as_matrix()


def rpy_from_R(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_euler("xyz")


def yaw_from_R(R: np.ndarray) -> float:
    return float(np.arctan2(R[1, 0], R[0, 0]))


def base_covariance(P_pose: np.ndarray, R_world_body: np.ndarray, T_body_base: np.ndarray) -> np.ndarray:
    """Covariance of [dθ_base (right, base frame), dp_base (world)] from the body's, via
    dθ_base = R_body_baseᵀ dθ and dp_base = dp − R hat(t_body_base) dθ."""
    R_bb, t_bb = T_body_base[:3, :3], T_body_base[:3, 3]
    J = np.zeros((6, 6))
    J[:3, :3] = R_bb.T
    J[3:, :3] = -R_world_body @ hat(t_bb)
    J[3:, 3:] = np.eye(3)
    C = J @ P_pose @ J.T
    return 0.5 * (C + C.T)
