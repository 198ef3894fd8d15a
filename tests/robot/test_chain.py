import re

import pytest
import torch

from torchcatch.exceptions import ConfigError, DataError, ShapeError, UnknownNameError
from torchcatch.geometry import axis_angle_to_matrix, matrix_to_axis_angle
from torchcatch.robot.chain import (
    RobotChain,
    bare_iiwa_mjcf,
    model_digest,
    sample_joint_grid,
    sample_joint_uniform,
)
from torchcatch.robot.limits import JointLimits


@pytest.fixture(scope="module")
def chain() -> RobotChain:
    return RobotChain.from_name(hand="bare")


def _random_q(n: int, seed: int, dtype=torch.float64) -> torch.Tensor:
    return next(sample_joint_uniform(JointLimits(), n, torch.Generator().manual_seed(seed), dtype=dtype))


def test_fk_matches_mujoco_float64(chain):
    q = _random_q(50, 0)
    p, R = chain.fk(q)
    p_ref, R_ref = chain.mujoco_palm(q)
    assert p.dtype == torch.float64 and p.shape == (50, 3) and R.shape == (50, 3, 3)
    assert (p - p_ref).abs().max() < 1e-12
    assert (R - R_ref).abs().max() < 1e-12


def test_fk_float32_agrees_with_float64(chain):
    q = _random_q(200, 1)
    p64, R64 = chain.fk(q)
    p32, R32 = chain.fk(q.float())
    assert p32.dtype == torch.float32
    assert (p32.double() - p64).abs().max() < 1e-6
    assert (R32.double() - R64).abs().max() < 1e-6


def test_palm_site_is_offset_from_flange(chain):
    # The bare arm's palm lies 10 cm along the flange z axis: FK of the palm minus MuJoCo's flange.
    q = _random_q(5, 2)
    p, R = chain.fk(q)
    ref = RobotChain(*bare_iiwa_mjcf()[:2], end_frame="right_hand")
    p_flange, R_flange = ref.fk(q)
    assert torch.allclose(R, R_flange, atol=1e-12)
    assert torch.allclose(p, p_flange + 0.1 * R_flange[:, :, 2], atol=1e-12)


def test_fk_pose9_is_position_and_first_two_columns(chain):
    q = _random_q(4, 3)
    p, R = chain.fk(q)
    eta = chain.fk_pose9(q)
    assert eta.shape == (4, 9)
    assert (
        torch.equal(eta[:, :3], p)
        and torch.equal(eta[:, 3:6], R[:, :, 0])
        and torch.equal(eta[:, 6:], R[:, :, 1])
    )


def test_jacobian_matches_central_differences(chain):
    q = _random_q(8, 4)
    J = chain.jacobian(q)
    assert J.shape == (8, 6, 7)
    h = 1e-6
    p0, R0 = chain.fk(q)
    for j in range(7):
        dq = torch.zeros_like(q)
        dq[:, j] = h
        (pp, Rp), (pm, Rm) = chain.fk(q + dq), chain.fk(q - dq)
        assert torch.allclose((pp - pm) / (2 * h), J[:, :3, j], atol=1e-8)
        # omega dt = log(R(q + h e_j) R(q - h e_j)^T) in the base frame
        omega = matrix_to_axis_angle(Rp @ Rm.transpose(-1, -2)) / (2 * h)
        assert torch.allclose(omega, J[:, 3:, j], atol=1e-8)


def test_jacobian_matches_autograd(chain):
    q = _random_q(3, 5)
    J = chain.jacobian(q)
    for b in range(3):

        def pos(x):
            return chain.fk(x[None], analytical_grad=False)[0][0]

        Jp = torch.autograd.functional.jacobian(pos, q[b])
        assert torch.allclose(Jp, J[b, :3], atol=1e-12)

        # d/dq_j R = [omega_j]x R, so omega_j = vee(dR/dq_j R^T).
        def rot(x):
            return chain.fk(x[None], analytical_grad=False)[1][0]

        dR = torch.autograd.functional.jacobian(rot, q[b])  # (3, 3, 7)
        R = rot(q[b])
        W = torch.einsum("ikj,lk->jil", dR, R)  # (7, 3, 3) skew matrices
        omega = torch.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], dim=0)
        assert torch.allclose(omega, J[b, 3:], atol=1e-12)


def test_fk_jacobian_is_consistent(chain):
    q = _random_q(6, 6)
    p, R, J = chain.fk_jacobian(q)
    p2, R2 = chain.fk(q)
    assert torch.allclose(p, p2) and torch.allclose(R, R2) and torch.allclose(J, chain.jacobian(q))


def test_chunked_fk_equals_batched(chain):
    q = _random_q(700, 7, torch.float32)
    p, R = chain.fk(q)
    pc, Rc = chain.fk_chunked(q, chunk_size=300)
    assert torch.allclose(p, pc, atol=1e-6) and torch.allclose(R, Rc, atol=1e-6)


def test_batched_equals_looped(chain):
    q = _random_q(5, 8)
    p, R = chain.fk(q)
    for b in range(5):
        pb, Rb = chain.fk(q[b : b + 1])
        assert torch.allclose(pb[0], p[b], atol=1e-14) and torch.allclose(Rb[0], R[b], atol=1e-14)


