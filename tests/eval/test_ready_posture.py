"""eval.ready_posture: the move-time score and its options."""

from __future__ import annotations

import pytest
import torch

from eval.ready_posture import ReadyConfig, move_times
from torchcatch.exceptions import ConfigError
from torchcatch.robot import IIWA_HOME, JointLimits, RobotChain


def test_move_times_are_zero_at_the_posture_and_fail_time_out_of_reach():
    chain = RobotChain.from_name("iiwa", "torchcatch_hand")
    limits = JointLimits(velocity_preset="lwr4")
    q0 = torch.tensor(IIWA_HOME, dtype=torch.float64)
    p, R = chain.fk(q0[None])
    P = torch.cat([p, p + torch.tensor([[3.0, 0.0, 0.0]], dtype=torch.float64)])  # the second: 3 m further
    t = move_times(chain, limits, q0, P, torch.cat([R, R]), ReadyConfig(fail_time=2.0, ik_iters=100))
    assert float(t[0]) < 1e-3
    assert float(t[1]) == 2.0


def test_bad_options_name_the_key():
    with pytest.raises(ConfigError, match="key 'throws': expected an int >= 1"):
        ReadyConfig(throws=0)
    with pytest.raises(ConfigError, match="key 'radius': expected a positive number"):
        ReadyConfig(radius=0.0)
