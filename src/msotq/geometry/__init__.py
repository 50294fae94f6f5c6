"""Small pure functions on SO(3)/SE(3) and point clouds shared by every stage."""

from msotq.geometry.se3 import (
    exp_so3,
    hat,
    inv_se3,
    log_so3,
    make_T,
    quat_wxyz_from_R,
    R_from_quat_xyzw,
    R_from_rpy,
    rpy_from_R,
    transform_points,
    yaw_from_R,
)
from msotq.geometry.voxel import voxel_downsample

__all__ = [
    "exp_so3", "hat", "inv_se3", "log_so3", "make_T", "quat_wxyz_from_R", "R_from_quat_xyzw",
    "R_from_rpy", "rpy_from_R", "transform_points", "voxel_downsample", "yaw_from_R",
]
