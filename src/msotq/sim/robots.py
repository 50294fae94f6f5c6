"""Loading the Unitree A1 (12 joints FR, FL, RR, RL × hip, thigh, calf; reset to the standing pose,
since all-zero joint angles flip it) and the Husky target from pybullet_data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb
import pybullet_data

A1_URDF = "a1/a1.urdf"
HUSKY_URDF = "husky/husky.urdf"
A1_JOINT_IDS = (1, 3, 4, 6, 8, 9, 11, 13, 14, 16, 18, 19)
A1_FOOT_LINK_IDS = (5, 10, 15, 20)
A1_IMU_LINK_ID = 0
A1_STAND_POSE_RAD = np.tile([0.0, 0.8, -1.6], 4)
A1_TORQUE_LIMIT_NM = np.tile([20.0, 55.0, 55.0], 4)
A1_JOINT_LOWER_RAD = np.tile([-0.802851455917, -1.0471975512, -2.69653369433], 4)
A1_JOINT_UPPER_RAD = np.tile([0.802851455917, 4.18879020479, -0.916297857297], 4)
A1_STAND_HEIGHT_M = 0.30

# Collision groups beside Bullet's defaults (dynamic 0x1, static 0x2): the A1's sensor rays
# (SENSOR_RAY_MASK) leave out the A1's own links and still hit the world and the target.
ROBOT_GROUP = 0x8
TARGET_GROUP = 0x10
ALL_GROUPS = 0xFFFF
SENSOR_RAY_MASK = ALL_GROUPS & ~ROBOT_GROUP


@dataclass(frozen=True)
class RobotHandle:
    client: int
    body_id: int
    joint_ids: tuple[int, ...]
    foot_link_ids: tuple[int, ...]


def _add_data_path(client: int) -> None:
    pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)


def load_a1(client: int, xy_m: tuple[float, float] = (0.0, 0.0), yaw_rad: float = 0.0) -> RobotHandle:
    """Load the A1 standing at (x, y) with the given yaw; default velocity motors switched off."""
    _add_data_path(client)
    q = pb.getQuaternionFromEuler([0.0, 0.0, yaw_rad])
    body = pb.loadURDF(A1_URDF, [xy_m[0], xy_m[1], A1_STAND_HEIGHT_M + 0.02], q,
                       flags=pb.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS, physicsClientId=client)
    for jid, angle in zip(A1_JOINT_IDS, A1_STAND_POSE_RAD):
        pb.resetJointState(body, jid, float(angle), 0.0, physicsClientId=client)
    # Switch off the default velocity motors so that torque control is what moves the legs.
    pb.setJointMotorControlArray(body, list(A1_JOINT_IDS), pb.VELOCITY_CONTROL,
                                 forces=[0.0] * len(A1_JOINT_IDS), physicsClientId=client)
    for link in range(-1, pb.getNumJoints(body, physicsClientId=client)):
        pb.setCollisionFilterGroupMask(body, link, ROBOT_GROUP, ALL_GROUPS,
                                       physicsClientId=client)
    return RobotHandle(client, body, A1_JOINT_IDS, A1_FOOT_LINK_IDS)


def load_husky(client: int, xy_m: tuple[float, float], yaw_rad: float = 0.0) -> RobotHandle:
    _add_data_path(client)
    q = pb.getQuaternionFromEuler([0.0, 0.0, yaw_rad])
    body = pb.loadURDF(HUSKY_URDF, [xy_m[0], xy_m[1], 0.15], q, physicsClientId=client)
    for link in range(-1, pb.getNumJoints(body, physicsClientId=client)):
        pb.setCollisionFilterGroupMask(body, link, TARGET_GROUP, ALL_GROUPS,
                                       physicsClientId=client)
    wheels = tuple(j for j in range(pb.getNumJoints(body, physicsClientId=client))
                   if b"wheel" in pb.getJointInfo(body, j, physicsClientId=client)[1])
    return RobotHandle(client, body, wheels, ())
