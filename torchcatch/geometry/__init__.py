"""Geometry: quaternions (w, x, y, z), rotation matrices, scaled axis-angle, and the 9-D pose vector.

All functions are batched over leading dimensions, differentiable, and work in float32 and float64.
"""

from torchcatch.geometry.pose import gram_schmidt, orthonormalize_pose9, pose9_from_pR, pose9_to_pR
from torchcatch.geometry.rotations import (
    angular_velocity_to_quat_rate,
    axis_angle_to_matrix,
    axis_angle_to_quat,
    matrix_to_axis_angle,
    matrix_to_quat,
    quat_angle_between,
    quat_conj,
    quat_continuity,
    quat_exp,
    quat_log,
    quat_mul,
    quat_normalize,
    quat_rate_to_angular_velocity,
    quat_slerp,
    quat_to_axis_angle,
    quat_to_matrix,
    rotation_angle_between,
)

__all__ = [
    "quat_mul",
    "quat_conj",
    "quat_normalize",
    "quat_to_matrix",
    "matrix_to_quat",
    "axis_angle_to_quat",
    "quat_to_axis_angle",
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "quat_exp",
    "quat_log",
    "quat_slerp",
    "quat_continuity",
    "gram_schmidt",
    "pose9_from_pR",
    "pose9_to_pR",
    "orthonormalize_pose9",
    "quat_rate_to_angular_velocity",
    "angular_velocity_to_quat_rate",
    "quat_angle_between",
    "rotation_angle_between",
]
