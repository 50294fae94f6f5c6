"""Trot phase scheduling, Raibert foot placement and swing trajectories (pure functions).

Diagonal pairs FR+RL and FL+RR alternate. Each leg's local phase runs 0..1 over one cycle;
it is in stance for phase < duty factor and in swing for the rest.
"""

from __future__ import annotations

import math

import numpy as np

# FR and RL step together, FL and RR half a cycle later.
TROT_PHASE_OFFSETS = np.array([0.0, 0.5, 0.5, 0.0])


class TrotScheduler:
    """Phase of each leg from the gait clock."""

    def __init__(self, cycle_s: float, duty_factor: float) -> None:
        self.cycle_s = cycle_s
        self.duty_factor = duty_factor

    @property
    def stance_s(self) -> float:
        return self.cycle_s * self.duty_factor

    @property
    def swing_s(self) -> float:
        return self.cycle_s * (1.0 - self.duty_factor)

    def leg_phases(self, gait_time_s: float) -> np.ndarray:
        """(4,) local phase in [0, 1) of each leg."""
        return (gait_time_s / self.cycle_s + TROT_PHASE_OFFSETS) % 1.0

    def in_stance(self, phases: np.ndarray) -> np.ndarray:
        return phases < self.duty_factor

    def swing_progress(self, phases: np.ndarray) -> np.ndarray:
        """(4,) 0..1 through swing (0 for stance legs)."""
        return np.clip((phases - self.duty_factor) / (1.0 - self.duty_factor), 0.0, 1.0)


def raibert_footholds(
    hip_nominal_h_m: np.ndarray,
    v_est_h_mps: np.ndarray,
    v_cmd_h_mps: np.ndarray,
    omega_est_radps: float,
    omega_cmd_radps: float,
    stance_s: float,
    gain_s: float,
) -> np.ndarray:
    """Landing points (4, 2) in the level, heading-aligned body frame.

    Each foot lands under its hip, ahead by the hip's velocity over half a stance (so that
    the stance is symmetric about the hip), corrected by gain × (measured − commanded)
    velocity. The hip velocity includes the yaw term ω × r_hip.
    """
    hips = hip_nominal_h_m[:, :2]
    twist = np.stack([-hips[:, 1], hips[:, 0]], axis=1)  # z-hat × r, per unit yaw rate
    v_hip_est = v_est_h_mps[None, :2] + omega_est_radps * twist
    v_hip_cmd = v_cmd_h_mps[None, :2] + omega_cmd_radps * twist
    return hips + v_hip_est * (stance_s / 2.0) + gain_s * (v_hip_est - v_hip_cmd)


def swing_horizontal_fraction(progress: np.ndarray) -> np.ndarray:
    """0..1 share of the horizontal motion done; 80 % of it in the first half of swing,
    so that the foot is over its landing point before it comes down."""
    first = 0.8 * np.sin(np.clip(progress, 0.0, 0.5) * np.pi)
    return np.where(progress <= 0.5, first, 0.8 + (progress - 0.5) * 0.4)


def swing_height(progress: np.ndarray, z_start_m: np.ndarray, z_end_m: np.ndarray,
                 clearance_m: float) -> np.ndarray:
    """Parabola through the lift-off and landing heights, peaking `clearance_m` above the
    higher of the two at mid-swing."""
    z_top = np.maximum(z_start_m, z_end_m) + clearance_m
    # Quadratic through (0, z0), (0.5, z_top), (1, z1).
    a = 2.0 * (z_start_m + z_end_m) - 4.0 * z_top
    b = 4.0 * z_top - 3.0 * z_start_m - z_end_m
    return a * progress * progress + b * progress + z_start_m


# -- scalar forms for the controller's per-tick loop (same rules as above) ------------------
def raibert_foothold(hip_x_m: float, hip_y_m: float, vx_est: float, vy_est: float, w_est: float,
                     vx_cmd: float, vy_cmd: float, w_cmd: float, half_stance_s: float,
                     gain_s: float) -> tuple[float, float]:
    vhx_e, vhy_e = vx_est - w_est * hip_y_m, vy_est + w_est * hip_x_m
    vhx_c, vhy_c = vx_cmd - w_cmd * hip_y_m, vy_cmd + w_cmd * hip_x_m
    return (hip_x_m + vhx_e * half_stance_s + gain_s * (vhx_e - vhx_c),
            hip_y_m + vhy_e * half_stance_s + gain_s * (vhy_e - vhy_c))


def swing_fraction(progress: float) -> float:
    if progress <= 0.5:
        return 0.8 * math.sin(progress * math.pi)
    return 0.8 + (progress - 0.5) * 0.4


def swing_z(progress: float, z_start_m: float, z_end_m: float, clearance_m: float) -> float:
    z_top = max(z_start_m, z_end_m) + clearance_m
    a = 2.0 * (z_start_m + z_end_m) - 4.0 * z_top
    b = 4.0 * z_top - 3.0 * z_start_m - z_end_m
    return (a * progress + b) * progress + z_start_m
