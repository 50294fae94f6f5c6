"""Thin pybullet adapter: encoders in, motor torques out, once per physics tick."""

from __future__ import annotations

import contextlib

import numpy as np
import pybullet as pb

from msotq.locomotion.controller import JointCommand, Locomotion
from msotq.sim.robots import RobotHandle
from msotq.types import ImuSample


class A1Driver:
    """Reads the 12 joint encoders, runs the controller, sends torques (`load_a1` has switched off
    the velocity motors); between controller ticks it plays the motor drivers' PD (`torques_at`)."""

    def __init__(self, client: int, handle: RobotHandle, controller: Locomotion) -> None:
        self.client = client
        self.handle = handle
        self.controller = controller
        self._joint_ids = list(handle.joint_ids)
        self.last_command: JointCommand | None = None
        # The controller runs at its own rate (≤ the physics rate); between its ticks the motors
        # close the last command's PD on fresh encoder readings, as the A1's motor drivers do.
        self._period_s = 1.0 / controller.cfg.control_rate_hz
        self._next_tick_s = -np.inf
        self._pending_imu: ImuSample | None = None
        # A zero-argument context manager factory around the controller's tick alone: the mission
        # times it apart from the encoder reads and torque writes (the simulator's I/O).
        self.controller_timer = contextlib.nullcontext

    def read_encoders(self) -> tuple[np.ndarray, np.ndarray]:
        states = pb.getJointStates(self.handle.body_id, self._joint_ids, physicsClientId=self.client)
        q = np.fromiter((s[0] for s in states), float, 12)
        qd = np.fromiter((s[1] for s in states), float, 12)
        return q, qd

    def controller_due(self, t_s: float) -> bool:
        """Does the controller run at this tick (else the motors' PD holds its last command)?"""
        return t_s + 1e-9 >= self._next_tick_s or self.last_command is None

    def apply(self, t_s: float, imu: ImuSample | None) -> JointCommand:
        """Call once per physics tick, before stepSimulation."""
        if imu is not None:
            self._pending_imu = imu
        if self.controller_due(t_s):
            # Drift-free schedule; after a gap (or at start) it restarts from now.
            nxt = self._next_tick_s + self._period_s
            self._next_tick_s = nxt if nxt > t_s else t_s + self._period_s
            q, qd = self.read_encoders()
            with self.controller_timer():
                cmd = self.controller.step(t_s, q, qd, self._pending_imu)
            self._pending_imu = None
            tau = cmd.torque_nm
        else:
            cmd = self.last_command
            tau = cmd.torques_at(*self.read_encoders())
        pb.setJointMotorControlArray(self.handle.body_id, self._joint_ids, pb.TORQUE_CONTROL,
                                     forces=tau.tolist(), physicsClientId=self.client)
        self.last_command = cmd
        return cmd
