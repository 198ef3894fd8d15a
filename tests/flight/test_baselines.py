"""Ballistic and rigid-body baselines: quaternion kinematics, Jacobians, conservation laws."""

from __future__ import annotations

import pytest
import torch

from torchcatch.exceptions import ConfigError, ShapeError
from torchcatch.flight import BallisticModel, RigidBodyModel, forecast, quat_accel
from torchcatch.flight.baselines import angular_velocity
from torchcatch.geometry import axis_angle_to_quat, quat_mul, quat_to_matrix


def _q_of_t(t: torch.Tensor) -> torch.Tensor:
    """A rotation with time-varying angular velocity about changing axes: two composed spins."""
    a = axis_angle_to_quat(torch.stack([1.3 * t + 0.4 * t**2, 0.2 * t, -0.5 * t**3], dim=-1))
    b = axis_angle_to_quat(torch.stack([0.1 + 0 * t, -2.0 * t + t**2, 0.7 * t], dim=-1))
    return quat_mul(a, b)


@pytest.mark.parametrize("t0", [0.1, 0.6, 1.3])
def test_quat_accel_matches_finite_differences(t0):
    h = 1e-4
    t = torch.tensor([t0 - 2 * h, t0 - h, t0, t0 + h, t0 + 2 * h], dtype=torch.float64)
    q = _q_of_t(t)
    q_dot = (q[3] - q[1]) / (2 * h)
    q_ddot_fd = (q[3] - 2 * q[2] + q[1]) / h**2
    omega = angular_velocity(q, torch.gradient(q, spacing=h, dim=0)[0])
    alpha = (omega[3] - omega[1]) / (2 * h)
    torch.testing.assert_close(quat_accel(q[2], q_dot, alpha), q_ddot_fd, rtol=1e-5, atol=1e-5)


