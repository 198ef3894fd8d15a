"""Robot kinematics: chain and FK from the simulator's MJCF, DLS IK, joint limits, joint filter."""

from torchcatch.robot.chain import RobotChain, RobotConfig, sample_joint_grid, sample_joint_uniform
from torchcatch.robot.filters import CriticallyDampedFilter
from torchcatch.robot.ik import DLSIK, IKConfig, IKInfo
from torchcatch.robot.limits import IIWA_HOME, VELOCITY_PRESETS, JointLimits

__all__ = [
    "RobotChain",
    "RobotConfig",
    "sample_joint_grid",
    "sample_joint_uniform",
    "CriticallyDampedFilter",
    "DLSIK",
    "IKConfig",
    "IKInfo",
    "IIWA_HOME",
    "VELOCITY_PRESETS",
    "JointLimits",
]
