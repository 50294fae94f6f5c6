"""Body state from what the A1 itself measures: IMU (gyro, accelerometer) and joint encoders.

- Attitude: a Mahony filter. The gyro is integrated; the accelerometer's gravity direction
  pulls roll and pitch back (yaw is gyro-only: nothing observes it). The gyro bias is learnt
  by the integral term.
- Velocity and height: stance-leg kinematics. A foot in stance is still on the ground, so the
  base moves at −(J q̇ + ω × p_foot) relative to it. The IMU's acceleration carries the estimate
  between leg measurements (complementary filter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from msotq.locomotion.kinematics import foot_positions_in_base, leg_jacobians

GRAVITY_MPS2 = 9.81
FOOT_RADIUS_M = 0.02  # collision sphere of the A1's toe in a1.urdf


def quat_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = q_wxyz
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quat_integrate(q_wxyz: np.ndarray, omega_radps: np.ndarray, dt_s: float) -> np.ndarray:
    """q ⊗ exp(ω dt / 2), renormalised."""
    angle = float(np.linalg.norm(omega_radps)) * dt_s
    if angle < 1e-12:
        return q_wxyz
    axis = omega_radps / np.linalg.norm(omega_radps)
    s = math.sin(angle / 2.0)
    dw, dx, dy, dz = math.cos(angle / 2.0), axis[0] * s, axis[1] * s, axis[2] * s
    w, x, y, z = q_wxyz
    out = np.array([
        w * dw - x * dx - y * dy - z * dz,
        w * dx + x * dw + y * dz - z * dy,
        w * dy - x * dz + y * dw + z * dx,
        w * dz + x * dy - y * dx + z * dw,
    ])
    return out / np.linalg.norm(out)


def roll_pitch_yaw(R_world_base: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    pitch = -math.asin(max(-1.0, min(1.0, R_world_base[2, 0])))
    roll = math.atan2(R_world_base[2, 1], R_world_base[2, 2])
    yaw = math.atan2(R_world_base[1, 0], R_world_base[0, 0])
    return roll, pitch, yaw


def level_rotation(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """R_level_base = Ry(pitch) Rx(roll): base axes into the gravity-aligned, heading-aligned frame."""
    cr, sr, cp, sp = math.cos(roll_rad), math.sin(roll_rad), math.cos(pitch_rad), math.sin(pitch_rad)
    return np.array([
        [cp, sp * sr, sp * cr],
        [0.0, cr, -sr],
        [-sp, cp * sr, cp * cr],
    ])


class MahonyAttitude:
    """Attitude of the base (= imu frame on the A1) in the world, from gyro and accelerometer."""

    def __init__(self, kp: float, ki: float) -> None:
        self.kp = kp
        self.ki = ki
        self.q_world_base = np.array([1.0, 0.0, 0.0, 0.0])
        self.gyro_bias_radps = np.zeros(3)
        self.omega_radps = np.zeros(3)  # bias-corrected rate, base frame
        self._initialised = False

    def reset_from_accel(self, accel_mps2: np.ndarray, yaw_rad: float = 0.0) -> None:
        """Roll and pitch from the gravity direction at rest."""
        ax, ay, az = accel_mps2
        roll = math.atan2(ay, az)
        pitch = math.atan2(-ax, math.hypot(ay, az))
        cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        self.q_world_base = np.array([
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ])
        self._initialised = True

    def update(self, gyro_radps: np.ndarray, accel_mps2: np.ndarray, dt_s: float) -> None:
        if not self._initialised:
            self.reset_from_accel(accel_mps2)
        correction = np.zeros(3)
        norm = float(np.linalg.norm(accel_mps2))
        # Trust the accelerometer as a gravity sensor only near 1 g: during foot impacts the
        # specific force is mostly the body's own acceleration.
        if 0.5 * GRAVITY_MPS2 < norm < 1.5 * GRAVITY_MPS2:
            R = quat_to_matrix(self.q_world_base)
            up_pred = R[2, :]  # world z in base axes
            correction = np.cross(accel_mps2 / norm, up_pred)
            self.gyro_bias_radps -= self.ki * correction * dt_s
        self.omega_radps = gyro_radps - self.gyro_bias_radps
        self.q_world_base = quat_integrate(self.q_world_base, self.omega_radps + self.kp * correction, dt_s)


@dataclass(frozen=True)
class BodyState:
    """The controller's view of the base: estimates only."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    omega_base_radps: np.ndarray  # (3,)
    v_level_mps: np.ndarray  # (3,) base velocity in the level, heading-aligned frame
    height_m: float  # base above the stance feet
    R_level_base: np.ndarray  # (3, 3)


