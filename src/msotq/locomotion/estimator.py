"""Body state from the A1's own IMU and joint encoders: attitude by a Mahony filter (yaw gyro-only),
velocity and height from the stance legs (the base moves at −(J q̇ + ω × p_foot)), IMU in between.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from msotq.locomotion.kinematics import leg_fk_jacobian

GRAVITY_MPS2 = 9.81
FOOT_RADIUS_M = 0.02  # collision sphere of the A1's toe in a1.urdf


def quat_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = q_wxyz
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def roll_pitch_yaw(R_world_base: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    pitch = -math.asin(max(-1.0, min(1.0, R_world_base[2, 0])))
    roll = math.atan2(R_world_base[2, 1], R_world_base[2, 2])
    yaw = math.atan2(R_world_base[1, 0], R_world_base[0, 0])
    return roll, pitch, yaw


class MahonyAttitude:
    """Attitude of the base (= imu frame on the A1) in the world, from gyro and accelerometer;
    plain floats inside, since it runs inside the control tick."""

    def __init__(self, kp: float, ki: float) -> None:
        self.kp = kp
        self.ki = ki
        self._q = (1.0, 0.0, 0.0, 0.0)  # w, x, y, z
        self._bias = [0.0, 0.0, 0.0]
        self.omega = (0.0, 0.0, 0.0)  # bias-corrected rate, base frame
        self._initialised = False

    @property
    def q_world_base(self) -> np.ndarray:
        return np.array(self._q)

    @property
    def gyro_bias_radps(self) -> np.ndarray:
        return np.array(self._bias)

    @property
    def omega_radps(self) -> np.ndarray:
        return np.array(self.omega)

    def reset_from_accel(self, accel_mps2, yaw_rad: float = 0.0) -> None:
        """Roll and pitch from the gravity direction at rest."""
        ax, ay, az = (float(a) for a in accel_mps2)
        roll = math.atan2(ay, az)
        pitch = math.atan2(-ax, math.hypot(ay, az))
        cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        self._q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                   cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
        self._initialised = True

    def update(self, gyro_radps, accel_mps2, dt_s: float) -> None:
        if not self._initialised:
            self.reset_from_accel(accel_mps2)
        gx, gy, gz = (float(v) for v in gyro_radps)
        ax, ay, az = (float(v) for v in accel_mps2)
        w, x, y, z = self._q
        ex = ey = ez = 0.0
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        # Trust the accelerometer as a gravity sensor only near 1 g: during foot impacts the
        # specific force is mostly the body's own acceleration.
        if 0.5 * GRAVITY_MPS2 < norm < 1.5 * GRAVITY_MPS2:
            ax, ay, az = ax / norm, ay / norm, az / norm
            # World z in base axes (third row of R_world_base).
            ux, uy, uz = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
            ex, ey, ez = ay * uz - az * uy, az * ux - ax * uz, ax * uy - ay * ux
            b = self._bias
            b[0] -= self.ki * ex * dt_s
            b[1] -= self.ki * ey * dt_s
            b[2] -= self.ki * ez * dt_s
        b = self._bias
        self.omega = (gx - b[0], gy - b[1], gz - b[2])
        self._q = _quat_step(self._q, self.omega[0] + self.kp * ex, self.omega[1] + self.kp * ey,
                             self.omega[2] + self.kp * ez, dt_s)


def _quat_step(q: tuple[float, float, float, float], wx: float, wy: float, wz: float,
               dt_s: float) -> tuple[float, float, float, float]:
    rate = math.sqrt(wx * wx + wy * wy + wz * wz)
    angle = rate * dt_s
    if angle < 1e-12:
        return q
    s = math.sin(angle / 2.0) / rate
    dw, dx, dy, dz = math.cos(angle / 2.0), wx * s, wy * s, wz * s
    w, x, y, z = q
    o = (w * dw - x * dx - y * dy - z * dz, w * dx + x * dw + y * dz - z * dy,
         w * dy - x * dz + y * dw + z * dx, w * dz + x * dy - y * dx + z * dw)
    n = math.sqrt(o[0] * o[0] + o[1] * o[1] + o[2] * o[2] + o[3] * o[3])
    return (o[0] / n, o[1] / n, o[2] / n, o[3] / n)


@dataclass(slots=True)
class BodyState:
    """The controller's view of the base: estimates only, plain floats and tuples. Not frozen: a
    frozen dataclass's __init__ costs microseconds a control tick notices; the controller only reads it."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    omega_base_radps: tuple[float, float, float]
    v_level_mps: tuple[float, float, float]  # base velocity in the level, heading-aligned frame
    height_m: float  # base above the stance feet
    R_level_base: tuple[tuple[float, float, float], ...]  # rows
    feet_base_m: tuple[tuple[float, float, float], ...]  # (4) from the encoders
    jacobians: tuple  # (4) 3×3 leg Jacobians at the measured joint angles