def test_joint_rotation_about_its_axis_rotates_palm(chain):
    # Rotating joint 1 (a vertical axis at the base) by a turns the palm pose about world z by a.
    q = _random_q(4, 9)
    a = 0.3
    q2 = q.clone()
    q2[:, 0] = q2[:, 0] - a  # stays within the limits for most draws; FK does not need it to
    p, R = chain.fk(q)
    p2, R2 = chain.fk(q2)
    Rz = axis_angle_to_matrix(torch.tensor([0.0, 0.0, -a], dtype=torch.float64))
    assert torch.allclose(p2, p @ Rz.T, atol=1e-12)
    assert torch.allclose(R2, Rz @ R, atol=1e-12)


@pytest.mark.parametrize("shape", [(7,), (3, 6), (2, 7, 1)])
def test_wrong_q_shape_names_expected_shape(chain, shape):
    with pytest.raises(ShapeError, match=re.escape(f"q must have shape (B, 7), got {shape}")):
        chain.fk(torch.zeros(shape, dtype=torch.float64))


def test_integer_q_is_refused(chain):
    with pytest.raises(DataError, match="q must be float32 or float64, got torch.int64"):
        chain.fk(torch.zeros(2, 7, dtype=torch.long))


def test_unknown_names_list_known():
    with pytest.raises(UnknownNameError, match="unknown robot 'panda'; known: iiwa"):
        RobotChain.from_name(robot="panda")
    with pytest.raises(UnknownNameError, match="unknown hand 'allegro'; known: bare, torchcatch_hand"):
        RobotChain.from_name(hand="allegro")
    xml, assets = bare_iiwa_mjcf()
    with pytest.raises(UnknownNameError, match="unknown end frame 'plam'; known: .*palm"):
        RobotChain(xml, assets, end_frame="plam")


def test_wrong_joint_names_refused():
    xml, assets = bare_iiwa_mjcf()
    with pytest.raises(ConfigError, match="has joints .*joint_1.*expected"):
        RobotChain(xml, assets, "palm", joint_names=[f"robot0_joint_{i}" for i in range(1, 8)])


def test_grid_covers_every_combination_once():
    lim = JointLimits()
    chunks = list(sample_joint_grid(lim, slices=3, chunk_size=1000, dtype=torch.float64))
    q = torch.cat(chunks)
    assert [c.shape[0] for c in chunks] == [1000, 1000, 187]
    assert q.shape == (3**7, 7)
    assert torch.unique(q, dim=0).shape[0] == 3**7
    lower, upper = lim.tensors()
    for j in range(7):
        assert torch.allclose(
            torch.unique(q[:, j]), torch.stack([lower[j], (lower[j] + upper[j]) / 2, upper[j]])
        )
    assert torch.equal(q[0], lower) and torch.equal(q[-1], upper)


def test_uniform_samples_fill_limits_and_are_seeded():
    lim = JointLimits()
    a = torch.cat(list(sample_joint_uniform(lim, 5000, torch.Generator().manual_seed(3), chunk_size=1500)))
    b = torch.cat(list(sample_joint_uniform(lim, 5000, torch.Generator().manual_seed(3), chunk_size=5000)))
    assert a.shape == (5000, 7)
    assert torch.equal(a, b)  # the chunking does not change the draws
    c = torch.cat(list(sample_joint_uniform(lim, 5000, torch.Generator().manual_seed(4))))
    assert not torch.equal(a, c)
    lower, upper = lim.tensors(torch.float32)
    assert torch.all(a >= lower) and torch.all(a <= upper)
    # Uniform: each joint's mean is the middle of its range, within 4 standard errors.
    mid, half = (lower + upper) / 2, (upper - lower) / 2
    se = half / (3 * 5000) ** 0.5
    assert torch.all((a.mean(0) - mid).abs() < 4 * se)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"slices": 1}, "slices must be an integer >= 2"),
        ({"chunk_size": 0}, "chunk_size must be a positive integer"),
    ],
)
def test_grid_bad_arguments(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        next(sample_joint_grid(JointLimits(), **kwargs))


@pytest.mark.slow
def test_simulator_model_fk_matches_mujoco():
    """The chain of the simulator's IIWA + torchcatch hand (robot_mjcf) against MuJoCo on that model."""
    chain = RobotChain.from_name()
    q = _random_q(100, 10)
    p, R = chain.fk(q)
    p_ref, R_ref = chain.mujoco_palm(q)
    assert (p - p_ref).abs().max() < 1e-12 and (R - R_ref).abs().max() < 1e-12
    p32, _ = chain.fk(q.float())
    assert (p32.double() - p_ref).abs().max() < 1e-6


def test_model_digest_changes_with_the_model_and_the_extra_texts():
    d = model_digest("iiwa", "torchcatch_hand")
    assert d == model_digest("iiwa", "torchcatch_hand") and len(d) == 64
    assert model_digest("iiwa", "bare") != d  # another hand, another model
    assert model_digest("iiwa", "torchcatch_hand", "<body/>") not in (
        d,
        model_digest("iiwa", "torchcatch_hand", "<body />"),
    )
