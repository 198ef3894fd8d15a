"""Catching: the catch planner (paper, section II-B3) and the replanning policy of the online loop."""

from torchcatch.catching.planner import (
    POSE_RULES,
    CatchPlanner,
    OrientationResult,
    PlannerConfig,
    PlanResult,
    PoseFigures,
    RawMixture,
    Reachability,
    joint_gradient,
    joint_log_prob,
    product_mixture,
    project_palm,
    transform_pose_mixture,
)
from torchcatch.catching.replanning import ReplanConfig, ReplanningPolicy, should_replan

__all__ = [
    "CatchPlanner",
    "PlannerConfig",
    "PlanResult",
    "OrientationResult",
    "PoseFigures",
    "POSE_RULES",
    "Reachability",
    "RawMixture",
    "transform_pose_mixture",
    "product_mixture",
    "joint_log_prob",
    "joint_gradient",
    "project_palm",
    "ReplanConfig",
    "ReplanningPolicy",
    "should_replan",
]
