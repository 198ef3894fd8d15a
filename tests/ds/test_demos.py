"""Catching-motion demonstrations: start at home, end at the target, velocities, joint speed limits, files."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchcatch.ds.demos import (
    ReachDemoConfig,
    ReachDemos,
    axis_angle_rate,
    finger_demonstrations,
    minimum_jerk,
    reach_demonstrations,
)
from torchcatch.exceptions import ConfigError, DataError
from torchcatch.geometry import axis_angle_to_matrix, matrix_to_axis_angle
from torchcatch.robot import IIWA_HOME, JointLimits, RobotChain

torch.set_num_threads(1)

# Short reaches keep the fixture at a few seconds; the generation is the same as the stage's.
TINY = {
    "n_demos": 3,
    "n_candidates": 30,
    "duration": (0.2, 0.3),
    "settle": 0.1,
    "rate": 125.0,
    "source": "sample",
    "seed": 3,
}


@pytest.fixture(scope="module")
def chain() -> RobotChain:
    return RobotChain.from_name("iiwa", "torchcatch_hand")


@pytest.fixture(scope="module")
def demos(chain) -> ReachDemos:
    return reach_demonstrations(ReachDemoConfig(**TINY), chain)


def test_demos_start_at_the_home_palm_pose(demos, chain):
    p_home, R_home = chain.fk(torch.tensor([IIWA_HOME], dtype=torch.float64))
    assert len(demos) == 3
    for i in range(len(demos)):
        torch.testing.assert_close(demos.q[i][0], torch.tensor(IIWA_HOME, dtype=torch.float64))
        torch.testing.assert_close(demos.p[i][0], p_home[0])
        torch.testing.assert_close(demos.x_pos[i][0], p_home[0] - demos.target_p[i])
        rel = matrix_to_axis_angle(demos.target_R[i].T @ R_home[0])
        torch.testing.assert_close(demos.x_ori[i][0], rel)
        assert demos.x_pos[i][0].norm() > 0.05  # a real reach, not a target at the start


def test_demos_end_at_the_target_with_the_attractor_at_the_origin(demos, chain):
    for i in range(len(demos)):
        assert demos.x_pos[i][-1].norm() < 2e-3
        assert demos.x_ori[i][-1].norm() < 1e-2
        assert demos.v_pos[i][-1].norm() < 1e-2
        # The recorded pose is the arm's: FK of the recorded joints.
        p, R = chain.fk(demos.q[i][-1:])
        torch.testing.assert_close(p[0] - demos.target_p[i], demos.x_pos[i][-1])


def test_targets_lie_in_the_box_and_face_the_thrower(demos):
    cfg = ReachDemoConfig(**TINY)
    p, normal = demos.target_p, demos.target_R[:, :, 0]
    assert (p >= torch.tensor(cfg.box_min, dtype=p.dtype)).all() and (
        p <= torch.tensor(cfg.box_max, dtype=p.dtype)
    ).all()
    assert (normal[:, 2] >= 0).all()  # not facing the ground
    assert (-normal[:, 0] >= math.cos(math.radians(cfg.facing_cone_deg))).all()
    eye = torch.eye(3, dtype=p.dtype).expand(p.shape[0], 3, 3)
    torch.testing.assert_close(demos.target_R.transpose(-1, -2) @ demos.target_R, eye)


@pytest.mark.parametrize("state", ["pos", "ori"])
def test_velocities_match_finite_differences_of_the_states(demos, state):
    dt = 1.0 / demos.rate
    for i in range(len(demos)):
        x, v = getattr(demos, f"x_{state}")[i], getattr(demos, f"v_{state}")[i]
        fd = (x[2:] - x[:-2]) / (2 * dt)
        err = (fd - v[1:-1]).norm(dim=-1).max()
        assert err < 2e-2 * v.norm(dim=-1).max(), (i, float(err))


def test_joint_velocity_limits_are_respected(demos):
    vmax = JointLimits().velocity_tensor()
    for q in demos.q:
        speed = (q[1:] - q[:-1]).abs() * demos.rate
        assert (speed <= vmax * (1 + 1e-9)).all()
    # Short references ask for more than the limits: the executed reaches are stretched, not faster.
    assert (demos.reach_time >= demos.duration - 1e-9).all()


def test_the_reference_is_a_minimum_jerk_profile():
    tau = torch.linspace(0, 1, 101, dtype=torch.float64)
    s, s_dot = minimum_jerk(tau)
    assert s[0] == 0 and s[-1] == 1 and s_dot[0] == 0 and s_dot[-1] == 0
    assert (s[1:] >= s[:-1]).all()
    assert s_dot.max() == pytest.approx(1.875)  # peak rate at mid-course
    torch.testing.assert_close((s[2:] - s[:-2]) / 0.02, s_dot[1:-1], atol=1e-3, rtol=0)


@pytest.mark.parametrize("angle", [1e-6, 0.3, 2.5])
def test_axis_angle_rate_matches_finite_differences(angle):
    gen = torch.Generator().manual_seed(0)
    axis = torch.randn(3, generator=gen, dtype=torch.float64)
    x = angle * axis / axis.norm()
    omega = torch.randn(3, generator=gen, dtype=torch.float64)
    h = 1e-6
    R = axis_angle_to_matrix(x)
    x_next = matrix_to_axis_angle(R @ axis_angle_to_matrix(h * omega))
    x_prev = matrix_to_axis_angle(R @ axis_angle_to_matrix(-h * omega))
    torch.testing.assert_close(axis_angle_rate(x, omega), (x_next - x_prev) / (2 * h), atol=1e-6, rtol=1e-6)


def test_finger_demonstrations_close_as_the_hand_nears(demos):
    hf = finger_demonstrations(demos, finger_open=1.0, closing_distance=0.1)
    dt = 1.0 / demos.rate
    for h, f, fd in zip(hf.hand, hf.fingers, hf.fingers_dot, strict=True):
        assert f[0, 0] > 0.6 and f[-1, 0].abs() < 1e-3  # open at the start, closed at the target
        fd_num = (f[2:] - f[:-2]) / (2 * dt)
        assert (fd_num - fd[1:-1]).abs().max() < 2e-2 * fd.abs().max()
        far = h.norm(dim=-1) > 0.25
        assert (f[far, 0] > 0.99).all()  # still open far from the target


def test_file_round_trip_and_bad_files(demos, tmp_path):
    path = demos.save(tmp_path / "d.npz", {"n_demos": 3})
    back, made_with = ReachDemos.load(path)
    assert made_with == {"n_demos": 3} and back.source == demos.source
    for a, b in zip(back.x_ori, demos.x_ori, strict=True):
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(back.target_R, demos.target_R)
    with pytest.raises(DataError, match="demonstration file not found"):
        ReachDemos.load(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", meta=np.array('{"kind": "grasps", "format_version": 1}'))
    with pytest.raises(DataError, match="kind 'grasps'.*expected 'reach_demos'"):
        ReachDemos.load(tmp_path / "other.npz")


def test_subsample_keeps_the_last_sample(demos):
    sub = demos.subsample(7)
    for a, b in zip(sub.x_pos, demos.x_pos, strict=True):
        torch.testing.assert_close(a[0], b[0])
        torch.testing.assert_close(a[-1], b[-1])
        assert a.shape[0] == math.ceil(b.shape[0] / 7) + ((b.shape[0] - 1) % 7 != 0)


def test_config_errors():
    with pytest.raises(ConfigError, match="'n_candidates' \\(2\\) must be >= 'n_demos' \\(3\\)"):
        ReachDemoConfig(n_demos=3, n_candidates=2)
    with pytest.raises(ConfigError, match="need box_min < box_max"):
        ReachDemoConfig(box_min=(0.0, 0.0, 0.0), box_max=(1.0, -1.0, 1.0))
    with pytest.raises(ConfigError, match="'duration' must be"):
        ReachDemoConfig(duration=(0.8, 0.4))
    with pytest.raises(ConfigError, match="'facing_cone_deg' must be in \\[0, 180\\]"):
        ReachDemoConfig(facing_cone_deg=200.0)


def test_too_few_poses_is_an_error(chain):
    # A box below the table height leaves no candidate.
    cfg = ReachDemoConfig(
        n_demos=2,
        n_candidates=10,
        max_draws=50,
        box_min=(-0.9, -0.4, 0.0),
        box_max=(-0.2, 0.4, 0.05),
        source="sample",
    )
    with pytest.raises(DataError, match="only 0 of 50 drawn candidate poses"):
        reach_demonstrations(cfg, chain)
