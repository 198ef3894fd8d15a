"""Tests of the replanning policy (issue 7, item 3)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_limits

from eval.bench_planner import handle_mixture, log_threshold, reach_mixture, throw
from torchcatch.catching import CatchPlanner, PlannerConfig, ReplanConfig, ReplanningPolicy, should_replan
from torchcatch.exceptions import ConfigError, DataError


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    # NumPy's BLAS threads contend badly on the shared 2-core machines.
    with threadpool_limits(1):
        yield


@pytest.mark.parametrize(
    ("ttc", "expected"), [(1.0, True), (0.0901, True), (0.09, True), (0.0899, False), (-0.1, False)]
)
def test_should_replan_default_threshold(ttc: float, expected: bool) -> None:
    assert should_replan(ttc) is expected


def test_should_replan_threshold_is_configurable() -> None:
    assert should_replan(0.15, ReplanConfig(stop_before_contact=0.1))
    assert not should_replan(0.15, ReplanConfig(stop_before_contact=0.2))
    with pytest.raises(ConfigError, match="key 'stop_before_contact'"):
        ReplanConfig(stop_before_contact=-0.1)
    with pytest.raises(DataError, match="NaN"):
        should_replan(float("nan"))


def test_policy_replans_until_contact_is_near_then_keeps_the_plan() -> None:
    rng = np.random.default_rng(0)
    grasp, reach = handle_mixture(4, rng), reach_mixture(5, rng)
    cfg = PlannerConfig(
        grasp_log_threshold=log_threshold(grasp, rng, 500),
        reach_log_threshold=log_threshold(reach, rng, 500),
        threshold_samples=500,
    )
    policy = ReplanningPolicy(CatchPlanner(grasp, reach, cfg))
    pr = throw(20, rng)
    assert policy.time_to_contact(0.0) == float("inf")
    args = (pr["t"], pr["p"], pr["R"], pr["v"], pr["hand"])
    first = policy.update(0.0, *args)
    assert policy.n_plans == 1 and not policy.frozen
    t_star = first.t
    # A measurement well before contact: a new plan (with a shifted forecast, to see it is new).
    shifted = (pr["t"], pr["p"] + 0.01, pr["R"], pr["v"], pr["hand"])
    second = policy.update(t_star - 0.2, *shifted)
    assert policy.n_plans == 2 and second is not first
    # Inside the last 0.09 s: frozen, the same plan object comes back, whatever the forecast says.
    now = second.t - 0.05
    kept = policy.update(now, *args)
    assert kept is second and policy.frozen and policy.n_plans == 2
    assert policy.update(now + 0.01, *shifted) is second
    policy.reset()
    assert policy.plan is None and not policy.frozen
    again = policy.update(0.0, *args)
    torch.testing.assert_close(again.eta, first.eta)