def test_ballistic_equals_general_formula_without_angular_acceleration(random_states):
    zeta = random_states(20, 0)
    expected = quat_accel(zeta[:, 3:7], zeta[:, 10:14], torch.zeros(20, 3, dtype=torch.float64))
    torch.testing.assert_close(BallisticModel()(zeta)[:, 3:], expected, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(
        BallisticModel(gravity=9.81)(zeta)[:, :3], torch.tensor([[0.0, 0.0, -9.81]] * 20, dtype=torch.float64)
    )


def _fd_jacobian(fn, x: torch.Tensor, h: float = 1e-6) -> torch.Tensor:
    cols = []
    for j in range(x.shape[1]):
        e = torch.zeros_like(x)
        e[:, j] = h
        cols.append((fn(x + e) - fn(x - e)) / (2 * h))
    return torch.stack(cols, dim=2)


@pytest.mark.parametrize(
    "model",
    [
        BallisticModel(),
        RigidBodyModel.cylinder(0.5, 0.04, 0.3, com_offset=(0.0, 0.02, -0.05)),
        RigidBodyModel.box(0.3, (0.1, 0.2, 0.3)),
    ],
    ids=["ballistic", "cylinder", "box"],
)
def test_jacobians_match_finite_differences(model, random_states):
    zeta = random_states(4, 1)
    torch.testing.assert_close(model.jacobian(zeta), _fd_jacobian(model, zeta), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("com_offset", [(0.0, 0.0, 0.0), (0.03, -0.02, 0.1)])
def test_torque_free_rotation_conserves_momentum_and_energy(com_offset, make_state_fn):
    model = RigidBodyModel.box(0.4, (0.05, 0.12, 0.3), com_offset=com_offset)
    # Spin near the intermediate axis, where the motion is far from a steady rotation.
    zeta0 = make_state_fn([0, 0, 1], [2, 0, 4], [0.9, 0.1, -0.3, 0.2], [0.3, 6.0, 0.4])[None]
    fc = forecast(model, zeta0, horizon=0.6, dt=0.005)
    L = model.angular_momentum(fc.zeta[0])
    E = model.rotational_energy(fc.zeta[0])
    torch.testing.assert_close(L, L[:1].expand_as(L), rtol=0, atol=1e-6 * float(L[0].norm()))
    torch.testing.assert_close(E, E[:1].expand_as(E), rtol=1e-6, atol=0)
    omega = fc.angular_velocity[0]
    assert float((omega - omega[0]).norm(dim=1).max()) > 0.5  # omega itself changes a lot


def test_com_follows_a_parabola_with_offset_frame(make_state_fn):
    offset = torch.tensor([0.05, -0.03, 0.12], dtype=torch.float64)
    model = RigidBodyModel.cylinder(0.6, 0.035, 0.28, axis="z", com_offset=offset)
    c0, vc0 = torch.tensor([0.0, 0.5, 1.0]), torch.tensor([3.0, -1.0, 4.0])
    q0 = torch.tensor([0.8, 0.2, -0.4, 0.4])
    q0 = q0 / q0.norm()
    omega0 = torch.tensor([2.0, -7.0, 3.0], dtype=torch.float64)
    r0 = quat_to_matrix(q0.double()) @ offset
    p0 = c0.double() - r0
    v0 = vc0.double() - torch.linalg.cross(omega0, r0)  # velocity of the tracked point
    zeta0 = make_state_fn(p0, v0, q0, omega0)[None]
    fc = forecast(model, zeta0, horizon=0.6, dt=0.005)
    com = fc.position[0] + (quat_to_matrix(fc.quaternion[0]) @ offset[:, None])[..., 0]
    t = fc.t[:, None]
    expected = (
        c0.double() + vc0.double() * t + 0.5 * torch.tensor([0.0, 0.0, -9.81], dtype=torch.float64) * t**2
    )
    torch.testing.assert_close(com, expected, rtol=0, atol=1e-6)


def test_sphere_rigid_body_equals_ballistic(random_states):
    zeta = random_states(10, 2)
    sphere = RigidBodyModel(torch.eye(3, dtype=torch.float64) * 2e-3)
    torch.testing.assert_close(sphere(zeta), BallisticModel()(zeta), rtol=1e-10, atol=1e-10)


def test_inertia_helpers():
    cyl = RigidBodyModel.cylinder(2.0, 0.1, 0.6, axis="x")
    torch.testing.assert_close(
        cyl.inertia.diagonal(), torch.tensor([0.01, 0.065, 0.065], dtype=torch.float64)
    )
    box = RigidBodyModel.box(12.0, (1.0, 2.0, 3.0))
    torch.testing.assert_close(box.inertia.diagonal(), torch.tensor([13.0, 10.0, 5.0], dtype=torch.float64))


def test_bad_inputs():
    with pytest.raises(ConfigError, match="unknown axis 'w'; valid choices: 'x', 'y', 'z'"):
        RigidBodyModel.cylinder(1.0, 0.1, 0.2, axis="w")
    with pytest.raises(ConfigError, match="radius must be positive"):
        RigidBodyModel.cylinder(1.0, 0.0, 0.2)
    with pytest.raises(ConfigError, match="positive definite"):
        RigidBodyModel(torch.diag(torch.tensor([1.0, 1.0, -1.0])))
    with pytest.raises(ShapeError, match=r"inertia must have shape \(3, 3\)"):
        RigidBodyModel(torch.eye(2))
    with pytest.raises(ShapeError, match=r"zeta must have shape \(B, 14\)"):
        BallisticModel()(torch.zeros(2, 13))
    with pytest.raises(ConfigError, match="gravity must be >= 0"):
        BallisticModel(gravity=-9.81)


def test_internal_quaternion_product_matches_geometry(random_states):
    from torchcatch.flight.baselines import _conj, _qmul
    from torchcatch.geometry import quat_conj

    z = random_states(10, 3)
    a, b = z[:, 3:7], z[:, 10:14]
    torch.testing.assert_close(_qmul(a, b), quat_mul(a, b), rtol=0, atol=1e-15)
    torch.testing.assert_close(_conj(a), quat_conj(a), rtol=0, atol=0)


@pytest.mark.parametrize("name", ["bottle", "box", "hammer", "racket", "water_bottle"])
def test_body_prior_is_the_rigid_body_model_exactly(name, random_states):
    # The objects' MJCF mass distributions: full inertia tensors, the tracked frame off the COM.
    from torchcatch.flight.dynamics import body_acceleration, body_features, quadratic_prior
    from torchcatch.sim.objects import get_object

    spec = get_object(name)
    model = RigidBodyModel(spec.inertia, spec.com_in_measurement)
    prior = model.body_prior()
    assert prior.shape == (6, 9) and prior.dtype == torch.float64
    torch.testing.assert_close(prior.view(6, 3, 3), prior.view(6, 3, 3).transpose(1, 2), rtol=0, atol=0)
    zeta = random_states(20, 4)
    zeta[:, 10:14] *= 8.0  # spins of tens of rad/s: the quadratic terms dominate
    body = body_acceleration(zeta, quadratic_prior(prior, body_features(zeta)[:, :3]))
    expected = model(zeta)
    torch.testing.assert_close(body, expected, rtol=0, atol=1e-11 * float(expected.abs().max()))
