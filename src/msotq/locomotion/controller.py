"""The A1's trot controller: (v, s, ω) commands in, joint torques out, every control tick.

It trots by Raibert's rule, holds height and attitude through the stance legs, and stands up after a fall.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from msotq.config.locomotion import CommandLimits, LocomotionConfig
from msotq.locomotion.constants import (
    CROUCH_POSE_RAD,
    JOINT_LOWER_RAD_T,
    JOINT_UPPER_RAD_T,
    SETTLE_S,
    STAND_POSE_RAD,
    STAND_UP_RATE_MPS,
    TORQUE_LIMIT_NM,
    TORQUE_LIMIT_NM_T,
)
from msotq.locomotion.estimator import BodyState, LegImuEstimator
from msotq.locomotion.gait import (
    TrotScheduler,
    fast_blend,
    raibert_foothold,
    swing_fraction,
    swing_z,
)
from msotq.locomotion.kinematics import (
    HIP_OFFSET_M,
    HIP_POSITIONS_BASE_M,
    LEG_SIDE_SIGN,
    leg_ik,
)
from msotq.locomotion.pd import joint_pd_torques
from msotq.types import ImuSample, VelocityCommand



class Mode(str, Enum):
    STAND = "stand"
    TROT = "trot"
    RECOVER = "recover"


@dataclass(frozen=True)
class JointCommand:
    """The A1's low-level command to its 12 motors (FR, FL, RR, RL × hip, thigh, calf): the motor
    drivers close τ = kp (q* − q) − kd q̇ + τ_ff; `torque_nm` is its value at the controller's tick."""

    stamp_s: float
    torque_nm: np.ndarray  # (12,) within the motor limits
    q_des_rad: np.ndarray  # (12,) the PD's position targets
    mode: Mode
    kp_nm_per_rad: np.ndarray | None = None  # (12,); None: the driver holds torque_nm
    kd_nms_per_rad: np.ndarray | None = None
    tau_ff_nm: np.ndarray | None = None

    def torques_at(self, q_rad: np.ndarray, qd_radps: np.ndarray) -> np.ndarray:
        """The motor driver's PD on fresh encoder readings (torque_nm if it has no gains)."""
        if self.kp_nm_per_rad is None or self.kd_nms_per_rad is None or self.tau_ff_nm is None:
            return self.torque_nm
        tau = joint_pd_torques(self.q_des_rad, np.zeros(12), q_rad, qd_radps, self.kp_nm_per_rad,
                               self.kd_nms_per_rad, self.tau_ff_nm, TORQUE_LIMIT_NM)
        # A broken encoder reading: no torque rather than NaN (as `Locomotion.step` does).
        return tau if np.all(np.isfinite(tau)) else np.zeros(12)


@dataclass(frozen=True)
class LocomotionEvent:
    stamp_s: float
    kind: str  # "fall", "recovery_retry" (still tipped after a try) or "recovered"
    detail: str = ""


@dataclass
class CommandStats:
    received: int = 0
    clipped: int = 0  # any component beyond the limits
    non_finite: int = 0  # NaN or inf in any component: replaced by 0 (stop)
    turn_limited: int = 0  # |v|·|ω| above the cap (limits.max_turn_accel_mps2, lower at speed): ω lowered
    lateral_limited: int = 0  # |s| above the cap at this |v| (limits.lateral_cap_*): s lowered
    bad_sensor_ticks: int = 0  # non-finite encoder or IMU readings: IMU sample dropped, legs limp


def lateral_cap_mps(v_mps: float, lim: CommandLimits) -> float:
    """The largest |s| the trot takes at forward speed v (`CommandLimits.lateral_cap_*`)."""
    excess = abs(v_mps) - lim.lateral_cap_from_v_mps
    if excess <= 0.0:
        return lim.s_max_mps
    return min(lim.s_max_mps, max(lim.lateral_cap_min_mps, lim.s_max_mps - lim.lateral_cap_slope * excess))


def v_for_lateral_mps(s_mps: float, lim: CommandLimits) -> float:
    """The highest |v| whose lateral cap still holds |s| (inf where every |v| does): a growing |v|
    waits there until the side step has ramped down."""
    a = abs(s_mps)
    if a <= lim.lateral_cap_min_mps or lim.lateral_cap_slope <= 0.0 or a <= 0.0:
        return math.inf
    return lim.lateral_cap_from_v_mps + max(0.0, lim.s_max_mps - a) / lim.lateral_cap_slope


