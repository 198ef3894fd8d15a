import math

import pytest
import torch

from torchcatch import config
from torchcatch.exceptions import ConfigError, UnknownNameError
from torchcatch.robot.chain import RobotChain, RobotConfig
from torchcatch.robot.limits import IIWA_MODEL_RANGE, VELOCITY_PRESETS, JointLimits


@pytest.fixture(scope="module")
def chain() -> RobotChain:
    return RobotChain.from_name(hand="bare")


def test_default_limits_lie_strictly_inside_model_range(chain):
    lim = JointLimits()
    chain.check_limits(lim)
    lower, upper = lim.tensors()
    assert torch.all(lower > chain.model_lower) and torch.all(upper < chain.model_upper)
    # The hard-coded model range is the one MuJoCo compiles from robosuite's robot.xml.
    assert torch.allclose(
        chain.model_lower, torch.tensor(IIWA_MODEL_RANGE[0], dtype=torch.float64), atol=1e-6
    )
    assert torch.allclose(
        chain.model_upper, torch.tensor(IIWA_MODEL_RANGE[1], dtype=torch.float64), atol=1e-6
    )


def test_velocity_presets_in_rad_s():
    lwr = JointLimits().velocity_rad_s
    assert lwr[:4] == pytest.approx([math.radians(112.5)] * 4)
    assert lwr[4:] == pytest.approx([math.pi] * 3)
    iiwa14 = JointLimits.preset("lbr_iiwa14").velocity_tensor()
    assert torch.allclose(
        iiwa14, torch.deg2rad(torch.tensor(VELOCITY_PRESETS["lbr_iiwa14"], dtype=torch.float64))
    )
    assert torch.all(iiwa14 < JointLimits().velocity_tensor())  # the iiwa 14 is slower on every joint
    custom = JointLimits(velocity=[1.0] * 7)
    assert custom.velocity_rad_s == [1.0] * 7


def test_limit_outside_model_range_names_joint_value_and_range(chain):
    upper = JointLimits().upper
    upper[3] = 2.2
    with pytest.raises(
        ConfigError,
        match=r"joint 'joint_4': upper limit 2\.20000 rad is outside the model's range "
        r"\[-2\.09440, 2\.09440\] rad",
    ):
        chain.check_limits(JointLimits(upper=upper))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"lower": [0.0] * 6}, "'lower' needs 7 values"),
        ({"lower": [0.5] * 7, "upper": [0.1] * 7}, "joint 1 lower limit 0.5 must be below upper limit 0.1"),
        ({"velocity": [1.0] * 6 + [-1.0]}, "'velocity' must be positive"),
        ({"acceleration": [float("nan")] * 7}, "'acceleration' must be finite"),
    ],
)
def test_bad_limits_are_refused(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        JointLimits(**kwargs)


def test_unknown_preset_lists_known():
    with pytest.raises(UnknownNameError, match="unknown velocity preset 'lwr5'; known: lbr_iiwa14, lwr4"):
        JointLimits.preset("lwr5")
    with pytest.raises(ConfigError, match="unknown choice 'lwr5'; valid choices: 'lwr4', 'lbr_iiwa14'"):
        config.from_dict(JointLimits, {"velocity_preset": "lwr5"})


def test_yaml_config_matches_defaults_and_model():
    cfg = config.load(RobotConfig, "configs/robot/iiwa.yaml")
    assert cfg.limits == JointLimits()
    assert cfg.hand == "torchcatch_hand"
    with pytest.raises(ConfigError, match="unknown key 'limits.velocty'"):
        config.load(RobotConfig, "configs/robot/iiwa.yaml", {"limits.velocty": [1.0] * 7})


def test_robot_config_rejects_home_outside_limits():
    with pytest.raises(ConfigError, match="home of joint 2 is 2.05 rad, outside the limits"):
        RobotConfig(home=[0.0, 2.05, 0.0, 0.0, 0.0, 0.0, 0.0])
