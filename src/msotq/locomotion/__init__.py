"""msotq.locomotion: the A1's trot gait, leg kinematics, joint PD and state estimator.

`Locomotion` turns `VelocityCommand`s into joint torques from encoders and the IMU;
`A1Driver` connects it to a pybullet A1 (see docs/architecture.md, Locomotion).
"""

from msotq.locomotion.controller import (
    CommandStats,
    JointCommand,
    Locomotion,
    LocomotionController,
    LocomotionEvent,
    Mode,
)
from msotq.locomotion.driver import A1Driver

__all__ = ["A1Driver", "CommandStats", "JointCommand", "Locomotion", "LocomotionController",
           "LocomotionEvent", "Mode"]
