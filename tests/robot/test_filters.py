import math

import pytest
import torch

from torchcatch.exceptions import ConfigError, ShapeError
from torchcatch.robot.filters import CriticallyDampedFilter
from torchcatch.robot.limits import JointLimits

DT = 0.002


def _run(f: CriticallyDampedFilter, q0: torch.Tensor, target: torch.Tensor, steps: int) -> torch.Tensor:
    f.reset(q0)
    return torch.stack([q0] + [f.step(target) for _ in range(steps)])  # (steps + 1, B, n)


@pytest.mark.parametrize("omega", [5.0, 30.0, 400.0])
def test_small_step_matches_continuous_critically_damped_response(omega):
    # Small enough that no limit is active: q(t) = q* (1 - (1 + omega t) exp(-omega t)).
    f = CriticallyDampedFilter(omega, [10.0], DT)
    target = torch.tensor([[0.01]], dtype=torch.float64)
    Q = _run(f, torch.zeros(1, 1, dtype=torch.float64), target, 400)[:, 0, 0]
    t = torch.arange(401, dtype=torch.float64) * DT
    exact = 0.01 * (1 - (1 + omega * t) * torch.exp(-omega * t))
    # The discrete double pole starts one step ahead of the continuous one; compare after a few steps.
    assert torch.all(Q <= 0.01) and torch.all(Q[1:] >= Q[:-1])  # monotonic, no overshoot
    if omega * DT < 0.1:
        assert (Q - exact).abs().max() < 0.01 * omega * DT


@pytest.mark.parametrize("acc", [None, 30.0])
@pytest.mark.parametrize("omega", [10.0, 60.0, 500.0])
def test_step_response_no_overshoot_converges_within_limits(omega, acc):
    lim = JointLimits()
    v = lim.velocity_tensor()
    acc_limits = None if acc is None else [acc] * 7
    f = CriticallyDampedFilter(omega, v, DT, acc_limits)
    target = torch.tensor([[1.0, -2.0, 0.5, -1e-4, 2.5, -0.3, 1e-3], [-1.0] * 7], dtype=torch.float64)
    Q = _run(f, torch.zeros(2, 7, dtype=torch.float64), target, 2500)
    # no overshoot: every joint stays on its starting side of the target
    assert torch.all((Q - target) * torch.sign(target) <= 1e-12)
    assert (Q[-1] - target).abs().max() < 1e-6  # converged within 5 s
    vel = (Q[1:] - Q[:-1]) / DT
    assert torch.all(vel.abs() <= v * (1 + 1e-9))
    assert (vel.abs() / v).max() > 0.999  # the big steps do run at the limit
    if acc is not None:
        assert torch.all(((vel[1:] - vel[:-1]) / DT).abs() <= acc * (1 + 1e-6))


def test_velocity_limits_hold_for_a_jumping_target():
    gen = torch.Generator().manual_seed(0)
    v = JointLimits.preset("lbr_iiwa14").velocity_tensor()
    f = CriticallyDampedFilter(40.0, v, DT, acc_limits=[50.0] * 7)
    f.reset(torch.zeros(4, 7, dtype=torch.float64))
    prev = torch.zeros(4, 7, dtype=torch.float64)
    prev_vel = torch.zeros_like(prev)
    for k in range(600):
        if k % 50 == 0:
            target = (torch.rand(4, 7, generator=gen, dtype=torch.float64) - 0.5) * 4
        q = f.step(target)
        vel = (q - prev) / DT
        assert torch.all(vel.abs() <= v * (1 + 1e-9))
        assert torch.all((vel - prev_vel).abs() / DT <= 50.0 * (1 + 1e-6))
        prev, prev_vel = q, vel


def test_first_step_without_reset_starts_at_rest_on_target():
    f = CriticallyDampedFilter(20.0, [1.0] * 7, DT)
    target = torch.ones(3, 7)
    assert torch.equal(f.step(target), target)
    assert torch.equal(f.step(target), target)


