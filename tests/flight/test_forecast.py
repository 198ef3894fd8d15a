"""RK4 forecasting: exactness on a parabola, convergence order, unit quaternions, batching."""

from __future__ import annotations

import math

import pytest
import torch

from torchcatch.exceptions import ConfigError, DataError, ShapeError
from torchcatch.flight import BallisticModel, FunctionModel, ObjectDynamics, forecast
from torchcatch.geometry import quat_angle_between, quat_to_matrix


def test_ballistic_forecast_is_the_closed_form_parabola(make_state_fn, ballistic_truth_fn):
    zeta0 = make_state_fn([0.1, -0.2, 1.0], [3.0, 0.5, 4.5], [0.7, 0.1, 0.5, -0.3], [4.0, -6.0, 9.0])
    fc = forecast(BallisticModel(), zeta0, horizon=1.0, dt=0.01)
    truth = ballistic_truth_fn(zeta0, fc.t)
    assert fc.t.shape == (101,) and fc.zeta.shape == (1, 101, 14)
    # RK4 integrates a quadratic exactly; the rotation (|omega| = 11.5 rad/s) to RK4 accuracy.
    torch.testing.assert_close(fc.position[0], truth[:, :3], rtol=0, atol=1e-12)
    torch.testing.assert_close(fc.velocity[0], truth[:, 7:10], rtol=0, atol=1e-12)
    angle = quat_angle_between(fc.quaternion[0], truth[:, 3:7])
    assert float(angle.max()) < 2e-6  # about 1e-8 rad of phase error per step
    torch.testing.assert_close(fc.rotation[0], quat_to_matrix(truth[:, 3:7]), rtol=0, atol=2e-6)
    torch.testing.assert_close(
        fc.angular_velocity[0], fc.angular_velocity[0, :1].expand(101, 3), atol=1e-6, rtol=0
    )


def _oscillator(zeta: torch.Tensor) -> torch.Tensor:
    """p_ddot = -w^2 p (w = 2 pi rad/s), constant-omega rotation: smooth, with a closed-form solution."""
    q, q_dot = zeta[:, 3:7], zeta[:, 10:14]
    q_ddot = -((q_dot * q_dot).sum(1, keepdim=True) / (q * q).sum(1, keepdim=True)) * q
    return torch.cat([-((2 * math.pi) ** 2) * zeta[:, :3], q_ddot], dim=1)


def test_rk4_error_falls_with_the_fourth_power_of_the_step(make_state_fn, ballistic_truth_fn):
    model = ObjectDynamics(FunctionModel(_oscillator))
    zeta0 = make_state_fn([0.3, -0.1, 0.2], [1.0, 2.0, -0.5], [0.5, 0.5, 0.5, 0.5], [3.0, 8.0, -5.0])[None]
    w, T = 2 * math.pi, 1.0
    p_true = zeta0[0, :3] * math.cos(w * T) + zeta0[0, 7:10] / w * math.sin(w * T)
    q_true = ballistic_truth_fn(zeta0[0], torch.tensor([T], dtype=torch.float64))[0, 3:7]
    pos_err, ang_err = [], []
    for dt in (0.04, 0.02, 0.01):
        fc = forecast(model, zeta0, horizon=T, dt=dt)
        pos_err.append(float((fc.position[0, -1] - p_true).norm()))
        ang_err.append(float(quat_angle_between(fc.quaternion[0, -1], q_true)))
    for errs in (pos_err, ang_err):
        for coarse, fine in zip(errs, errs[1:], strict=False):
            assert 12.0 < coarse / fine < 20.0, errs


def test_quaternion_stays_unit_and_rate_tangent(random_states):
    fc = forecast(BallisticModel(), random_states(8, 0), horizon=2.0, dt=0.02)
    q, q_dot = fc.quaternion, fc.quat_rate
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(8, 101, dtype=torch.float64), rtol=0, atol=1e-14)
    assert float((q * q_dot).sum(-1).abs().max()) < 1e-12


def test_non_unit_start_is_normalized(make_state_fn):
    zeta0 = make_state_fn([0, 0, 1], [1, 0, 3], [1, 0, 0, 0], [0, 0, 3])
    scaled = zeta0.clone()
    scaled[3:7] *= 2.0
    scaled[10:14] *= 2.0
    a = forecast(BallisticModel(), zeta0, 0.3)
    b = forecast(BallisticModel(), scaled, 0.3)
    torch.testing.assert_close(a.zeta, b.zeta, rtol=0, atol=1e-14)


