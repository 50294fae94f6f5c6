"""The trot controller's STAND and TROT ticks in the C++ core, bit for bit as `Locomotion`.

The rare paths (the stand-up after a fall, the 3- and 4-foot force split) run the Python reference's code.
"""

from __future__ import annotations

import math

import numpy as np

from msotq import _core
from msotq.config.locomotion import LocomotionConfig
from msotq.locomotion.constants import (
    JOINT_LOWER_RAD_T,
    JOINT_UPPER_RAD_T,
    SETTLE_S,
    STAND_POSE_RAD,
    STAND_UP_RATE_MPS,
    TORQUE_LIMIT_NM_T,
)
from msotq.locomotion.controller import (
    JointCommand,
    Locomotion,
    LocomotionEvent,
    Mode,
    distribute_vertical_forces,
)
from msotq.locomotion.estimator import FOOT_RADIUS_M, GRAVITY_MPS2, BodyState
from msotq.locomotion.kinematics import CALF_LENGTH_M, HIP_XYZ_M, THIGH_LENGTH_M, Y_OFFSET_M
from msotq.types import ImuSample

_MODES = (Mode.STAND, Mode.TROT, Mode.RECOVER)
_MODE_CODE = {m: i for i, m in enumerate(_MODES)}


def _params(cfg: LocomotionConfig, nominal: list[list[float]], startup_settle_s: float) -> dict:
    g, pd, e, lim, f = cfg.gait, cfg.pd, cfg.estimator, cfg.limits, cfg.fall
    lt, lc = THIGH_LENGTH_M, CALF_LENGTH_M
    return dict(
        cycle_s=g.cycle_s, duty_factor=g.duty_factor, swing_height_m=g.swing_height_m,
        body_height_m=g.body_height_m, raibert_gain_s=g.raibert_gain_s,
        max_foothold_offset_m=g.max_foothold_offset_m, fast_from_mps=g.fast_from_mps,
        fast_reach_growth_s=g.fast_reach_growth_s, fast_blend_mps=g.fast_blend_mps, fast_cycle_s=g.fast_cycle_s,
        fast_odometry_skip=g.fast_odometry_skip,
        kp_stance=pd.kp_stance_nm_per_rad, kd_stance=pd.kd_stance_nms_per_rad,
        kp_swing=pd.kp_swing_nm_per_rad, kd_swing=pd.kd_swing_nms_per_rad,
        body_mass_kg=pd.body_mass_kg, height_kp=pd.height_kp_n_per_m, height_kd=pd.height_kd_ns_per_m,
        attitude_kp=pd.attitude_kp_nm_per_rad, attitude_kd=pd.attitude_kd_nms_per_rad,
        velocity_kp=pd.velocity_kp_n_per_mps, tracking_kp=pd.tracking_kp, tracking_ki_per_s=pd.tracking_ki_per_s,
        mahony_kp=e.mahony_kp, mahony_ki=e.mahony_ki, velocity_time_constant_s=e.velocity_time_constant_s,
        accel_v=lim.accel_v_mps2, accel_v_up=lim.accel_v_up_mps2, accel_s=lim.accel_s_mps2, accel_omega=lim.accel_omega_radps2,
        s_max=lim.s_max_mps, lateral_cap_from_v=lim.lateral_cap_from_v_mps, lateral_cap_slope=lim.lateral_cap_slope,
        lateral_cap_min=lim.lateral_cap_min_mps,
        max_tilt_rad=f.max_tilt_rad, min_height_m=f.min_height_m,
        thigh_m=lt, calf_m=lc,
        # The IK's reach clamp exactly as `leg_ik` computes it (Python's ** on floats).
        r2_lo=(lt - lc) ** 2 + 1e-6, r2_hi=(lt + lc) ** 2 * 0.9999,
        settle_s=SETTLE_S, startup_settle_s=startup_settle_s, stand_up_rate_mps=STAND_UP_RATE_MPS, foot_radius_m=FOOT_RADIUS_M,
        gravity_mps2=GRAVITY_MPS2,
        nominal=[v for row in nominal for v in row], hip=[v for row in HIP_XYZ_M for v in row], y_off=list(Y_OFFSET_M),
        q_lo=list(JOINT_LOWER_RAD_T), q_hi=list(JOINT_UPPER_RAD_T), tau_lim=list(TORQUE_LIMIT_NM_T),
    )