def test_batched_equals_looped():
    v = JointLimits().velocity_tensor()
    targets = torch.tensor([[0.3] * 7, [-1.0] * 7, [2.0] * 7], dtype=torch.float64)
    batched = _run(
        CriticallyDampedFilter(30.0, v, DT, [40.0] * 7), torch.zeros(3, 7, dtype=torch.float64), targets, 300
    )
    for b in range(3):
        single = _run(
            CriticallyDampedFilter(30.0, v, DT, [40.0] * 7),
            torch.zeros(1, 7, dtype=torch.float64),
            targets[b : b + 1],
            300,
        )
        assert torch.allclose(single[:, 0], batched[:, b], atol=1e-15)


def test_settling_time_scales_with_omega():
    # Critically damped: 1% settling at omega t ~ 6.64 when no limit is active.
    for omega in (10.0, 40.0):
        f = CriticallyDampedFilter(omega, [100.0], DT)
        Q = _run(
            f, torch.zeros(1, 1, dtype=torch.float64), torch.full((1, 1), 0.01, dtype=torch.float64), 2000
        )
        k = int(torch.nonzero((0.01 - Q[:, 0, 0]) < 1e-4)[0])
        assert k * DT == pytest.approx(6.64 / omega, rel=0.05, abs=2 * DT)


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"omega": -1.0, "vel_limits": [1.0]}, ConfigError, "omega must be positive"),
        ({"omega": 1.0, "vel_limits": [1.0, 0.0]}, ConfigError, "vel_limits must be positive"),
        ({"omega": [1.0, 2.0, 3.0], "vel_limits": [1.0, 1.0]}, ConfigError, "omega needs 1 or 2 values"),
        ({"omega": 1.0, "vel_limits": [1.0], "dt": 0.0}, ConfigError, "dt must be positive"),
    ],
)
def test_bad_arguments(kwargs, error, message):
    with pytest.raises(error, match=message):
        CriticallyDampedFilter(**kwargs)


def test_wrong_target_shape():
    f = CriticallyDampedFilter(10.0, [1.0] * 7, DT)
    with pytest.raises(ShapeError, match=r"q_target must have shape \(B, 7\), got \(7,\)"):
        f.step(torch.zeros(7))
    f.reset(torch.zeros(2, 7))
    with pytest.raises(ShapeError, match=r"like the filter state"):
        f.step(torch.zeros(3, 7))
    assert math.isfinite(f.dt)


@pytest.mark.parametrize("acc", [None, 30.0])
def test_numpy_step_is_the_torch_step(acc):
    import numpy as np

    v = JointLimits().velocity_tensor()
    acc_limits = None if acc is None else [acc] * 7
    f_t, f_n = (
        CriticallyDampedFilter([40.0, 60.0, 60.0, 60.0, 80.0, 80.0, 80.0], v, DT, acc_limits)
        for _ in range(2)
    )
    q0 = torch.zeros(1, 7, dtype=torch.float64)
    f_t.reset(q0)
    f_n.reset(q0)
    gen = torch.Generator().manual_seed(0)
    target = torch.zeros(1, 7, dtype=torch.float64)
    at_limit = 0
    for k in range(600):
        if k % 100 == 0:  # target jumps: the velocity limit is active for a while after each
            target = 2.0 * torch.rand(1, 7, generator=gen, dtype=torch.float64) - 1.0
        q_t = f_t.step(target)
        q_n = f_n.step_numpy(target[0].numpy())
        np.testing.assert_allclose(q_n, q_t[0].numpy(), atol=1e-12)
        at_limit += bool((f_t.qd.abs() >= v * (1 - 1e-9)).any())
    assert at_limit > 50  # the clip was exercised
    np.testing.assert_allclose(f_n.qd.numpy(), f_t.qd.numpy(), atol=1e-9)
    with pytest.raises(ShapeError, match=r"q_target must have shape \(7,\)"):
        f_n.step_numpy(np.zeros(6))