def test_batched_equals_looped(random_states, drag_model):
    zeta0 = random_states(6, 1)
    batched = forecast(drag_model, zeta0, horizon=0.5, dt=0.01)
    for i in range(6):
        single = forecast(drag_model, zeta0[i], horizon=0.5, dt=0.01)
        torch.testing.assert_close(batched.zeta[i], single.zeta[0], rtol=0, atol=1e-13)
    torch.testing.assert_close(batched.t, single.t)


def test_horizon_not_a_multiple_of_the_step_ends_on_the_horizon(make_state_fn, ballistic_truth_fn):
    zeta0 = make_state_fn([0, 0, 1], [2, 1, 4], [1, 0, 0, 0], [1, 2, 3])
    fc = forecast(BallisticModel(), zeta0, horizon=0.125, dt=0.01, t0=2.0)
    assert fc.t.shape == (14,)
    assert float(fc.t[-1]) == 2.125 and abs(float(fc.t[-2]) - 2.12) < 1e-12
    torch.testing.assert_close(
        fc.position[0, -1], ballistic_truth_fn(zeta0, torch.tensor([0.125]).double())[0, :3]
    )
    empty = forecast(BallisticModel(), zeta0, horizon=0.0)
    assert empty.zeta.shape == (1, 1, 14)


def test_pose_outputs_for_the_planner(random_states):
    fc = forecast(BallisticModel(), random_states(3, 2), horizon=0.2, dt=0.05)
    eta = fc.eta
    assert eta.shape == (3, 5, 9)
    R = fc.rotation
    torch.testing.assert_close(eta[..., 3:6], R[..., :, 0])
    torch.testing.assert_close(eta[..., 6:9], R[..., :, 1])
    torch.testing.assert_close(eta[..., :3], fc.position)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"horizon": -0.1}, ConfigError, "horizon must be a finite number of seconds >= 0, got -0.1"),
        ({"dt": 0.0}, ConfigError, "dt must be a positive finite number of seconds, got 0.0"),
        ({"horizon": float("nan")}, ConfigError, "horizon must be a finite"),
    ],
)
def test_bad_arguments(kwargs, error, match, random_states):
    args = {"horizon": 0.5, "dt": 0.01} | kwargs
    with pytest.raises(error, match=match):
        forecast(BallisticModel(), random_states(1, 0), **args)


def test_bad_states(random_states):
    with pytest.raises(ShapeError, match=r"zeta0: expected shape \(B, 14\) or \(14,\), got \(2, 12\)"):
        forecast(BallisticModel(), torch.zeros(2, 12), 0.5)
    bad = random_states(2, 0)
    bad[1, 8] = float("inf")
    with pytest.raises(DataError, match="zeta0: contains NaN or infinite values"):
        forecast(BallisticModel(), bad, 0.5)
    bad = random_states(2, 0)
    bad[0, 3:7] = 0.0
    with pytest.raises(DataError, match="zero norm"):
        forecast(BallisticModel(), bad, 0.5)


def test_fused_svr_forecast_matches_the_generic_integrator():
    from torchcatch.flight.forecast import rbf_expansion

    g = torch.Generator().manual_seed(3)
    zeta = torch.randn(150, 14, generator=g, dtype=torch.float64) * 0.3
    zeta[:, 3] += 1.0
    acc = torch.tanh(zeta[:, :7] @ torch.randn(7, 7, generator=g, dtype=torch.float64)) * 2.0
    acc[:, 2] -= 9.81
    model = ObjectDynamics.fit(zeta, acc, C=10.0, gamma=0.1, epsilon=0.05)
    assert rbf_expansion(model, torch.float64) is not None
    z0 = zeta[:4].clone()
    generic = forecast(model, z0, 0.5, 0.01, fused=False)
    fused = forecast(model, z0, 0.5, 0.01, fused=True)
    torch.testing.assert_close(fused.zeta, generic.zeta, rtol=0, atol=1e-12)
    torch.testing.assert_close(fused.t, generic.t)


def test_fused_body_model_forecast_matches_the_generic_integrator(random_states):
    zeta = random_states(150, 4)
    acc = torch.cat([torch.tanh(zeta[:, 7:10]), torch.tanh(zeta[:, 10:14])], 1)
    model = ObjectDynamics.fit(zeta, acc, C=10.0, gamma=0.1, epsilon=0.05, inputs="body")
    z0 = zeta[:4].clone()
    generic = forecast(model, z0, 0.5, 0.01, fused=False)
    fused = forecast(model, z0, 0.5, 0.01, fused=True)
    torch.testing.assert_close(fused.zeta, generic.zeta, rtol=0, atol=1e-11)
