"""Joint PD with feed-forward, clipped to the A1's motor torque limits."""

from __future__ import annotations

import numpy as np


def joint_pd_torques(
    q_des_rad: np.ndarray,
    qd_des_radps: np.ndarray,
    q_rad: np.ndarray,
    qd_radps: np.ndarray,
    kp_nm_per_rad: np.ndarray,
    kd_nms_per_rad: np.ndarray,
    tau_ff_nm: np.ndarray,
    tau_limit_nm: np.ndarray,
) -> np.ndarray:
    """τ = kp (q* − q) + kd (q̇* − q̇) + τ_ff, clipped to ±limit per joint."""
    tau = kp_nm_per_rad * (q_des_rad - q_rad) + kd_nms_per_rad * (qd_des_radps - qd_radps) + tau_ff_nm
    return np.clip(tau, -tau_limit_nm, tau_limit_nm)
