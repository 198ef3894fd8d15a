"""Timing controller: arrival on time at static, jumping and moving targets (issue 8 targets)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchcatch.ds import TimingController
from torchcatch.exceptions import ShapeError

torch.set_num_threads(1)  # tiny tensors: extra threads only add overhead on a shared machine

DIRECTION = torch.tensor([1.0, 0.5, -0.3], dtype=torch.float64) / math.sqrt(1.34)
JUMP = torch.tensor([0.0, 0.1, 0.0], dtype=torch.float64)  # 10 cm


def linear_ds(e: torch.Tensor) -> torch.Tensor:
    return -3.0 * e


def saturated_ds(e: torch.Tensor) -> torch.Tensor:
    """Bell-shaped speed profile: constant speed far away, linear convergence within 5 cm."""
    return -1.5 * e / torch.sqrt(e.pow(2).sum(-1, keepdim=True) + 0.05**2)


def simulate(ds, distance, t_star, jump=None, target_velocity=None, dt=0.002):
    """Run the controller at 1/dt Hz; return (arrival time error, distance to target at t*)."""
    ctrl = TimingController(ds, dt=dt)
    x = torch.zeros(3, dtype=torch.float64)
    target = distance * DIRECTION
    vel = torch.zeros(3, dtype=torch.float64) if target_velocity is None else target_velocity
    t, arrival, at_t_star, jumped = 0.0, None, None, False
    for _ in range(int(round((t_star + 0.1) / dt))):
        if jump is not None and not jumped and t >= 0.5 * t_star:
            target, jumped = target + jump, True
        step = ctrl.step(x, target, t_star - t, target_velocity)
        x = x + dt * step.x_dot
        target = target + dt * vel
        t += dt
        gap = float((x - target).norm())
        if arrival is None and gap < ctrl.reach_radius:
            arrival = t
        if at_t_star is None and t >= t_star - 1e-9:
            at_t_star = gap
    assert arrival is not None, "never arrived"
    return arrival - t_star, at_t_star


@pytest.mark.parametrize("jump", [None, JUMP], ids=["static", "jump10cm"])
@pytest.mark.parametrize("t_star", [0.3, 0.8])
@pytest.mark.parametrize("distance", [0.3, 1.0])
def test_arrives_on_time(distance, t_star, jump):
    time_error, position_error = simulate(linear_ds, distance, t_star, jump, dt=0.004)
    assert abs(time_error) < 0.010
    assert position_error < 0.01


@pytest.mark.slow
@pytest.mark.parametrize("jump", [None, JUMP], ids=["static", "jump10cm"])
@pytest.mark.parametrize("t_star", [0.3, 0.55, 0.8])
@pytest.mark.parametrize("distance", [0.3, 0.65, 1.0])
def test_arrives_on_time_with_a_nonlinear_ds(distance, t_star, jump):
    time_error, position_error = simulate(saturated_ds, distance, t_star, jump)
    assert abs(time_error) < 0.010
    assert position_error < 0.01


def test_moving_target():
    velocity = torch.tensor([-0.3, 0.2, 0.1], dtype=torch.float64)
    time_error, position_error = simulate(linear_ds, 0.6, 0.5, target_velocity=velocity, dt=0.004)
    assert abs(time_error) < 0.010
    assert position_error < 0.01


def test_prediction_matches_the_analytic_reaching_time():
    # e(t) = e0 exp(-3 nu t) reaches radius r at T = ln(|e0| / r) / (3 nu).
    ctrl = TimingController(linear_ds, dt=0.002, prediction_steps=200)
    x, target = torch.zeros(3, dtype=torch.float64), 0.8 * DIRECTION
    for boost in (0.5, 1.0, 2.0):
        expected = math.log(0.8 / ctrl.reach_radius) / (3.0 * boost)
        got = ctrl.predict_reach_time(x, target, boost, time_left=expected)
        assert got == pytest.approx(expected, rel=2e-3)


def test_boost_divides_the_predicted_time():
    ctrl = TimingController(saturated_ds, dt=0.002, prediction_steps=200)
    x, target = torch.zeros(3, dtype=torch.float64), 0.5 * DIRECTION
    t1 = ctrl.predict_reach_time(x, target, 1.0, time_left=0.5)
    t3 = ctrl.predict_reach_time(x, target, 3.0, time_left=0.5 / 3)
    assert t3 == pytest.approx(t1 / 3, rel=1e-2)


def test_boost_update_is_proportional_to_the_timing_error():
    ctrl = TimingController(linear_ds, dt=0.002, gain=0.5)
    x, target = torch.zeros(3, dtype=torch.float64), 0.8 * DIRECTION
    predicted = ctrl.predict_reach_time(x, target, 1.0, time_left=0.5)
    step = ctrl.step(x, target, time_left=0.5)
    assert step.predicted_time == pytest.approx(predicted)
    assert step.boost == pytest.approx(1.0 + 0.5 * (1.0 / 0.5) * (predicted - 0.5))
    np.testing.assert_allclose(step.x_dot.numpy(), (step.boost * linear_ds(x - target)).numpy(), rtol=1e-12)


def test_bad_arguments():
    with pytest.raises(ValueError, match="dt must be a finite number > 0"):
        TimingController(linear_ds, dt=0.0)
    with pytest.raises(ValueError, match="boost_min <= boost_init <= boost_max"):
        TimingController(linear_ds, boost_init=100.0)
    ctrl = TimingController(linear_ds)
    with pytest.raises(ShapeError, match=r"target: expected shape \(3,\), got \(2,\)"):
        ctrl.step(torch.zeros(3), torch.zeros(2), 0.5)