class LegImuEstimator:
    """Attitude (Mahony), velocity (IMU + stance-leg odometry) and height (stance legs)."""

    def __init__(self, mahony_kp: float, mahony_ki: float, velocity_time_constant_s: float,
                 nominal_height_m: float) -> None:
        self.attitude = MahonyAttitude(mahony_kp, mahony_ki)
        self.tau_s = velocity_time_constant_s
        self._v = [0.0, 0.0, 0.0]
        self.height_m = nominal_height_m
        self._last_imu_stamp_s: float | None = None
        self._accel = (0.0, 0.0, GRAVITY_MPS2)

    @property
    def v_level_mps(self) -> np.ndarray:
        return np.array(self._v)

    def reset_velocity(self) -> None:
        self._v = [0.0, 0.0, 0.0]

    def update_imu(self, stamp_s: float, gyro_radps, accel_mps2) -> None:
        if self._last_imu_stamp_s is not None and stamp_s <= self._last_imu_stamp_s:
            return  # the same sample again (IMU slower than the controller)
        dt = 0.005 if self._last_imu_stamp_s is None else min(stamp_s - self._last_imu_stamp_s, 0.05)
        self._last_imu_stamp_s = stamp_s
        gyro = np.asarray(gyro_radps, dtype=float).tolist()
        accel = np.asarray(accel_mps2, dtype=float).tolist()
        self.attitude.update(gyro, accel, dt)
        self._accel = tuple(accel)

    def update(self, dt_s: float, q: list[float], qd: list[float], stance_weight: list[float]) -> BodyState:
        """Propagate with the last IMU sample, correct with legs whose weight is > 0."""
        w, x, y, z = self.attitude._q
        r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        r00, r10 = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z)
        pitch = -math.asin(max(-1.0, min(1.0, r20)))
        roll = math.atan2(r21, r22)
        yaw = math.atan2(r10, r00)
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        R = ((cp, sp * sr, sp * cr), (0.0, cr, -sr), (-sp, cp * sr, cp * cr))  # Ry(pitch) Rx(roll)
        ox, oy, oz = self.attitude.omega
        ax, ay, az = self._accel
        v = self._v
        for i in range(3):
            Ri = R[i]
            v[i] += (Ri[0] * ax + Ri[1] * ay + Ri[2] * az - (GRAVITY_MPS2 if i == 2 else 0.0)) * dt_s
        feet = []
        jacs = []
        total = 0.0
        vb = [0.0, 0.0, 0.0]
        hz = 0.0
        wcx = wcy = 0.0
        for leg in range(4):
            k = 3 * leg
            p, jac = leg_fk_jacobian(leg, q[k], q[k + 1], q[k + 2])
            feet.append(p)
            jacs.append(jac)
            wgt = stance_weight[leg]
            if wgt <= 0.0:
                continue
            d1, d2, d3 = qd[k], qd[k + 1], qd[k + 2]
            # Foot velocity relative to the base: J q̇ + ω × p.
            for i in range(3):
                Ji = jac[i]
                vb[i] -= wgt * (Ji[0] * d1 + Ji[1] * d2 + Ji[2] * d3)
            vb[0] -= wgt * (oy * p[2] - oz * p[1])
            vb[1] -= wgt * (oz * p[0] - ox * p[2])
            vb[2] -= wgt * (ox * p[1] - oy * p[0])
            hz -= wgt * (R[2][0] * p[0] + R[2][1] * p[1] + R[2][2] * p[2])
            wcx += wgt * d1
            wcy += wgt * (d2 + d3)
            total += wgt
        if total > 0.0:
            vl = [(R[i][0] * vb[0] + R[i][1] * vb[1] + R[i][2] * vb[2]) / total for i in range(3)]
            # The toe is a ball: it rolls, so its centre moves over the ground at ω_calf × r.
            vl[0] += (oy + wcy / total) * FOOT_RADIUS_M
            vl[1] -= (ox + wcx / total) * FOOT_RADIUS_M
            alpha = min(1.0, dt_s / self.tau_s)
            for i in range(3):
                v[i] += alpha * (vl[i] - v[i])
            self.height_m += min(1.0, dt_s / 0.02) * (hz / total - self.height_m)
        return BodyState(roll, pitch, yaw, (ox, oy, oz), (v[0], v[1], v[2]), self.height_m, R,
                         tuple(feet), tuple(jacs))