class LegImuEstimator:
    """Attitude (Mahony), velocity (IMU + stance-leg odometry) and height (stance legs)."""

    def __init__(self, mahony_kp: float, mahony_ki: float, velocity_time_constant_s: float,
                 nominal_height_m: float) -> None:
        self.attitude = MahonyAttitude(mahony_kp, mahony_ki)
        self.tau_s = velocity_time_constant_s
        self.v_level_mps = np.zeros(3)
        self.height_m = nominal_height_m
        self._last_imu_stamp_s: float | None = None
        self._accel_mps2 = np.array([0.0, 0.0, GRAVITY_MPS2])

    def reset_velocity(self) -> None:
        self.v_level_mps = np.zeros(3)

    def update_imu(self, stamp_s: float, gyro_radps: np.ndarray, accel_mps2: np.ndarray) -> None:
        if self._last_imu_stamp_s is not None and stamp_s <= self._last_imu_stamp_s:
            return  # the same sample again (IMU slower than the controller)
        dt = 0.005 if self._last_imu_stamp_s is None else min(stamp_s - self._last_imu_stamp_s, 0.05)
        self._last_imu_stamp_s = stamp_s
        self.attitude.update(gyro_radps, accel_mps2, dt)
        self._accel_mps2 = np.asarray(accel_mps2, dtype=float)

    def update(self, dt_s: float, q_rad: np.ndarray, qd_radps: np.ndarray,
               stance_weight: np.ndarray) -> BodyState:
        """Propagate with the last IMU sample, correct with legs whose weight is > 0."""
        R_wb = quat_to_matrix(self.attitude.q_world_base)
        roll, pitch, yaw = roll_pitch_yaw(R_wb)
        R_lb = level_rotation(roll, pitch)
        omega = self.attitude.omega_radps
        accel_level = R_lb @ self._accel_mps2
        accel_level[2] -= GRAVITY_MPS2
        self.v_level_mps = self.v_level_mps + accel_level * dt_s
        total = float(stance_weight.sum())
        if total > 0.0:
            q = q_rad.reshape(4, 3)
            qd = qd_radps.reshape(4, 3)
            p_feet = foot_positions_in_base(q)
            jac = leg_jacobians(q)
            v_feet_rel = np.einsum("lij,lj->li", jac, qd) + np.cross(omega, p_feet)
            v_base_leg = R_lb @ (-(stance_weight @ v_feet_rel) / total)
            # The toe is a ball: it rolls, so its centre moves over the ground at ω_calf × r.
            w_calf_y = omega[1] + float(stance_weight @ (qd[:, 1] + qd[:, 2])) / total
            w_calf_x = omega[0] + float(stance_weight @ qd[:, 0]) / total
            v_base_leg[0] += w_calf_y * FOOT_RADIUS_M
            v_base_leg[1] -= w_calf_x * FOOT_RADIUS_M
            alpha = min(1.0, dt_s / self.tau_s)
            self.v_level_mps = self.v_level_mps + alpha * (v_base_leg - self.v_level_mps)
            h_feet = -(p_feet @ R_lb[2, :])
            h_leg = float(stance_weight @ h_feet) / total
            self.height_m += min(1.0, dt_s / 0.02) * (h_leg - self.height_m)
        return BodyState(roll, pitch, yaw, omega, self.v_level_mps.copy(), self.height_m, R_lb)
