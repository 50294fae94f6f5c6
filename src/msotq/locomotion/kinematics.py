"""Analytic leg kinematics of the Unitree A1 (legs FR, FL, RR, RL; hip about x, thigh and calf
about y), in the URDF `base` frame (x forward, y left, z up), with a1.urdf's geometry.
"""

from __future__ import annotations

import math

import numpy as np

HIP_OFFSET_M = 0.08505
THIGH_LENGTH_M = 0.2
CALF_LENGTH_M = 0.2
# Left legs have their thigh outward along +y, right legs along -y.
LEG_SIDE_SIGN = np.array([-1.0, 1.0, -1.0, 1.0])
HIP_POSITIONS_BASE_M = np.array([
    [0.183, -0.047, 0.0],
    [0.183, 0.047, 0.0],
    [-0.183, -0.047, 0.0],
    [-0.183, 0.047, 0.0],
])


def foot_positions_in_hip(q_rad: np.ndarray) -> np.ndarray:
    """(4, 3) joint angles -> (4, 3) foot positions relative to each hip joint, base axes."""
    q1, q2, q3 = q_rad[:, 0], q_rad[:, 1], q_rad[:, 2]
    y_off = LEG_SIDE_SIGN * HIP_OFFSET_M
    x = -THIGH_LENGTH_M * np.sin(q2) - CALF_LENGTH_M * np.sin(q2 + q3)
    z_leg = -THIGH_LENGTH_M * np.cos(q2) - CALF_LENGTH_M * np.cos(q2 + q3)
    c1, s1 = np.cos(q1), np.sin(q1)
    return np.stack([x, c1 * y_off - s1 * z_leg, s1 * y_off + c1 * z_leg], axis=1)


def foot_positions_in_base(q_rad: np.ndarray) -> np.ndarray:
    return foot_positions_in_hip(q_rad) + HIP_POSITIONS_BASE_M


def leg_jacobians(q_rad: np.ndarray) -> np.ndarray:
    """(4, 3) joint angles -> (4, 3, 3) d foot position / d joint angles, per leg."""
    q1, q2, q3 = q_rad[:, 0], q_rad[:, 1], q_rad[:, 2]
    y_off = LEG_SIDE_SIGN * HIP_OFFSET_M
    s2, c2 = np.sin(q2), np.cos(q2)
    s23, c23 = np.sin(q2 + q3), np.cos(q2 + q3)
    c1, s1 = np.cos(q1), np.sin(q1)
    lt, lc = THIGH_LENGTH_M, CALF_LENGTH_M
    z_leg = -lt * c2 - lc * c23
    dz_dq2 = lt * s2 + lc * s23
    dz_dq3 = lc * s23
    jac = np.empty((q_rad.shape[0], 3, 3))
    jac[:, 0, 0] = 0.0
    jac[:, 0, 1] = -lt * c2 - lc * c23
    jac[:, 0, 2] = -lc * c23
    jac[:, 1, 0] = -s1 * y_off - c1 * z_leg
    jac[:, 1, 1] = -s1 * dz_dq2
    jac[:, 1, 2] = -s1 * dz_dq3
    jac[:, 2, 0] = c1 * y_off - s1 * z_leg
    jac[:, 2, 1] = c1 * dz_dq2
    jac[:, 2, 2] = c1 * dz_dq3
    return jac


