"""Trot gait, leg PD, state estimator and command limits of the A1's locomotion layer.

Defaults follow motion_imitation's A1 trot (REFERENCES.md): 0.5 s cycle, duty 0.6, Raibert
gain 0.03, joint PD kp 100, and the issue's command limits.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from msotq.config.base import Section


class GaitConfig(Section):
    cycle_s: float = Field(0.5, gt=0.1)
    duty_factor: float = Field(0.6, gt=0.3, lt=0.95)
    swing_height_m: float = Field(0.08, ge=0.04, le=0.12)  # issue: 6-10 cm clearance
    body_height_m: float = Field(0.28, gt=0.15, lt=0.36)
    raibert_gain_s: float = Field(0.03, ge=0)  # m per (m/s) of velocity error
    max_foothold_offset_m: float = Field(0.15, gt=0.02, le=0.25)  # from the nominal foothold, per axis
    # Nominal stance foot offset from the hip, outward (m); widens the support polygon.
    foot_lateral_offset_m: float = Field(0.0, ge=-0.05, le=0.08)
    foot_forward_offset_m: float = Field(0.0, ge=-0.1, le=0.1)


class PdConfig(Section):
    kp_stance_nm_per_rad: float = Field(100.0, gt=0)
    kd_stance_nms_per_rad: float = Field(2.0, ge=0)
    kp_swing_nm_per_rad: float = Field(60.0, gt=0)
    kd_swing_nms_per_rad: float = Field(1.5, ge=0)
    # Stance legs carry the body weight through J^T f (feed-forward), so the PD only corrects.
    body_mass_kg: float = Field(12.5, gt=0)
    height_kp_n_per_m: float = Field(400.0, ge=0)
    height_kd_ns_per_m: float = Field(40.0, ge=0)
    attitude_kp_nm_per_rad: float = Field(60.0, ge=0)
    attitude_kd_nms_per_rad: float = Field(4.0, ge=0)
    velocity_kp_n_per_mps: float = Field(40.0, ge=0)
    # Trim of the stance sweep from the estimated (vx, vy, ω) error, averaged over a cycle.
    tracking_kp: float = Field(0.3, ge=0)
    tracking_ki_per_s: float = Field(1.0, ge=0)


class EstimatorConfig(Section):
    mahony_kp: float = Field(1.0, ge=0)  # accel correction gain of the attitude filter, 1/s
    mahony_ki: float = Field(0.02, ge=0)  # gyro-bias integration gain, 1/s^2
    # Complementary filter: IMU-integrated velocity pulled toward leg odometry with this
    # time constant; short enough to stop drift, long enough to smooth the stance switches.
    velocity_time_constant_s: float = Field(0.05, gt=0)


class CommandLimits(Section):
    v_min_mps: float = -0.5
    v_max_mps: float = 1.0
    s_max_mps: float = Field(0.3, ge=0)
    omega_max_radps: float = Field(1.5, ge=0)
    # |v|·|ω| is the centripetal acceleration of the turn; it is capped by lowering |ω|. This
    # is a limit of THIS trot (Raibert placement + stance PD, no whole-body MPC), not of the
    # A1's physics: friction allows μg ≈ 2.5 m/s² on the arena floor (0.5 × 0.5) and static
    # tipping of the 0.26 m wide stance ≈ 4.5 m/s². `bench.locomotion --only turnlimit` (v = 1,
    # ω = 1.5 on the arena floor): no fall with the cap at 0.5 or 0.75, repeated falls at 1.0
    # and 1.5; 0.5 keeps a 1.5× margin.
    max_turn_accel_mps2: float = Field(0.5, gt=0)
    # On the arena floor (friction 0.5 × 0.5) abrupt reversals at 1 m/s² and 3 rad/s² tipped the
    # trot over (bench.locomotion endurance, a fall after 149 s); at half that they do not.
    accel_v_mps2: float = Field(0.5, gt=0)
    # |v| grows at most this fast (braking keeps accel_v_mps2). Speeding up while stepping
    # sideways is what tipped the trot in `bench.locomotion --only switch`: from a side step
    # (0.5, -0.25, 0.25) to 0.9 m/s ahead, 0.5 m/s² tilted the trunk 0.32-0.60 rad at all 10
    # gait phases, 0.25 at most 0.16. But the 10-seed sweep at 0.25 (583a36e, with the
    # sideways cap below) did not lower the closed loop's roll peaks (0.07-0.38 rad against
    # 0.10-0.31) and seed 9 lagged and tracked 87 % (94 % before): so the default stays 0.5,
    # the same as accel_v_mps2 (docs/benchmarks.md, "Speed up gently").
    accel_v_up_mps2: float = Field(0.5, gt=0)
    # Sideways the trot is weaker still: in the closed loop (seed 6 × 300 s at 51b27ae) the
    # planner's lateral rows made s swing -0.25…+0.11 m/s under 0.9 m/s forward, and at
    # 0.5 m/s² the roll grew every gait cycle until the A1 rolled over. Replaying the logged
    # commands (`bench.locomotion --only replay`): max tilt 0.36-0.38 rad at 0.5, 0.08-0.12 at
    # 0.25; the same seed closed-loop at 0.25 tracked 98 % with roll < 0.11 rad.
    accel_s_mps2: float = Field(0.25, gt=0)
    # Sideways speed at a high forward speed is where this trot is weakest (`bench.locomotion
    # --only envelope`, steady commands from standing: up to v = 0.7 m/s every |s| <= 0.3 m/s
    # tilted at most 0.26 rad; at v = 0.9, s = +0.2 fell once, |s| = 0.3 tilted 0.40-0.46 rad
    # and only |s| = 0.1 stayed under 0.09). Above |v| = lateral_cap_from_v_mps the cap on |s|
    # falls from s_max_mps by lateral_cap_slope (m/s of s per m/s of v), down to
    # lateral_cap_min_mps. At lateral_cap_from_v_mps >= v_max_mps (the default) it is off: in
    # the sweep at 583a36e (0.7, with the gentle speed-up) it never engaged, since the planner
    # asks for side steps at 0.5 m/s only, and it did not help the transitions that tip.
    lateral_cap_from_v_mps: float = Field(1.0, ge=0)
    lateral_cap_slope: float = Field(1.0, ge=0)
    lateral_cap_min_mps: float = Field(0.1, ge=0)
    accel_omega_radps2: float = Field(1.5, gt=0)


class FallConfig(Section):
    max_tilt_rad: float = Field(0.7, gt=0.1)  # roll or pitch beyond this is a fall
    min_height_m: float = Field(0.14, gt=0.0)  # trunk lower than this (leg kinematics) is a fall
    standup_duration_s: float = Field(1.5, gt=0.2)


class LocomotionConfig(Section):
    # "core": the STAND and TROT ticks run in C++ (`CoreLocomotion`), bit for bit as the Python
    # reference "python" (`Locomotion`), for about a sixth of its CPU (`bench.stack_parts`).
    backend: Literal["core", "python"] = "core"
    # The gait, the stance forces and the leg IK run at this rate; the motor drivers close the
    # joint PD on every physics tick in between (`JointCommand.torques_at`), as the A1's do.
    # `bench.locomotion` tracks as well at 250 Hz as at 500 Hz, for half the controller's CPU.
    control_rate_hz: float = Field(250.0, ge=200)
    gait: GaitConfig = GaitConfig()
    pd: PdConfig = PdConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    limits: CommandLimits = CommandLimits()
    fall: FallConfig = FallConfig()
