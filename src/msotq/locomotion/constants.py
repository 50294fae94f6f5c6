"""The A1's joint poses and limits, and the trot controller's fixed timings.

Both trot backends (`controller.Locomotion` and `core_controller.CoreLocomotion`) read these.
"""

from __future__ import annotations

import numpy as np

STAND_POSE_RAD = np.tile([0.0, 0.8, -1.6], 4)
CROUCH_POSE_RAD = np.tile([0.0, 1.2, -2.5], 4)  # feet under the hips, trunk about 0.15 m up
TORQUE_LIMIT_NM = np.tile([20.0, 55.0, 55.0], 4)
JOINT_LOWER_RAD = np.tile([-0.802851455917, -1.0471975512, -2.69653369433], 4)
JOINT_UPPER_RAD = np.tile([0.802851455917, 4.18879020479, -0.916297857297], 4)
# The same limits as plain-float tuples, for the per-leg hot path.
JOINT_LOWER_RAD_T = tuple(float(v) for v in JOINT_LOWER_RAD)
JOINT_UPPER_RAD_T = tuple(float(v) for v in JOINT_UPPER_RAD)
TORQUE_LIMIT_NM_T = tuple(float(v) for v in TORQUE_LIMIT_NM)
STAND_UP_RATE_MPS = 0.25  # feet-to-trunk height change while standing up
SETTLE_S = 0.5  # standing time after a stand-up (and by default at start-up) before the trot
