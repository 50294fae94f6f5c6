"""msotq.locomotion: the A1's trot gait, leg kinematics, joint PD and state estimator.

`make_locomotion` builds the controller (`VelocityCommand`s in, joint torques out); `A1Driver` runs it
on a pybullet A1.
"""

from msotq.locomotion.controller import (
    CommandStats,
    JointCommand,
    Locomotion,
    LocomotionEvent,
    Mode,
)
from msotq.locomotion.driver import A1Driver
from msotq.locomotion.factory import make_locomotion

__all__ = ["A1Driver", "CommandStats", "JointCommand", "Locomotion", "LocomotionEvent", "Mode", "make_locomotion"]