def leg_inverse_kinematics(p_foot_base_m: np.ndarray) -> np.ndarray:
    """(4, 3) foot positions in the base frame -> (4, 3) joint angles (knee bent backwards); a
    target outside the workspace is pulled onto its boundary rather than producing NaN."""
    p = p_foot_base_m - HIP_POSITIONS_BASE_M
    px, py, pz = p[:, 0], p[:, 1], p[:, 2]
    y_off = LEG_SIDE_SIGN * HIP_OFFSET_M
    # Hip: in the y-z plane the thigh joint sits y_off sideways; the rest of the leg lies in
    # the plane at that offset, at signed length z_leg (< 0: below the hip).
    r_yz2 = np.maximum(py * py + pz * pz, y_off * y_off + 1e-6)
    z_leg = -np.sqrt(r_yz2 - y_off * y_off)
    q1 = np.arctan2(pz, py) - np.arctan2(z_leg, y_off)
    q1 = (q1 + np.pi) % (2 * np.pi) - np.pi
    # Knee: the thigh-calf triangle; clamp to the reachable range.
    lt, lc = THIGH_LENGTH_M, CALF_LENGTH_M
    r2 = np.clip(px * px + z_leg * z_leg, (lt - lc) ** 2 + 1e-6, (lt + lc) ** 2 * 0.9999)
    cos_q3 = np.clip((r2 - lt * lt - lc * lc) / (2 * lt * lc), -1.0, 1.0)
    q3 = -np.arccos(cos_q3)
    # Thigh: angle of the hip-foot line, corrected for the triangle's inner angle.
    q2 = np.arctan2(-px, -z_leg) - np.arctan2(lc * np.sin(q3), lt + lc * np.cos(q3))
    return np.stack([q1, q2, q3], axis=1)


# One leg at a time on plain floats, for the controller's tick: on (4, 3) arrays NumPy's per-call
# overhead costs more than the arithmetic (tested against the vectorised functions above).
HIP_XYZ_M = tuple(tuple(float(v) for v in row) for row in HIP_POSITIONS_BASE_M)
Y_OFFSET_M = tuple(float(s) * HIP_OFFSET_M for s in LEG_SIDE_SIGN)


def leg_fk_jacobian(leg: int, q1: float, q2: float, q3: float) -> tuple[tuple[float, float, float],
                                                                       tuple[tuple[float, ...], ...]]:
    """Foot position in the base frame and the 3×3 Jacobian (rows x, y, z) of one leg."""
    y_off = Y_OFFSET_M[leg]
    s1, c1 = math.sin(q1), math.cos(q1)
    s2, c2 = math.sin(q2), math.cos(q2)
    s23, c23 = math.sin(q2 + q3), math.cos(q2 + q3)
    lt, lc = THIGH_LENGTH_M, CALF_LENGTH_M
    x = -lt * s2 - lc * s23
    z_leg = -lt * c2 - lc * c23
    dz2 = lt * s2 + lc * s23
    dz3 = lc * s23
    hip = HIP_XYZ_M[leg]
    p = (x + hip[0], c1 * y_off - s1 * z_leg + hip[1], s1 * y_off + c1 * z_leg + hip[2])
    jac = ((0.0, z_leg, -lc * c23),
           (-s1 * y_off - c1 * z_leg, -s1 * dz2, -s1 * dz3),
           (c1 * y_off - s1 * z_leg, c1 * dz2, c1 * dz3))
    return p, jac


def leg_ik(leg: int, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Joint angles for one foot position in the base frame (as `leg_inverse_kinematics`)."""
    hip = HIP_XYZ_M[leg]
    px, py, pz = x - hip[0], y - hip[1], z - hip[2]
    y_off = Y_OFFSET_M[leg]
    r_yz2 = max(py * py + pz * pz, y_off * y_off + 1e-6)
    z_leg = -math.sqrt(r_yz2 - y_off * y_off)
    q1 = math.atan2(pz, py) - math.atan2(z_leg, y_off)
    q1 = (q1 + math.pi) % (2 * math.pi) - math.pi
    lt, lc = THIGH_LENGTH_M, CALF_LENGTH_M
    r2 = min(max(px * px + z_leg * z_leg, (lt - lc) ** 2 + 1e-6), (lt + lc) ** 2 * 0.9999)
    q3 = -math.acos(min(1.0, max(-1.0, (r2 - lt * lt - lc * lc) / (2 * lt * lc))))
    q2 = math.atan2(-px, -z_leg) - math.atan2(lc * math.sin(q3), lt + lc * math.cos(q3))
    return q1, q2, q3
