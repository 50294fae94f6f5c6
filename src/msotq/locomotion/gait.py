"""Trot phases (diagonal pairs; stance while a leg's phase < duty factor), Raibert foot placement
and swing trajectories: pure functions on plain floats, run for every leg at every control tick.
"""

from __future__ import annotations

import math

# FR and RL step together, FL and RR half a cycle later.
TROT_PHASE_OFFSETS = (0.0, 0.5, 0.5, 0.0)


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

    def leg_phases(self, gait_time_s: float) -> list[float]:
        """Local phase in [0, 1) of each leg (FR, FL, RR, RL)."""
        base = gait_time_s / self.cycle_s
        return [(base + off) % 1.0 for off in TROT_PHASE_OFFSETS]

    def swing_progress(self, phase: float) -> float:
        """0..1 through the swing (0 in stance)."""
        return min(1.0, max(0.0, (phase - self.duty_factor) / (1.0 - self.duty_factor)))


def fast_blend(v_cmd_mps: float, from_mps: float, blend_mps: float) -> float:
    """0 at |v| ≤ from_mps (the base trot), rising linearly to 1 (the fast trot) at from_mps + blend_mps."""
    return min(1.0, max(0.0, (abs(v_cmd_mps) - from_mps) / blend_mps))


def raibert_foothold(hip_x_m: float, hip_y_m: float, vx_est: float, vy_est: float, w_est: float,
                     vx_cmd: float, vy_cmd: float, w_cmd: float, half_stance_s: float,
                     gain_s: float) -> tuple[float, float]:
    """Landing point (level, heading-aligned body frame): under the hip, ahead by the hip's velocity
    (with ω × r_hip) over half a stance, plus gain × (measured − commanded) hip velocity."""
    vhx_e, vhy_e = vx_est - w_est * hip_y_m, vy_est + w_est * hip_x_m
    vhx_c, vhy_c = vx_cmd - w_cmd * hip_y_m, vy_cmd + w_cmd * hip_x_m
    return (hip_x_m + vhx_e * half_stance_s + gain_s * (vhx_e - vhx_c),
            hip_y_m + vhy_e * half_stance_s + gain_s * (vhy_e - vhy_c))


def swing_fraction(progress: float) -> float:
    """0..1 share of the horizontal motion done; 80 % of it in the first half of swing, so
    that the foot is over its landing point before it comes down."""
    if progress <= 0.5:
        return 0.8 * math.sin(progress * math.pi)
    return 0.8 + (progress - 0.5) * 0.4


def swing_z(progress: float, z_start_m: float, z_end_m: float, clearance_m: float) -> float:
    """Parabola through the lift-off and landing heights, peaking `clearance_m` above the
    higher of the two at mid-swing."""
    z_top = max(z_start_m, z_end_m) + clearance_m
    # Quadratic through (0, z0), (0.5, z_top), (1, z1).
    a = 2.0 * (z_start_m + z_end_m) - 4.0 * z_top
    b = 4.0 * z_top - 3.0 * z_start_m - z_end_m
    return (a * progress + b) * progress + z_start_m
