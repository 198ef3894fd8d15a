"""Body-frame inputs of the learned dynamics: exact maps on simulated flights, invariance, a fit that generalizes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchcatch.exceptions import ConfigError
from torchcatch.flight import ObjectDynamics, forecast
from torchcatch.flight.dynamics import (
    autograd_jacobian,
    body_acceleration,
    body_features,
    body_targets,
    regression_data,
)
from torchcatch.geometry import axis_angle_to_quat, quat_mul, quat_to_matrix
from torchcatch.sim.throws import simulate_throw


def _flight_states(name: str, w0, max_time: float = 0.4):
    f = simulate_throw(name, [-2.5, 0.0, 1.0], [5.0, 0.0, 3.0], w0, max_time=max_time)
    zeta = torch.as_tensor(np.concatenate([f.xi, f.xi_dot], 1))
    return f, zeta, torch.as_tensor(f.xi_ddot)


@pytest.mark.parametrize("name", ["hammer", "water_bottle"])
def test_targets_and_acceleration_are_inverse_on_a_simulated_flight(name):
    f, zeta, acc = _flight_states(name, [4.0, -7.0, 9.0])
    y = body_targets(zeta, acc)
    torch.testing.assert_close(body_acceleration(zeta, y), acc, rtol=0, atol=1e-10)
    R = quat_to_matrix(torch.as_tensor(f.quat))
    omega_b = torch.einsum("tji,tj->ti", R, torch.as_tensor(f.omega))
    alpha_b = torch.einsum("tji,tj->ti", R, torch.as_tensor(f.alpha))
    feats = body_features(zeta)
    torch.testing.assert_close(feats[:, :3], omega_b, rtol=0, atol=1e-10)
    torch.testing.assert_close(y[:, 3:], alpha_b, rtol=0, atol=1e-9)
    torch.testing.assert_close(feats[:, 3:6], R[:, 2, :], rtol=0, atol=1e-12)  # R^T e_z


def _rotate_world(zeta: torch.Tensor, q_rot: torch.Tensor) -> torch.Tensor:
    """The same states seen from a world turned by ``q_rot`` about the vertical."""
    R = quat_to_matrix(q_rot)
    out = zeta.clone()
    out[:, :3] = zeta[:, :3] @ R.T
    out[:, 7:10] = zeta[:, 7:10] @ R.T
    out[:, 3:7] = quat_mul(q_rot.expand(len(zeta), 4), zeta[:, 3:7])
    out[:, 10:14] = quat_mul(q_rot.expand(len(zeta), 4), zeta[:, 10:14])
    return out


def test_a_body_model_is_invariant_to_where_and_which_way_a_flight_goes(random_states):
    zeta = random_states(120, 0)
    acc = torch.cat([torch.tanh(zeta[:, 7:10]), torch.tanh(zeta[:, 10:14])], 1)
    model = ObjectDynamics.fit(zeta, acc, C=10.0, gamma=0.2, epsilon=0.01, inputs="body")
    q_rot = axis_angle_to_quat(torch.tensor([0.0, 0.0, 1.1], dtype=torch.float64))
    moved = _rotate_world(zeta[:10], q_rot)
    moved[:, :3] += torch.tensor([3.0, -2.0, 0.5], dtype=torch.float64)
    a, b = model(zeta[:10]), model(moved)
    R = quat_to_matrix(q_rot)
    torch.testing.assert_close(b[:, :3], a[:, :3] @ R.T, rtol=0, atol=1e-9)
    torch.testing.assert_close(b[:, 3:], quat_mul(q_rot.expand(10, 4), a[:, 3:]), rtol=0, atol=1e-9)


def test_body_model_jacobian_matches_autograd(random_states):
    zeta = random_states(100, 1)
    acc = torch.cat([torch.tanh(zeta[:, 7:10]), torch.tanh(zeta[:, 10:14])], 1)
    model = ObjectDynamics.fit(zeta, acc, C=10.0, gamma=0.2, epsilon=0.01, inputs="body")
    z = zeta[:3]
    J = model.jacobian(z)  # central differences
    assert J.shape == (3, 7, 14)
    torch.testing.assert_close(J, autograd_jacobian(model, z), rtol=1e-6, atol=1e-7)


def test_body_model_forecasts_a_tumbling_hammer_thrown_another_way():
    # Learn from three throws; forecast a fourth: the first one turned by 1.1 rad about the vertical and moved
    # by 1 m. Its body-frame flight is the same, so the body model carries over; the state model does not.
    x0, v0, w0s = (
        np.array([-2.5, 0.0, 1.0]),
        np.array([5.0, 0.0, 3.0]),
        ([4.0, -7.0, 9.0], [-6.0, 5.0, 3.0], [8.0, 2.0, -6.0]),
    )
    zs, accs = [], []
    for w0 in w0s:
        f = simulate_throw("hammer", x0, v0, w0, max_time=0.5)
        zs.append(torch.as_tensor(np.concatenate([f.xi, f.xi_dot], 1))[::4])
        accs.append(torch.as_tensor(f.xi_ddot)[::4])
    zeta, acc = torch.cat(zs), torch.cat(accs)
    q_rot = axis_angle_to_quat(torch.tensor([0.0, 0.0, 1.1], dtype=torch.float64))
    R = quat_to_matrix(q_rot).numpy()
    shift = np.array([0.5, 1.0, 0.0])
    f = simulate_throw(
        "hammer", R @ x0 + shift, R @ v0, R @ np.array(w0s[0]), q0=q_rot.numpy(), max_time=0.31
    )
    z0 = torch.as_tensor(np.concatenate([f.xi, f.xi_dot], 1)[:1])
    errors = {}
    for inputs in ("body", "state"):
        model = ObjectDynamics.fit(zeta, acc, C=30.0, gamma=0.1, epsilon=0.01, inputs=inputs)
        fc = forecast(model, z0, 0.3, 0.01)
        errors[inputs] = float(torch.linalg.vector_norm(fc.position[0, -1] - torch.as_tensor(f.pos[-1])))
    assert errors["body"] < 0.04  # m after 0.3 s of tumbling (the measurement frame is 28 cm from the COM)
    assert errors["state"] > 10 * errors["body"]  # measured: 2.4 cm against 66 cm


def test_unknown_inputs_are_rejected(random_states):
    zeta = random_states(20, 2)
    with pytest.raises(ConfigError, match="inputs must be one of"):
        ObjectDynamics.fit(zeta, zeta[:, :7], C=1.0, gamma=0.1, epsilon=0.1, inputs="world")
    with pytest.raises(ConfigError, match="inputs must be one of"):
        regression_data(zeta, zeta[:, :7], "joint")


def test_body_model_file_round_trip(tmp_path, random_states):
    zeta = random_states(60, 3)
    acc = torch.cat([torch.tanh(zeta[:, 7:10]), torch.tanh(zeta[:, 10:14])], 1)
    model = ObjectDynamics.fit(zeta, acc, C=10.0, gamma=0.2, epsilon=0.01, inputs="body")
    path = model.save(tmp_path / "m.safetensors", "hammer")
    loaded = ObjectDynamics.load(path, "hammer")
    assert loaded.inputs == "body"
    torch.testing.assert_close(loaded(zeta[:5]), model(zeta[:5]), rtol=0, atol=1e-12)
