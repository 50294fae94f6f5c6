"""The A1's locomotion layer: velocity commands in, joint torques out, every control tick.

`Locomotion.set_command` takes (v, s, ω) from the MPC at 10-50 Hz; `Locomotion.step` runs at
the control rate (≥ 200 Hz; every physics tick at 500 Hz) on encoder and IMU readings only.
It trots (diagonal pairs), places feet by Raibert's rule, holds body height and attitude
through the stance legs (level-frame foot targets plus a weight-carrying feed-forward
J^T f), and detects falls, after which it runs a stand-up and resumes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from msotq.config.locomotion import LocomotionConfig
from msotq.locomotion.estimator import BodyState, LegImuEstimator
from msotq.locomotion.gait import (
    TrotScheduler,
    raibert_footholds,
    swing_height,
    swing_horizontal_fraction,
)
from msotq.locomotion.kinematics import (
    HIP_POSITIONS_BASE_M,
    LEG_SIDE_SIGN,
    HIP_OFFSET_M,
    foot_positions_in_base,
    leg_inverse_kinematics,
    leg_jacobians,
)
from msotq.locomotion.pd import joint_pd_torques
from msotq.types import ImuSample, VelocityCommand

STAND_POSE_RAD = np.tile([0.0, 0.8, -1.6], 4)
CROUCH_POSE_RAD = np.tile([0.0, 1.2, -2.5], 4)
TORQUE_LIMIT_NM = np.tile([20.0, 55.0, 55.0], 4)
JOINT_LOWER_RAD = np.tile([-0.802851455917, -1.0471975512, -2.69653369433], 4)
JOINT_UPPER_RAD = np.tile([0.802851455917, 4.18879020479, -0.916297857297], 4)
SETTLE_S = 0.5  # stand still this long after start-up or recovery before the gait starts


class Mode(str, Enum):
    STAND = "stand"
    TROT = "trot"
    RECOVER = "recover"


@dataclass(frozen=True)
class JointCommand:
    """What goes to the 12 motors (order FR, FL, RR, RL × hip, thigh, calf)."""

    stamp_s: float
    torque_nm: np.ndarray  # (12,) within the motor limits
    q_des_rad: np.ndarray  # (12,) the PD's position targets (for logging)
    mode: Mode


@dataclass(frozen=True)
class LocomotionEvent:
    stamp_s: float
    kind: str  # "fall" or "recovered"
    detail: str = ""


@dataclass
class CommandStats:
    received: int = 0
    clipped: int = 0  # any component beyond the limits
    non_finite: int = 0  # NaN or inf in any component: replaced by 0 (stop)


@dataclass
class _LegTargets:
    """Foot targets in the level, heading-aligned base frame, (4, 3)."""

    p_level_m: np.ndarray
    liftoff_level_m: np.ndarray = field(default_factory=lambda: np.zeros((4, 3)))


def clip_command(cmd: VelocityCommand, cfg: LocomotionConfig, stats: CommandStats) -> np.ndarray:
    """(v, s, ω) as an array within limits; NaN/inf become 0 and are counted."""
    raw = np.array([cmd.v_mps, cmd.s_mps, cmd.omega_radps], dtype=float)
    lim = cfg.limits
    lo = np.array([lim.v_min_mps, -lim.s_max_mps, -lim.omega_max_radps])
    hi = np.array([lim.v_max_mps, lim.s_max_mps, lim.omega_max_radps])
    stats.received += 1
    finite = np.isfinite(raw)
    if not finite.all():
        stats.non_finite += 1
        raw = np.where(finite, raw, 0.0)
    out = np.clip(raw, lo, hi)
    if np.any(out != raw):
        stats.clipped += 1
    return out


class Locomotion:
    """Trot controller for the A1. One instance per robot; not thread-safe."""

    def __init__(self, cfg: LocomotionConfig | None = None) -> None:
        self.cfg = cfg or LocomotionConfig()
        g = self.cfg.gait
        self.scheduler = TrotScheduler(g.cycle_s, g.duty_factor)
        e = self.cfg.estimator
        self.estimator = LegImuEstimator(e.mahony_kp, e.mahony_ki, e.velocity_time_constant_s,
                                         g.body_height_m)
        self.stats = CommandStats()
        self.events: list[LocomotionEvent] = []
        self.mode = Mode.STAND
        self.state: BodyState | None = None
        self._cmd_target = np.zeros(3)
        self._cmd = np.zeros(3)  # acceleration-limited command actually followed
        self._t_last: float | None = None
        self._mode_start_s = 0.0
        self._gait_time_s = 0.0
        self._prev_stance = np.ones(4, dtype=bool)
        self._recover_from_q = STAND_POSE_RAD.copy()
        self._height_integral_m = 0.0
        # Gait-cycle averages of the estimated (vx, vy, ω) and the integral of their error,
        # which trims the stance sweep so that slip and asymmetry do not bias tracking.
        self._twist_avg = np.zeros(3)
        self._twist_cmd_avg = np.zeros(3)
        self._twist_integral = np.zeros(3)
        nominal = HIP_POSITIONS_BASE_M.copy()
        nominal[:, 1] += LEG_SIDE_SIGN * (HIP_OFFSET_M + g.foot_lateral_offset_m)
        nominal[:, 0] += g.foot_forward_offset_m
        nominal[:, 2] = -g.body_height_m
        self._nominal_feet_level = nominal
        self._legs = _LegTargets(nominal.copy())
        pd = self.cfg.pd
        self._kp_stance = np.full(12, pd.kp_stance_nm_per_rad)
        self._kd_stance = np.full(12, pd.kd_stance_nms_per_rad)
        self._kp_swing = np.full(12, pd.kp_swing_nm_per_rad)
        self._kd_swing = np.full(12, pd.kd_swing_nms_per_rad)

    @classmethod
    def from_config(cls, cfg: LocomotionConfig) -> "Locomotion":
        return cls(cfg)

    # -- interface --------------------------------------------------------------------------
    def set_command(self, cmd: VelocityCommand) -> None:
        """Take a new (v, s, ω) target; clipped to the limits, NaN counted and replaced by 0."""
        self._cmd_target = clip_command(cmd, self.cfg, self.stats)

    @property
    def command(self) -> np.ndarray:
        """The acceleration-limited (v, s, ω) the gait follows now."""
        return self._cmd.copy()

    def step(self, t_s: float, joint_pos_rad: np.ndarray, joint_vel_radps: np.ndarray,
             imu: ImuSample | None) -> JointCommand:
        """One control tick: encoders (12,) and the newest IMU sample (None: none new)."""
        q = np.asarray(joint_pos_rad, dtype=float)
        qd = np.asarray(joint_vel_radps, dtype=float)
        if self._t_last is None:
            self._t_last = t_s
            self._mode_start_s = t_s
        dt = min(max(t_s - self._t_last, 0.0), 0.05)
        self._t_last = t_s
        if imu is not None:
            self.estimator.update_imu(imu.stamp_s, imu.gyro_radps, imu.accel_mps2)
        self._ramp_command(dt)

        if self.mode == Mode.TROT:
            phases = self.scheduler.leg_phases(self._gait_time_s)
            stance = self.scheduler.in_stance(phases)
        else:
            phases = np.zeros(4)
            stance = np.ones(4, dtype=bool)
        # Leg odometry only from legs well inside their stance: touch-down and lift-off
        # moments are when a foot is most likely to slip or not yet be loaded.
        stance_w = (stance & (phases > 0.05 * self.scheduler.duty_factor)
                    & (phases < 0.9 * self.scheduler.duty_factor)).astype(float)
        if self.mode != Mode.TROT:
            stance_w = np.ones(4)
        state = self.estimator.update(dt, q, qd, stance_w)
        self.state = state

        if self.mode != Mode.RECOVER and self._fallen(state):
            self._begin_recovery(t_s, q, state)
        if self.mode == Mode.RECOVER:
            return self._recover_step(t_s, q, qd, state)
        if self.mode == Mode.STAND and t_s - self._mode_start_s >= SETTLE_S:
            self.mode = Mode.TROT
            self._gait_time_s = 0.0
            self._prev_stance = np.ones(4, dtype=bool)
        if self.mode == Mode.TROT:
            self._gait_time_s += dt
        return self._gait_step(t_s, dt, q, qd, state, phases, stance)

    # -- gait -------------------------------------------------------------------------------
    def _ramp_command(self, dt: float) -> None:
        lim = self.cfg.limits
        rate = np.array([lim.accel_v_mps2, lim.accel_s_mps2, lim.accel_omega_radps2]) * dt
        self._cmd = self._cmd + np.clip(self._cmd_target - self._cmd, -rate, rate)

    def _gait_step(self, t_s: float, dt: float, q: np.ndarray, qd: np.ndarray, state: BodyState,
                   phases: np.ndarray, stance: np.ndarray) -> JointCommand:
        g = self.cfg.gait
        v_cmd = np.array([self._cmd[0], self._cmd[1], 0.0])
        w_cmd = float(self._cmd[2]) if self.mode == Mode.TROT else 0.0
        if self.mode != Mode.TROT:
            v_cmd = np.zeros(3)
        legs = self._legs
        lifting = self._prev_stance & ~stance
        if lifting.any():
            legs.liftoff_level_m[lifting] = legs.p_level_m[lifting]
        self._prev_stance = stance.copy()

        # Height hold: an integrator on the leg-kinematics height absorbs the PD's sag.
        h_err = g.body_height_m - state.height_m
        self._height_integral_m = float(np.clip(self._height_integral_m + 2.0 * h_err * dt, -0.03, 0.03))
        z_stance = -(g.body_height_m + self._height_integral_m)

        p = legs.p_level_m
        twist_cmd = np.array([v_cmd[0], v_cmd[1], w_cmd])
        twist_sweep = twist_cmd
        if self.mode == Mode.TROT:
            twist_est = np.array([state.v_level_mps[0], state.v_level_mps[1], state.omega_base_radps[2]])
            a = min(1.0, dt / self.cfg.gait.cycle_s)
            self._twist_avg += (twist_est - self._twist_avg) * a
            # The command goes through the same filter, so that its lag is no error.
            self._twist_cmd_avg += (twist_cmd - self._twist_cmd_avg) * a
            err = self._twist_cmd_avg - self._twist_avg
            self._twist_integral = np.clip(self._twist_integral + self.cfg.pd.tracking_ki_per_s * err * dt,
                                           -0.3, 0.3)
            twist_sweep = twist_cmd + self.cfg.pd.tracking_kp * err + self._twist_integral
        # Stance feet stay on the ground: in the body's level frame they move back at the
        # body velocity and turn against the yaw rate.
        sweep = np.array([twist_sweep[0], twist_sweep[1], 0.0])[None, :] + twist_sweep[2] * np.stack(
            [-p[:, 1], p[:, 0], np.zeros(4)], axis=1)
        p_st = p - sweep * dt
        p_st[:, 2] = z_stance
        if self.mode == Mode.TROT and (~stance).any():
            land = raibert_footholds(self._nominal_feet_level, state.v_level_mps, v_cmd,
                                     float(state.omega_base_radps[2]), w_cmd,
                                     self.scheduler.stance_s, g.raibert_gain_s)
            # A landing point never more than 0.15 m from the nominal foothold.
            d = land - self._nominal_feet_level[:, :2]
            land = self._nominal_feet_level[:, :2] + np.clip(d, -0.15, 0.15)
            prog = self.scheduler.swing_progress(phases)
            frac = swing_horizontal_fraction(prog)[:, None]
            p0 = legs.liftoff_level_m
            p_sw = np.empty((4, 3))
            p_sw[:, :2] = p0[:, :2] + (land - p0[:, :2]) * frac
            p_sw[:, 2] = swing_height(prog, p0[:, 2], np.full(4, z_stance), g.swing_height_m)
            p = np.where(stance[:, None], p_st, p_sw)
        else:
            # Standing: ease the feet back to the nominal stance.
            p = p_st + (self._nominal_feet_level - p_st) * min(1.0, dt / 0.2) * np.array([1.0, 1.0, 0.0])
        legs.p_level_m = p

        # The level-frame targets are used as base-frame targets: the legs then hold the base
        # parallel to the ground the feet stand on (a tilt is an error the PD pushes back).
        p_base = p
        q_des = leg_inverse_kinematics(p_base).reshape(12)
        q_des = np.clip(q_des, JOINT_LOWER_RAD, JOINT_UPPER_RAD)
        tau_ff = self._stance_feedforward(q, state, stance, p)
        stance12 = np.repeat(stance, 3)
        kp = np.where(stance12, self._kp_stance, self._kp_swing)
        kd = np.where(stance12, self._kd_stance, self._kd_swing)
        tau = joint_pd_torques(q_des, np.zeros(12), q, qd, kp, kd, tau_ff, TORQUE_LIMIT_NM)
        return JointCommand(t_s, tau, q_des, self.mode)

    def _stance_feedforward(self, q: np.ndarray, state: BodyState, stance: np.ndarray,
                            p_level: np.ndarray) -> np.ndarray:
        """Joint torques τ = −J^T f that make the stance feet push the body's weight, plus a
        height and attitude PD, distributed over the stance feet by least squares."""
        n = int(stance.sum())
        if n == 0:
            return np.zeros(12)
        pd = self.cfg.pd
        g = self.cfg.gait
        v = state.v_level_mps
        fz_total = pd.body_mass_kg * 9.81 + pd.height_kp_n_per_m * (g.body_height_m - state.height_m) \
            - pd.height_kd_ns_per_m * v[2]
        w = state.omega_base_radps
        mx = -pd.attitude_kp_nm_per_rad * state.roll_rad - pd.attitude_kd_nms_per_rad * w[0]
        my = -pd.attitude_kp_nm_per_rad * state.pitch_rad - pd.attitude_kd_nms_per_rad * w[1]
        idx = np.flatnonzero(stance)
        r = p_level[idx]
        # Fz = Σ f_i, Mx = Σ y_i f_i, My = −Σ x_i f_i; minimum-norm least squares.
        A = np.vstack([np.ones(n), r[:, 1], -r[:, 0]])
        f_z = np.linalg.lstsq(A, np.array([fz_total, mx, my]), rcond=None)[0]
        f_z = np.clip(f_z, 0.0, 250.0)
        v_err = np.array([self._cmd[0], self._cmd[1]]) - v[:2] if self.mode == Mode.TROT else -v[:2]
        f_xy = np.clip(pd.velocity_kp_n_per_mps * v_err / n, -30.0, 30.0)
        f_level = np.zeros((4, 3))
        f_level[idx, 0] = f_xy[0]
        f_level[idx, 1] = f_xy[1]
        f_level[idx, 2] = f_z
        f_base = f_level @ state.R_level_base  # rows: R_level_base^T f
        jac = leg_jacobians(q.reshape(4, 3))
        return -np.einsum("lji,lj->li", jac, f_base).reshape(12)

    # -- falls ------------------------------------------------------------------------------
    def _fallen(self, state: BodyState) -> bool:
        f = self.cfg.fall
        return (abs(state.roll_rad) > f.max_tilt_rad or abs(state.pitch_rad) > f.max_tilt_rad
                or state.height_m < f.min_height_m)

    def _begin_recovery(self, t_s: float, q: np.ndarray, state: BodyState) -> None:
        self.events.append(LocomotionEvent(
            t_s, "fall", f"roll {state.roll_rad:.2f} rad, pitch {state.pitch_rad:.2f} rad, "
                         f"height {state.height_m:.3f} m"))
        self.mode = Mode.RECOVER
        self._mode_start_s = t_s
        self._recover_from_q = q.copy()

    def _recover_step(self, t_s: float, q: np.ndarray, qd: np.ndarray, state: BodyState) -> JointCommand:
        """Fold the legs into a crouch, then push up to the stand pose, at joint level."""
        dur = self.cfg.fall.standup_duration_s
        s = (t_s - self._mode_start_s) / dur
        if s < 0.4:
            a = 0.5 - 0.5 * math.cos(math.pi * s / 0.4)
            q_des = self._recover_from_q + (CROUCH_POSE_RAD - self._recover_from_q) * a
        else:
            a = 0.5 - 0.5 * math.cos(math.pi * min(1.0, (s - 0.4) / 0.6))
            q_des = CROUCH_POSE_RAD + (STAND_POSE_RAD - CROUCH_POSE_RAD) * a
        tau = joint_pd_torques(q_des, np.zeros(12), q, qd, self._kp_stance, self._kd_stance,
                               np.zeros(12), TORQUE_LIMIT_NM)
        if s >= 1.0 + SETTLE_S / dur:
            if abs(state.roll_rad) < 0.3 and abs(state.pitch_rad) < 0.3:
                self.events.append(LocomotionEvent(t_s, "recovered"))
                self.mode = Mode.STAND
                self._mode_start_s = t_s
                self.estimator.reset_velocity()
                self._height_integral_m = 0.0
                self._twist_avg[:] = 0.0
                self._twist_cmd_avg[:] = 0.0
                self._twist_integral[:] = 0.0
                self._legs = _LegTargets(foot_positions_in_base(q.reshape(4, 3)) @ state.R_level_base.T)
            else:  # still on its side: try again from here
                self._mode_start_s = t_s
                self._recover_from_q = q.copy()
        return JointCommand(t_s, tau, q_des, self.mode)


LocomotionController = Locomotion