def turn_accel_cap_mps2(v_mps: float, lim: CommandLimits) -> float:
    """The cap on |(v, s)|·|ω| at forward speed |v|: max_turn_accel_mps2, falling above turn_cap_from_v_mps."""
    span = lim.v_max_mps - lim.turn_cap_from_v_mps
    excess = abs(v_mps) - lim.turn_cap_from_v_mps
    if excess <= 0.0 or span <= 0.0:
        return lim.max_turn_accel_mps2
    frac = min(1.0, excess / span)
    return lim.max_turn_accel_mps2 + (lim.turn_accel_at_v_max_mps2 - lim.max_turn_accel_mps2) * frac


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
    s_cap = lateral_cap_mps(float(out[0]), lim)
    if abs(out[1]) > s_cap:
        out[1] = math.copysign(s_cap, out[1])
        stats.lateral_limited += 1
    speed = math.hypot(out[0], out[1])
    turn_cap = turn_accel_cap_mps2(abs(float(out[0])), lim)
    if speed * abs(out[2]) > turn_cap:
        out[2] = math.copysign(turn_cap / speed, out[2])
        stats.turn_limited += 1
    return out


class Locomotion:
    """Trot controller for the A1. One instance per robot; not thread-safe."""

    def __init__(self, cfg: LocomotionConfig | None = None, startup_settle_s: float = SETTLE_S) -> None:
        """`startup_settle_s`: how long to stand, all four feet down, before the first trot step
        (docs/decisions/locomotion-startup-stand.md)."""
        if not (np.isfinite(startup_settle_s) and startup_settle_s >= 0.0):
            raise ValueError(f"startup_settle_s: expected a finite time >= 0 s, got {startup_settle_s!r}")
        self.cfg = cfg or LocomotionConfig()
        self.startup_settle_s = float(startup_settle_s)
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
        self._cmd_target_f = [0.0, 0.0, 0.0]
        self._cmd_f = [0.0, 0.0, 0.0]  # acceleration-limited command actually followed
        self._t_last: float | None = None
        self._mode_start_s = 0.0
        self._gait_time_s = 0.0
        self._cycle_s = self.cfg.gait.cycle_s  # the cycle now followed (the fast trot shortens it)
        self._prev_stance = [True] * 4
        self._recover_from_q = STAND_POSE_RAD.copy()
        self._recovery_failed_reported = False
        self._standing_up_after_fall = False
        self._first_tick = True
        self._stood_up = False
        self._height_integral_m = 0.0
        # Gait-cycle averages of the estimated (vx, vy, ω) and the integral of their error,
        # which trims the stance sweep so that slip and asymmetry do not bias tracking.
        self._twist_avg = [0.0, 0.0, 0.0]
        self._twist_cmd_avg = [0.0, 0.0, 0.0]
        self._twist_integral = [0.0, 0.0, 0.0]
        nominal = HIP_POSITIONS_BASE_M.copy()
        nominal[:, 1] += LEG_SIDE_SIGN * (HIP_OFFSET_M + g.foot_lateral_offset_m)
        nominal[:, 0] += g.foot_forward_offset_m
        nominal[:, 2] = -g.body_height_m
        self._nominal_feet_level = nominal
        self._nominal = [[float(v) for v in row] for row in nominal]
        # Foot targets in the level, heading-aligned base frame, and where each swing began.
        self._p = [list(row) for row in self._nominal]
        self._liftoff = [list(row) for row in self._nominal]
        pd = self.cfg.pd
        self._kp_stance = np.full(12, pd.kp_stance_nm_per_rad)
        self._kd_stance = np.full(12, pd.kd_stance_nms_per_rad)
        self._kp_swing = np.full(12, pd.kp_swing_nm_per_rad)
        self._kd_swing = np.full(12, pd.kd_swing_nms_per_rad)

    # -- interface --------------------------------------------------------------------------
    def set_command(self, cmd: VelocityCommand) -> None:
        """Take a new (v, s, ω) target; clipped to the limits, NaN counted and replaced by 0."""
        self._cmd_target = clip_command(cmd, self.cfg, self.stats)
        self._cmd_target_f = [float(v) for v in self._cmd_target]

    @property
    def command(self) -> np.ndarray:
        """The acceleration-limited (v, s, ω) the gait follows now."""
        return np.array(self._cmd_f)

    def step(self, t_s: float, joint_pos_rad: np.ndarray, joint_vel_radps: np.ndarray,
             imu: ImuSample | None) -> JointCommand:
        """One control tick: encoders (12,) and the newest IMU sample (None: none new)."""
        q = np.asarray(joint_pos_rad, dtype=float).tolist()
        qd = np.asarray(joint_vel_radps, dtype=float).tolist()
        # A sum is NaN or inf exactly when some term is: one cheap check per array.
        if imu is not None and not math.isfinite(float(imu.gyro_radps.sum() + imu.accel_mps2.sum())):
            self.stats.bad_sensor_ticks += 1
            imu = None
        if not math.isfinite(sum(q) + sum(qd)):
            # Nothing sensible can be computed from a broken encoder: send no torque at all
            # rather than a NaN, and let the next good tick take over.
            self.stats.bad_sensor_ticks += 1
            return JointCommand(t_s, np.zeros(12), STAND_POSE_RAD.copy(), self.mode)
        if self._t_last is None:
            self._t_last = t_s
            self._mode_start_s = t_s
        dt = min(max(t_s - self._t_last, 0.0), 0.05)
        self._t_last = t_s
        if imu is not None:
            self.estimator.update_imu(imu.stamp_s, imu.gyro_radps, imu.accel_mps2)
        self._ramp_command(dt)

        duty = self.scheduler.duty_factor
        g = self.cfg.gait
        blend = fast_blend(self._cmd_f[0], g.fast_from_mps, g.fast_blend_mps)
        self._cycle_s = g.cycle_s + (g.fast_cycle_s - g.cycle_s) * blend
        if self.mode == Mode.TROT:
            phases = self.scheduler.leg_phases(self._gait_time_s)
            stance = [ph < duty for ph in phases]
            # Leg odometry only from legs well inside their stance: touch-down and lift-off
            # moments are when a foot is most likely to slip or not yet be loaded.
            skip = 0.05 + (g.fast_odometry_skip - 0.05) * blend
            stance_w = [1.0 if skip * duty < ph < 0.9 * duty else 0.0 for ph in phases]
        else:
            phases = [0.0] * 4
            stance = [True] * 4
            stance_w = [1.0] * 4
        state = self.estimator.update(dt, q, qd, stance_w)
        self.state = state
        if self._first_tick:
            self._first_tick = False
            self._enter_stand(t_s, state, after_fall=False)

        if self.mode != Mode.RECOVER and self._fallen(state):
            self._begin_recovery(t_s, np.array(q), state)
        if self.mode == Mode.RECOVER:
            return self._recover_step(t_s, np.array(q), np.array(qd), state)
        settle_s = SETTLE_S if self._standing_up_after_fall else self.startup_settle_s
        if self.mode == Mode.STAND and t_s - self._mode_start_s >= settle_s and self._stood_up:
            if self._standing_up_after_fall:
                self.events.append(LocomotionEvent(t_s, "recovered"))
            self.mode = Mode.TROT
            self._gait_time_s = 0.0
            self._prev_stance = [True] * 4
        if self.mode == Mode.TROT:
            # Gait time counts base cycles, so that a change of cycle keeps the phase continuous.
            self._gait_time_s += dt * (g.cycle_s / self._cycle_s)
        return self._gait_step(t_s, dt, q, qd, state, phases, stance)

    # -- gait -------------------------------------------------------------------------------
    def _ramp_command(self, dt: float) -> None:
        lim = self.cfg.limits
        c = self._cmd_f
        # Speeding up (|v| growing) is slower than slowing down: limits.accel_v_up_mps2.
        speeding_up = c[0] * (self._cmd_target_f[0] - c[0]) > 0.0 or c[0] == 0.0
        rates = (lim.accel_v_up_mps2 if speeding_up else lim.accel_v_mps2, lim.accel_s_mps2, lim.accel_omega_radps2)
        v_before = c[0]
        for i in range(3):
            step = rates[i] * dt
            c[i] += min(step, max(-step, self._cmd_target_f[i] - c[i]))
        # A growing |v| waits while the side step is above its cap at that |v|: a forward ramp
        # under a fading side step rocks the trot in roll (docs/decisions/locomotion-side-step-before-speed.md).
        if abs(c[0]) > abs(v_before):
            v_ok = v_for_lateral_mps(c[1], lim)
            if abs(c[0]) > v_ok:
                c[0] = math.copysign(max(abs(v_before), v_ok), c[0])

    def _gait_step(self, t_s: float, dt: float, q: list[float], qd: list[float], state: BodyState,
                   phases: list[float], stance: list[bool]) -> JointCommand:
        g = self.cfg.gait
        trot = self.mode == Mode.TROT
        vx_c, vy_c, w_c = self._cmd_f if trot else (0.0, 0.0, 0.0)
        vx_e, vy_e, vz_e = state.v_level_mps
        w_e = state.omega_base_radps[2]

        # Height hold: an integrator on the leg-kinematics height absorbs the PD's sag.
        h_err = g.body_height_m - state.height_m
        self._height_integral_m = min(0.03, max(-0.03, self._height_integral_m + 2.0 * h_err * dt))
        z_stance = -(g.body_height_m + self._height_integral_m)

        sx, sy, sw = vx_c, vy_c, w_c
        if trot:
            a = min(1.0, dt / g.cycle_s)
            pd = self.cfg.pd
            est = (vx_e, vy_e, w_e)
            cmd = (vx_c, vy_c, w_c)
            trim = [0.0, 0.0, 0.0]
            for i in range(3):
                self._twist_avg[i] += (est[i] - self._twist_avg[i]) * a
                # The command goes through the same filter, so that its lag is no error.
                self._twist_cmd_avg[i] += (cmd[i] - self._twist_cmd_avg[i]) * a
                err = self._twist_cmd_avg[i] - self._twist_avg[i]
                self._twist_integral[i] = min(0.3, max(-0.3, self._twist_integral[i]
                                                       + pd.tracking_ki_per_s * err * dt))
                trim[i] = pd.tracking_kp * err + self._twist_integral[i]
            sx, sy, sw = vx_c + trim[0], vy_c + trim[1], w_c + trim[2]

        half_stance = self._cycle_s * self.scheduler.duty_factor / 2.0
        k_r = g.raibert_gain_s
        reach_y = g.max_foothold_offset_m
        # Above fast_from_mps the stride outgrows the base reach: the forward reach grows with |v|.
        reach_x = reach_y + g.fast_reach_growth_s * max(0.0, abs(vx_c) - g.fast_from_mps)
        targets = self._p
        for leg in range(4):
            p = targets[leg]
            if self._prev_stance[leg] and not stance[leg]:
                self._liftoff[leg] = list(p)
            if not trot:
                # Standing: ease the feet back to the nominal stance.
                nx, ny, _ = self._nominal[leg]
                a = min(1.0, dt / 0.3)
                p[0] += (nx - p[0]) * a
                p[1] += (ny - p[1]) * a
                rise = STAND_UP_RATE_MPS * dt
                p[2] += min(rise, max(-rise, z_stance - p[2]))
            elif stance[leg]:
                # Stance feet stay on the ground: in the body's level frame they move back at
                # the body velocity and turn against the yaw rate.
                x, y = p[0], p[1]
                p[0] = x - (sx - sw * y) * dt
                p[1] = y - (sy + sw * x) * dt
                p[2] = z_stance
            else:
                nx, ny, _ = self._nominal[leg]
                lx, ly = raibert_foothold(nx, ny, vx_e, vy_e, w_e, vx_c, vy_c, w_c, half_stance, k_r)
                # A landing point never further than the leg can reach well.
                lx = nx + min(reach_x, max(-reach_x, lx - nx))
                ly = ny + min(reach_y, max(-reach_y, ly - ny))
                prog = self.scheduler.swing_progress(phases[leg])
                frac = swing_fraction(prog)
                x0, y0, z0 = self._liftoff[leg]
                p[0] = x0 + (lx - x0) * frac
                p[1] = y0 + (ly - y0) * frac
                p[2] = swing_z(prog, z0, z_stance, g.swing_height_m)
        self._prev_stance = list(stance)
        if not trot:
            self._stood_up = all(abs(p[2] - z_stance) < 2e-3 for p in targets)

        forces = self._stance_forces(state, stance, targets)
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = state.R_level_base
        pd = self.cfg.pd
        q_lo, q_hi, lim = JOINT_LOWER_RAD_T, JOINT_UPPER_RAD_T, TORQUE_LIMIT_NM_T
        tau = [0.0] * 12
        q_des = [0.0] * 12
        kp_all = [0.0] * 12
        kd_all = [0.0] * 12
        ff = [0.0] * 12
        for leg in range(4):
            k = 3 * leg
            # The level-frame targets are used as base-frame targets: the legs then hold the
            # base parallel to the ground the feet stand on (a tilt is an error they push back).
            x, y, z = targets[leg]
            a0, a1, a2 = leg_ik(leg, x, y, z)
            a0 = q_hi[k] if a0 > q_hi[k] else (q_lo[k] if a0 < q_lo[k] else a0)
            a1 = q_hi[k + 1] if a1 > q_hi[k + 1] else (q_lo[k + 1] if a1 < q_lo[k + 1] else a1)
            a2 = q_hi[k + 2] if a2 > q_hi[k + 2] else (q_lo[k + 2] if a2 < q_lo[k + 2] else a2)
            q_des[k], q_des[k + 1], q_des[k + 2] = a0, a1, a2  # clamped (conditionals: cheaper than min/max)
            if stance[leg]:
                kp, kd = pd.kp_stance_nm_per_rad, pd.kd_stance_nms_per_rad
            else:
                kp, kd = pd.kp_swing_nm_per_rad, pd.kd_swing_nms_per_rad
            kp_all[k] = kp_all[k + 1] = kp_all[k + 2] = kp
            kd_all[k] = kd_all[k + 1] = kd_all[k + 2] = kd
            t0 = kp * (a0 - q[k]) - kd * qd[k]
            t1 = kp * (a1 - q[k + 1]) - kd * qd[k + 1]
            t2 = kp * (a2 - q[k + 2]) - kd * qd[k + 2]
            f = forces[leg]
            if f is not None:
                # Ground reaction f (level frame) → base frame (Rᵀ f) → joint torques −Jᵀ f.
                fx, fy, fz = f
                b0 = r00 * fx + r10 * fy + r20 * fz
                b1 = r01 * fx + r11 * fy + r21 * fz
                b2 = r02 * fx + r12 * fy + r22 * fz
                j0, j1, j2 = state.jacobians[leg]
                f0 = -(j0[0] * b0 + j1[0] * b1 + j2[0] * b2)
                f1 = -(j0[1] * b0 + j1[1] * b1 + j2[1] * b2)
                f2 = -(j0[2] * b0 + j1[2] * b1 + j2[2] * b2)
                ff[k], ff[k + 1], ff[k + 2] = f0, f1, f2
                t0 += f0
                t1 += f1
                t2 += f2
            m = lim[k]
            tau[k] = m if t0 > m else (-m if t0 < -m else t0)
            m = lim[k + 1]
            tau[k + 1] = m if t1 > m else (-m if t1 < -m else t1)
            m = lim[k + 2]
            tau[k + 2] = m if t2 > m else (-m if t2 < -m else t2)
        return JointCommand(t_s, np.array(tau), np.array(q_des), self.mode, np.array(kp_all), np.array(kd_all),
                            np.array(ff))

    def _stance_forces(self, state: BodyState, stance: list[bool],
                       p_level: list[list[float]]) -> list[tuple[float, float, float] | None]:
        """Ground reaction forces (level frame) for the stance feet: the body's weight plus a
        height and attitude PD, distributed over the stance feet by least squares."""
        idx = [leg for leg in range(4) if stance[leg]]
        out: list[tuple[float, float, float] | None] = [None] * 4
        n = len(idx)
        if n == 0:
            return out
        pd = self.cfg.pd
        g = self.cfg.gait
        vx, vy, vz = state.v_level_mps
        wx, wy, _ = state.omega_base_radps
        fz_total = (pd.body_mass_kg * 9.81 + pd.height_kp_n_per_m * (g.body_height_m - state.height_m)
                    - pd.height_kd_ns_per_m * vz)
        mx = -pd.attitude_kp_nm_per_rad * state.roll_rad - pd.attitude_kd_nms_per_rad * wx
        my = -pd.attitude_kp_nm_per_rad * state.pitch_rad - pd.attitude_kd_nms_per_rad * wy
        # Fz = Σ f_i, Mx = Σ y_i f_i, My = −Σ x_i f_i.
        cols = [(1.0, p_level[i][1], -p_level[i][0]) for i in idx]
        fz = distribute_vertical_forces(cols, (fz_total, mx, my))
        if self.mode == Mode.TROT:
            ex, ey = self._cmd_f[0] - vx, self._cmd_f[1] - vy
        else:
            ex, ey = -vx, -vy
        fx = min(30.0, max(-30.0, pd.velocity_kp_n_per_mps * ex / n))
        fy = min(30.0, max(-30.0, pd.velocity_kp_n_per_mps * ey / n))
        for i, f in zip(idx, fz):
            out[i] = (fx, fy, min(250.0, max(0.0, f)))
        return out

    # -- falls ------------------------------------------------------------------------------
    def _fallen(self, state: BodyState) -> bool:
        f = self.cfg.fall
        tipped = abs(state.roll_rad) > f.max_tilt_rad or abs(state.pitch_rad) > f.max_tilt_rad
        # Low trunk counts while walking; standing up from a crouch starts low on purpose.
        return tipped or (self.mode == Mode.TROT and state.height_m < f.min_height_m)

    def _begin_recovery(self, t_s: float, q: np.ndarray, state: BodyState) -> None:
        self.events.append(LocomotionEvent(
            t_s, "fall", f"roll {state.roll_rad:.2f} rad, pitch {state.pitch_rad:.2f} rad, "
                         f"height {state.height_m:.3f} m"))
        self.mode = Mode.RECOVER
        self._mode_start_s = t_s
        self._recover_from_q = q.copy()
        self._recovery_failed_reported = False

    def _recover_step(self, t_s: float, q: np.ndarray, qd: np.ndarray, state: BodyState) -> JointCommand:
        """Fold the legs into a crouch under the body; once upright, STAND's ramp lifts it. On its
        side or back it cannot right itself: it reports that once and keeps trying."""
        dur = self.cfg.fall.standup_duration_s
        s = (t_s - self._mode_start_s) / dur
        a = 0.5 - 0.5 * math.cos(math.pi * min(1.0, s / 0.4))
        q_des = self._recover_from_q + (CROUCH_POSE_RAD - self._recover_from_q) * a
        tau = joint_pd_torques(q_des, np.zeros(12), q, qd, self._kp_stance, self._kd_stance,
                               np.zeros(12), TORQUE_LIMIT_NM)
        if s >= 0.6:
            if abs(state.roll_rad) < 0.3 and abs(state.pitch_rad) < 0.3:
                self._enter_stand(t_s, state, after_fall=True)
            else:
                if not self._recovery_failed_reported:
                    self.events.append(LocomotionEvent(
                        t_s, "recovery_retry", f"roll {state.roll_rad:.2f} rad, pitch {state.pitch_rad:.2f} rad"))
                    self._recovery_failed_reported = True
                self._mode_start_s = t_s
                self._recover_from_q = q.copy()
        return JointCommand(t_s, tau, q_des, self.mode, self._kp_stance, self._kd_stance, np.zeros(12))

    def _enter_stand(self, t_s: float, state: BodyState, after_fall: bool) -> None:
        """Stand from wherever the feet are now: the targets start at the measured feet."""
        self.mode = Mode.STAND
        self._mode_start_s = t_s
        self._standing_up_after_fall = after_fall
        self.estimator.reset_velocity()
        self._height_integral_m = 0.0
        self._twist_avg = [0.0, 0.0, 0.0]
        self._twist_cmd_avg = [0.0, 0.0, 0.0]
        self._twist_integral = [0.0, 0.0, 0.0]
        R = state.R_level_base
        self._p = [[R[i][0] * f[0] + R[i][1] * f[1] + R[i][2] * f[2] for i in range(3)]
                   for f in state.feet_base_m]



