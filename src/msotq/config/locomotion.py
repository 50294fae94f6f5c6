"""Trot gait, leg PD, state estimator and command limits of the A1's locomotion layer.

Defaults follow motion_imitation's A1 trot (REFERENCES.md) and the required command limits.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from msotq.config.base import Section


class GaitConfig(Section):
    """The trot's timing, swing and Raibert foot placement (motion_imitation's A1 trot)."""

    cycle_s: float = Field(0.5, gt=0.1, description="Length of one gait cycle, s.")
    duty_factor: float = Field(0.6, gt=0.3, lt=0.95, description="Fraction of the cycle a foot is in stance.")
    swing_height_m: float = Field(
        0.08, ge=0.04, le=0.12, description="Swing foot clearance, m (the required 6-10 cm).")
    body_height_m: float = Field(0.28, gt=0.15, lt=0.36, description="Nominal trunk height above the feet, m.")
    raibert_gain_s: float = Field(
        0.03, ge=0, description="Raibert foothold gain, s: m of foothold shift per m/s of velocity error.")
    max_foothold_offset_m: float = Field(
        0.15, gt=0.02, le=0.25, description="Largest foothold shift from the nominal foothold, per axis, m.")
    fast_from_mps: float = Field(
        1.0, ge=0, description="Commanded |v| above which the fast trot blends in, m/s; at or below it the "
                               "trot is the base gait (docs/decisions/locomotion-fast-trot.md).")
    fast_blend_mps: float = Field(
        0.2, gt=0, description="Speed range over which the fast trot blends in fully, above fast_from_mps, m/s.")
    fast_cycle_s: float = Field(0.42, gt=0.1, description="Gait cycle of the fully blended fast trot, s.")
    fast_reach_growth_s: float = Field(
        0.1, ge=0, le=0.3, description="Growth of the forward foothold reach per m/s of commanded |v| above "
                                       "fast_from_mps, s.")
    fast_odometry_skip: float = Field(
        0.3, ge=0.05, lt=0.9, description="Share of each stance after touch-down that the fast trot leaves out "
                                          "of leg odometry (the base trot: 0.05), dimensionless.")
    foot_lateral_offset_m: float = Field(
        0.0, ge=-0.05, le=0.08,
        description="Nominal stance foot offset outward from the hip, m; widens the support polygon.")
    foot_forward_offset_m: float = Field(
        0.0, ge=-0.1, le=0.1, description="Nominal stance foot offset forward from the hip, m.")


class PdConfig(Section):
    """Joint PD gains and the stance legs' feed-forward body control (weight through J^T f)."""

    kp_stance_nm_per_rad: float = Field(100.0, gt=0, description="Stance joint stiffness, N·m/rad.")
    kd_stance_nms_per_rad: float = Field(2.0, ge=0, description="Stance joint damping, N·m·s/rad.")
    kp_swing_nm_per_rad: float = Field(60.0, gt=0, description="Swing joint stiffness, N·m/rad.")
    kd_swing_nms_per_rad: float = Field(1.5, ge=0, description="Swing joint damping, N·m·s/rad.")
    body_mass_kg: float = Field(
        12.5, gt=0, description="Body mass the stance legs carry feed-forward, kg; the PD only corrects.")
    height_kp_n_per_m: float = Field(400.0, ge=0, description="Trunk height stiffness of the stance force, N/m.")
    height_kd_ns_per_m: float = Field(40.0, ge=0, description="Trunk height damping of the stance force, N·s/m.")
    attitude_kp_nm_per_rad: float = Field(60.0, ge=0, description="Roll/pitch stiffness of the stance force, N·m/rad.")
    attitude_kd_nms_per_rad: float = Field(4.0, ge=0, description="Roll/pitch damping of the stance force, N·m·s/rad.")
    velocity_kp_n_per_mps: float = Field(40.0, ge=0, description="Horizontal velocity gain of the stance force, N/(m/s).")
    tracking_kp: float = Field(
        0.3, ge=0, description="Proportional trim of the stance sweep from the cycle-averaged (vx, vy, ω) "
                               "error, dimensionless.")
    tracking_ki_per_s: float = Field(1.0, ge=0, description="Integral trim of the stance sweep, 1/s.")


