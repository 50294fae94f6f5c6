"""Loading the Unitree A1 (12 joints FR, FL, RR, RL × hip, thigh, calf; reset to the standing pose,
since all-zero joint angles flip it) and the Husky target from pybullet_data.
"""

from __future__ import annotations

from dataclasses import dataclass

import hashlib
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pybullet as pb
import pybullet_data

A1_URDF = "a1/a1.urdf"
HUSKY_URDF = "husky/husky.urdf"
HUMANOID_URDF = "humanoid/humanoid.urdf"  # y up, x forward, z right
HUMANOID_HEIGHT = 6.476  # its standing height in URDF units (from the links' bounding boxes)
HUMANOID_FOOT_DEPTH = 3.526  # how far its soles lie below its base, in URDF units
# The joints a pedestrian's gait sets, in this order, all revolute about the humanoid's lateral axis in
# the walker (walker_urdf); the spherical chest, neck and ankles become fixed there.
PEDESTRIAN_SWING_JOINTS = ("right_hip", "left_hip", "right_knee", "left_knee",
                           "right_shoulder", "left_shoulder", "right_elbow", "left_elbow")
_WALKER_FIXED_JOINTS = ("chest", "neck", "right_ankle", "left_ankle")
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
ACTOR_GROUP = 0x20  # pedestrians: they touch the A1, the Huskies and each other, not the world
DEFAULT_GROUP = 0x1  # Bullet's default group, the one a ray test carries: a body's mask must take it in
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


@dataclass(frozen=True)
class Pedestrian:
    """A loaded walker: its body, the joints its gait sets (PEDESTRIAN_SWING_JOINTS order) and the
    height of its base above the floor when it stands."""

    body_id: int
    swing_joint_ids: tuple[int, ...]
    base_height_m: float


def walker_urdf() -> Path:
    """PyBullet's humanoid with its hips and shoulders made revolute about the lateral axis and its chest,
    neck and ankles fixed (8 degrees of freedom instead of 28: a sixth of the physics cost), cached."""
    # The shipped file ends in a NUL byte, which an XML parser refuses.
    root = ET.fromstring((Path(pybullet_data.getDataPath()) / HUMANOID_URDF).read_text().rstrip("\x00\r\n"))
    for joint in root.iter("joint"):
        name = joint.get("name")
        if name in _WALKER_FIXED_JOINTS:
            joint.set("type", "fixed")
        elif name in PEDESTRIAN_SWING_JOINTS and joint.get("type") == "spherical":
            joint.set("type", "revolute")
            ET.SubElement(joint, "axis", xyz="0 0 1")
            ET.SubElement(joint, "limit", effort="1000.0", lower="-3.14", upper="3.14", velocity="0.5")
    text = ET.tostring(root, encoding="unicode")
    path = Path(tempfile.gettempdir()) / f"msotq_walker_{hashlib.sha1(text.encode()).hexdigest()[:12]}.urdf"
    if not path.exists():
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(text)
        tmp.replace(path)  # atomic: parallel simulations may write it at once
    return path


def load_pedestrian(client: int, xy_m: tuple[float, float], yaw_rad: float, height_m: float,
                    rgb: tuple[float, float, float], floor_id: int | None = None) -> Pedestrian:
    """The walker scaled to `height_m`, standing z up at (x, y) facing `yaw_rad`, in one colour; a fixed
    base with its motors off and no contact with `floor_id`, for it is posed every tick, not simulated."""
    scale = height_m / HUMANOID_HEIGHT
    base_z = HUMANOID_FOOT_DEPTH * scale
    q = pb.getQuaternionFromEuler([np.pi / 2, 0.0, yaw_rad])
    body = pb.loadURDF(str(walker_urdf()), [xy_m[0], xy_m[1], base_z], q, globalScaling=scale, useFixedBase=True,
                       physicsClientId=client)
    n = pb.getNumJoints(body, physicsClientId=client)
    names = {pb.getJointInfo(body, j, physicsClientId=client)[1].decode(): j for j in range(n)}
    swing = [names[k] for k in PEDESTRIAN_SWING_JOINTS]
    pb.setJointMotorControlArray(body, swing, pb.VELOCITY_CONTROL, forces=[0.0] * len(swing), physicsClientId=client)
    for link in range(-1, n):
        pb.setCollisionFilterGroupMask(body, link, ACTOR_GROUP, DEFAULT_GROUP | ROBOT_GROUP | TARGET_GROUP | ACTOR_GROUP,
                                       physicsClientId=client)
        if floor_id is not None:
            pb.setCollisionFilterPair(body, floor_id, link, -1, 0, physicsClientId=client)
        pb.changeVisualShape(body, link, rgbaColor=[*rgb, 1.0], physicsClientId=client)
    return Pedestrian(body, tuple(swing), base_z)