_RIDGE = 1e-9 * np.eye(3)  # keeps A Aᵀ invertible: never singular, so no LinAlgError to check for
try:
    # np.linalg.solve's own kernel (same bits) without its per-call checks, which cost 15 µs
    # of a stance tick and never fire here: the ridge makes the matrix positive definite.
    from numpy.linalg import _umath_linalg

    def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return _umath_linalg.solve1(a, b, signature="dd->d")
except ImportError:  # a NumPy that moved it
    _solve = np.linalg.solve


def distribute_vertical_forces(columns: list[tuple[float, float, float]],
                               wrench: tuple[float, float, float]) -> list[float]:
    """Least-squares vertical foot forces f with A f = wrench, A's columns (1, y_i, −x_i): for two
    feet (AᵀA) f = Aᵀb, for three or four the minimum norm f = Aᵀ (AAᵀ)⁻¹ b, one foot takes it all."""
    n = len(columns)
    if n == 1:
        return [wrench[0]]
    if n == 2:
        a, b = columns
        m00 = sum(x * x for x in a)
        m01 = sum(x * y for x, y in zip(a, b))
        m11 = sum(y * y for y in b)
        r0 = sum(x * w for x, w in zip(a, wrench))
        r1 = sum(y * w for y, w in zip(b, wrench))
        det = m00 * m11 - m01 * m01
        if abs(det) < 1e-12:
            return [wrench[0] / 2.0] * 2
        return [(m11 * r0 - m01 * r1) / det, (m00 * r1 - m01 * r0) / det]
    A = np.array(columns).T
    lam = _solve(A @ A.T + _RIDGE, np.array(wrench))
    return (A.T @ lam).tolist()