class EstimatorConfig(Section):
    """The controller's own state estimate: Mahony attitude and a complementary velocity filter."""

    mahony_kp: float = Field(1.0, ge=0, description="Accelerometer correction gain of the attitude filter, 1/s.")
    mahony_ki: float = Field(0.02, ge=0, description="Gyro-bias integration gain of the attitude filter, 1/s^2.")
    velocity_time_constant_s: float = Field(
        0.05, gt=0, description="Time constant pulling IMU-integrated velocity toward leg odometry, s: short "
                                "enough to stop drift, long enough to smooth the stance switches.")


class CommandLimits(Section):
    """Limits on the velocity command (v forward, s sideways, ω yaw) and how fast it may change."""

    v_min_mps: float = Field(-0.5, description="Lowest forward speed (backwards), m/s.")
    v_max_mps: float = Field(1.5, description="Highest forward speed, m/s (the fast trot above 1 m/s).")
    s_max_mps: float = Field(0.3, ge=0, description="Largest sideways speed, m/s.")
    omega_max_radps: float = Field(1.5, ge=0, description="Largest yaw rate, rad/s.")
    max_turn_accel_mps2: float = Field(
        0.5, gt=0, description="Cap on |v|·|ω| (the turn's centripetal acceleration), m/s^2, kept by lowering "
                               "|ω|; a limit of this trot (docs/decisions/locomotion-turn-accel-cap.md).")
    turn_cap_from_v_mps: float = Field(
        1.0, ge=0, description="Forward speed |v| above which the |v|·|ω| cap falls linearly to "
                               "turn_accel_at_v_max_mps2 at v_max_mps, m/s (docs/decisions/locomotion-fast-trot.md).")
    turn_accel_at_v_max_mps2: float = Field(
        0.35, gt=0, description="Cap on |v|·|ω| at v_max_mps, m/s^2.")
    accel_v_mps2: float = Field(
        0.5, gt=0, description="Forward speed ramp, m/s^2; faster reversals tip the trot on the arena floor "
                               "(docs/decisions/locomotion-speed-ramps.md).")
    accel_v_up_mps2: float = Field(
        0.5, gt=0, description="Ramp of a growing |v|, m/s^2 (braking keeps accel_v_mps2); the same as "
                               "accel_v_mps2 (docs/decisions/locomotion-speed-ramps.md).")
    accel_s_mps2: float = Field(
        0.25, gt=0, description="Sideways speed ramp, m/s^2; sideways the trot is weakest "
                                "(docs/decisions/locomotion-sideways-limits.md).")
    lateral_cap_from_v_mps: float = Field(
        0.7, ge=0, description="|v| above which the cap on |s| falls from s_max_mps, m/s; a growing |v| also "
                               "waits while |s| is above the cap at that |v|: side step and speed together rock "
                               "the trot in roll (docs/decisions/locomotion-side-step-before-speed.md).")
    lateral_cap_slope: float = Field(
        1.5, ge=0, description="Fall of the |s| cap per unit of |v| above lateral_cap_from_v_mps, (m/s)/(m/s): "
                               "no side step from 0.9 m/s.")
    lateral_cap_min_mps: float = Field(0.0, ge=0, description="Floor of the |s| cap, m/s.")
    accel_omega_radps2: float = Field(1.5, gt=0, description="Yaw rate ramp, rad/s^2.")


class FallConfig(Section):
    """When the trunk counts as fallen, and how long standing up takes."""

    max_tilt_rad: float = Field(0.7, gt=0.1, description="Roll or pitch beyond this is a fall, rad.")
    min_height_m: float = Field(
        0.14, gt=0.0, description="Trunk height (from leg kinematics) below this is a fall, m.")
    standup_duration_s: float = Field(1.5, gt=0.2, description="Time to stand up after a fall, s.")


class LocomotionConfig(Section):
    """The locomotion layer: backend, controller rate and its sub-sections."""

    backend: Literal["core", "python"] = Field(
        "core", description="Controller ticks in C++ ('core', bit for bit as the Python reference, for about "
                            "a sixth of its CPU) or in Python ('python').")
    control_rate_hz: float = Field(
        250.0, ge=200, description="Rate of the gait, stance forces and leg IK, Hz; the motor drivers close "
                                   "the joint PD on every physics tick in between.")
    gait: GaitConfig = Field(GaitConfig(), description="Gait timing and foot placement.")
    pd: PdConfig = Field(PdConfig(), description="Joint PD and stance body control.")
    estimator: EstimatorConfig = Field(EstimatorConfig(), description="Attitude and velocity estimator.")
    limits: CommandLimits = Field(CommandLimits(), description="Velocity command limits and ramps.")
    fall: FallConfig = Field(FallConfig(), description="Fall detection and stand-up.")