class CoreLocomotion(Locomotion):
    """`Locomotion` with its STAND and TROT ticks in C++; the state lives in the core, and moves
    to the Python attributes for the reference's recovery after a fall, then back."""

    def __init__(self, cfg: LocomotionConfig | None = None, startup_settle_s: float = SETTLE_S) -> None:
        self._in_core = False
        super().__init__(cfg, startup_settle_s)
        self._core = _core.TrotController(_params(self.cfg, self._nominal, self.startup_settle_s),
                                          distribute_vertical_forces)
        self._in_core = True
        self._ticks = 0
        self._body: tuple[int, BodyState | None] = (-1, None)

    # The mode and body state are the core's while it runs the ticks.
    @property
    def mode(self) -> Mode:
        return _MODES[self._core.mode] if self._in_core else self._py_mode

    @mode.setter
    def mode(self, value: Mode) -> None:
        self._py_mode = value

    @property
    def state(self) -> BodyState | None:
        if not self._in_core:
            return self._py_state
        if self._ticks == 0:
            return None
        if self._body[0] != self._ticks:
            self._body = (self._ticks, BodyState(*self._core.body()))
        return self._body[1]

    @state.setter
    def state(self, value: BodyState | None) -> None:
        self._py_state = value

    @property
    def command(self) -> np.ndarray:
        return np.array(self._core.command) if self._in_core else np.array(self._cmd_f)

    def set_command(self, cmd) -> None:
        super().set_command(cmd)
        if self._in_core:
            self._core.set_target(*self._cmd_target_f)

    def step(self, t_s: float, joint_pos_rad: np.ndarray, joint_vel_radps: np.ndarray,
             imu: ImuSample | None) -> JointCommand:
        if not self._in_core:
            out = super().step(t_s, joint_pos_rad, joint_vel_radps, imu)
            if self._py_mode != Mode.RECOVER:
                self._to_core()
            return out
        if imu is not None and not self._core.attitude_initialised:
            self._init_attitude(imu)
        q = np.ascontiguousarray(joint_pos_rad, dtype=float)
        qd = np.ascontiguousarray(joint_vel_radps, dtype=float)
        if imu is None:
            flags, rows = self._core.step(t_s, q, qd, None, None, None)
        else:
            flags, rows = self._core.step(t_s, q, qd, imu.stamp_s, imu.gyro_radps, imu.accel_mps2)
        if flags & _core.TROT_BAD_IMU:
            self.stats.bad_sensor_ticks += 1
        if flags & _core.TROT_BAD_ENCODERS:
            self.stats.bad_sensor_ticks += 1
            return JointCommand(t_s, np.zeros(12), STAND_POSE_RAD.copy(), self.mode)
        self._ticks += 1
        if flags & _core.TROT_RECOVERED:
            self.events.append(LocomotionEvent(t_s, "recovered"))
        if flags & _core.TROT_FELL:
            state = self.state
            self._from_core()
            self._begin_recovery(t_s, np.array(q.tolist()), state)
            return self._recover_step(t_s, np.array(q.tolist()), np.array(qd.tolist()), state)
        return JointCommand(t_s, rows[0], rows[1], self.mode, rows[2], rows[3], rows[4])

    def _init_attitude(self, imu: ImuSample) -> None:
        """Level the filter from the first IMU sample in Python: the core does not copy CPython's
        `math.hypot` algorithm."""
        if not math.isfinite(float(imu.gyro_radps.sum() + imu.accel_mps2.sum())):
            return  # the core drops the sample, as the reference does
        att = self.estimator.attitude
        att.reset_from_accel(np.asarray(imu.accel_mps2, dtype=float).tolist())
        self._core.init_attitude(list(att._q))

    def _from_core(self) -> None:
        """Copy the core's state into the reference's attributes (before it runs a tick)."""
        s = self._core.get_state()
        att, est = self.estimator.attitude, self.estimator
        att._q, att._bias, att.omega = tuple(s["quat"]), list(s["bias"]), tuple(s["omega"])
        att._initialised = s["attitude_initialised"]
        est._v, est._accel, est.height_m = list(s["v"]), tuple(s["accel"]), s["height_m"]
        est._last_imu_stamp_s = s["last_imu_stamp_s"]
        self._py_state = self.state
        self._py_mode = _MODES[s["mode"]]
        self._cmd_target_f, self._cmd_f = list(s["cmd_target"]), list(s["cmd"])
        self._t_last, self._mode_start_s = s["t_last_s"], s["mode_start_s"]
        self._gait_time_s, self._height_integral_m = s["gait_time_s"], s["height_integral_m"]
        self._prev_stance = list(s["prev_stance"])
        self._standing_up_after_fall, self._first_tick = s["standing_up_after_fall"], s["first_tick"]
        self._stood_up = s["stood_up"]
        self._twist_avg, self._twist_cmd_avg = list(s["twist_avg"]), list(s["twist_cmd_avg"])
        self._twist_integral = list(s["twist_integral"])
        self._p, self._liftoff = [list(r) for r in s["p"]], [list(r) for r in s["liftoff"]]
        self._in_core = False

    def _to_core(self) -> None:
        """Hand the reference's state back to the core (the A1 stands again)."""
        att, est = self.estimator.attitude, self.estimator
        self._core.set_state(dict(
            quat=list(att._q), bias=list(att._bias), omega=list(att.omega), attitude_initialised=att._initialised,
            v=list(est._v), accel=list(est._accel), height_m=est.height_m, last_imu_stamp_s=est._last_imu_stamp_s,
            mode=_MODE_CODE[self._py_mode], cmd_target=list(self._cmd_target_f), cmd=list(self._cmd_f),
            t_last_s=self._t_last, mode_start_s=self._mode_start_s, gait_time_s=self._gait_time_s,
            height_integral_m=self._height_integral_m, prev_stance=list(self._prev_stance),
            standing_up_after_fall=self._standing_up_after_fall, first_tick=self._first_tick,
            stood_up=self._stood_up, twist_avg=list(self._twist_avg), twist_cmd_avg=list(self._twist_cmd_avg),
            twist_integral=list(self._twist_integral), p=[list(r) for r in self._p],
            liftoff=[list(r) for r in self._liftoff]))
        self._in_core = True
        # The body state of the last (Python) tick stays readable until the core's next tick.
        self._body = (self._ticks, self._py_state)
