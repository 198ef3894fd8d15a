"""eval.trace_throw: the forecast errors against the true flight, the summary, the config, one traced throw."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchcatch.exceptions import ConfigError

pytest.importorskip("mujoco")


@pytest.fixture(scope="module")
def flight():
    from torchcatch.sim.throws import simulate_throw

    return simulate_throw(
        "bottle",
        np.array([-2.0, 0.1, 0.9]),
        np.array([4.5, 0.0, 2.5]),
        np.array([0.0, 3.0, 1.0]),
        max_time=0.8,
    )


def test_forecast_error_is_the_offset_from_the_true_pose_at_t_star(flight):
    from eval.trace_throw import forecast_error, true_pose_at
    from torchcatch.geometry.rotations import axis_angle_to_matrix

    t_star = 0.3013  # between the flight's 2 ms steps
    p, R = true_pose_at(flight, t_star)
    k = int(t_star / flight.timestep)
    u = (t_star - flight.t[k]) / flight.timestep
    np.testing.assert_allclose(p, (1 - u) * flight.pos[k] + u * flight.pos[k + 1], atol=1e-12)
    turn = axis_angle_to_matrix(torch.tensor([0.0, math.radians(20.0), 0.0], dtype=torch.float64)).numpy()
    d = {"t": 0.1, "kind": "set", "t_star": t_star, "object_p": p + np.array([0.03, -0.04, 0.0]), "object_R": R @ turn,
         "newest_t": t_star, "newest_p": p, "newest_R": R}  # fmt: skip
    cm, deg = forecast_error(d, flight)
    assert cm == pytest.approx(5.0) and deg == pytest.approx(20.0)
    assert forecast_error(d, flight, "newest") == pytest.approx((0.0, 0.0), abs=1e-6)
    assert forecast_error({**d, "newest_p": None}, flight, "newest") is None
    assert forecast_error({"t": 0.1, "kind": "infeasible"}, flight) is None  # no target
    assert forecast_error({**d, "t_star": 5.0}, flight) is None  # past the flight's end at the floor
    with pytest.raises(ValueError, match="outside the true flight"):
        true_pose_at(flight, -0.5)
    with pytest.raises(ValueError, match="which must be 'object' or 'newest'"):
        forecast_error(d, flight, "oldest")


def test_summary_counts_the_decisions_and_dates_the_last_target_change():
    from eval.trace_throw import summarize
    from torchcatch.catching.online import DECISIONS

    decisions = [
        {"t": 0.01, "kind": "infeasible"},
        {"t": 0.02, "kind": "set", "t_star": 0.5, "excess": 0.05},
        {
            "t": 0.03,
            "kind": "not_in_time",
            "t_star": 0.5,
            "follow": "infeasible",
            "follow_failed": ("palm", "grasp"),
        },
        {"t": 0.04, "kind": "followed", "t_star": 0.52, "follow": "moved"},
        {"t": 0.05, "kind": "not_in_time", "t_star": 0.52, "excess": 0.03},
        {"t": 0.06, "kind": "not_in_time", "t_star": 0.52},  # no candidate's IK converged
        {"t": 0.07, "kind": "not_in_time", "t_star": 0.52, "excess": 0.01},
        {"t": 0.43, "kind": "frozen", "t_star": 0.52},
    ]
    errors = [None, (12.0, 40.0), (12.0, 40.0)] + [(2.0, 3.0)] * 5
    record = {"object": "box", "index": 7, "outcome": "bounced", "catch_time": 0.52, "hand_contact_time": 0.5,
              "palm_error_at_catch": 0.004}  # fmt: skip
    s = summarize(record, decisions, errors)
    assert list(s["decisions"]) == list(DECISIONS)
    assert s["decisions"]["set"] == 1 and s["decisions"]["followed"] == 1 and s["decisions"]["no_slices"] == 0
    assert s["follow_outcomes"]["infeasible"] == 1 and s["follow_outcomes"]["moved"] == 1
    assert sum(s["follow_outcomes"].values()) == 2
    assert s["follow_infeasible_by"] == {"grasp": 1, "reach": 0, "palm": 1, "shell": 0}
    assert s["targets_set"] == 1 and s["first_set_t"] == 0.02
    assert s["last_change_t"] == 0.04 and s["last_change_lead_s"] == pytest.approx(0.48)
    assert (s["first_target_forecast_error_cm"], s["first_target_forecast_error_deg"]) == (12.0, 40.0)
    assert (s["last_target_forecast_error_cm"], s["last_target_forecast_error_deg"]) == (2.0, 3.0)
    # the plans refused after the last change (the one at 0.03 was before it)
    refused = s["refused_after_last_change"]
    assert refused["plans"] == 3 and refused["ik_converged"] == 2
    assert (refused["excess_min_s"], refused["excess_median_s"], refused["excess_max_s"]) == pytest.approx(
        (0.01, 0.02, 0.03)
    )
    none = summarize(record, decisions[:1], errors[:1])
    assert (
        none["targets_set"] == 0
        and none["last_change_t"] is None
        and none["last_target_forecast_error_cm"] is None
        and none["refused_after_last_change"] is None
    )


def test_the_closeup_centres_on_the_first_contact_else_on_t_star():
    from eval.trace_throw import closeup_time

    assert closeup_time({"hand_contact_time": 0.61, "catch_time": 0.63}) == 0.61
    assert closeup_time({"hand_contact_time": None, "catch_time": 0.63}) == 0.63
    assert (
        closeup_time({"hand_contact_time": None, "catch_time": None}) is None
    )  # no target, no contact: none


def test_trace_config_needs_an_object_and_a_valid_index():
    from eval.trace_throw import TraceThrowConfig

    with pytest.raises(ConfigError, match="key 'object'"):
        TraceThrowConfig()
    with pytest.raises(ConfigError, match="key 'index': expected an int >= 0"):
        TraceThrowConfig(object="box", index=-1)
    assert TraceThrowConfig(object="box", index=3).index == 3


@pytest.mark.slow
def test_trace_throw_runs_the_eval_throw_and_writes_its_trace(tmp_path):
    """The traced throw is the eval's: the same record as ``ThrowRunner`` gives without the trace."""
    from eval.catching import ThrowRunner
    from eval.trace_throw import TraceThrowConfig, main
    from torchcatch import config
    from torchcatch.io import read_json

    argv = ["--config", "configs/eval/catching.yaml", "--object", "bottle", "--index", "1", "--seed", "1000",
            "--out_dir", str(tmp_path)]  # fmt: skip
    (tmp_path / "metrics.json").write_text("a catching run's")  # the trace goes next to it, not over it
    summary = main(argv)
    out = tmp_path / "trace" / "bottle_1"
    for name in ("trace.json", "trace.png", "closeup.png", "metrics.json"):
        assert (out / name).is_file()
    assert (tmp_path / "metrics.json").read_text() == "a catching run's"
    record, _ = ThrowRunner(config.parse_cli(TraceThrowConfig, argv)).run("bottle", 1)
    traced = read_json(out / "trace.json")["record"]
    for key in (
        "outcome",
        "catch_time",
        "hand_contact_time",
        "palm_error_at_catch",
        "plans",
        "feasible_plans",
    ):
        assert traced[key] == record[key], key
    assert summary["outcome"] == record["outcome"]
    assert sum(summary["decisions"].values()) >= record["plans"]
