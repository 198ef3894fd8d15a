"""eval.bench_planner on a small synthetic problem: the metrics the issue asks for, and the search agrees."""

import json
import subprocess
from pathlib import Path

import pytest

from eval.bench_planner import BenchPlannerConfig, load_baseline_planner, run
from torchcatch.catching import PlannerConfig
from torchcatch.exceptions import ConfigError


def test_small_benchmark_writes_the_metrics_and_agrees(tmp_path) -> None:
    cfg = BenchPlannerConfig(
        grasp_model=None, reach_model=None, n_grasp=4, n_reach=6, n_slices=12, n_problems=12, repeats=12,
        numpy_repeats=1, out_dir=str(tmp_path), planner=PlannerConfig(palm_axis="-x", steps=16),
    )  # fmt: skip
    m = run(cfg)
    assert json.loads((tmp_path / "metrics.json").read_text()) == m
    for key in ("planner_ms_median", "planner_ms_p99", "numpy_ms_median", "agree_rate"):
        assert m[key] > 0.0, key
    assert m["planner_ms_median"] <= m["planner_ms_p99"]
    # the compiled search against the plain NumPy one, 16 against 20 ascent steps, on every problem
    assert m["agree_rate"] == 1.0
    # bounds skip slices without changing the choice; with 12 slices at most all are searched
    assert 1.0 <= m["searched_slices_mean"] <= 12.0
    assert (m["K"], m["L"], m["n_slices"]) == (4, 6, 12)
    # the latency split by whether the reference found a feasible slice: a figure for each class present
    for name, share in (("feasible", m["feasible_rate"]), ("infeasible", 1.0 - m["feasible_rate"])):
        value = m[f"planner_ms_median_{name}"]
        assert (value is None) == (share == 0.0) and (value is None or value > 0.0), (name, value, share)


def test_a_palm_lean_is_refused_the_numpy_reference_has_none(tmp_path) -> None:
    cfg = BenchPlannerConfig(
        grasp_model=None, reach_model=None, n_grasp=2, n_reach=3, n_slices=4, n_problems=2, repeats=2,
        numpy_repeats=1, out_dir=str(tmp_path), planner=PlannerConfig(palm_axis="-x", palm_lean_deg=30.0),
    )  # fmt: skip
    with pytest.raises(
        ConfigError, match="key 'planner.palm_lean_deg': the NumPy reference has eq. 12 on the palm"
    ):
        run(cfg)
    assert not (tmp_path / "metrics.json").exists()


def test_unknown_baseline_revision_is_a_config_error(tmp_path) -> None:
    with pytest.raises(ConfigError, match="key 'baseline': git rev-parse"):
        load_baseline_planner("no-such-revision-anywhere", tmp_path)


@pytest.mark.slow
def test_baseline_revision_is_timed_in_the_same_run(tmp_path) -> None:
    # HEAD's planner module against this tree's, interleaved: with an unmodified planner the same plans.
    root = Path(__file__).resolve().parents[2]
    try:
        diff = subprocess.run(
            ["git", "diff", "--quiet", "HEAD", "--", "torchcatch/catching/planner.py"], cwd=root, check=False
        )
    except OSError:
        pytest.skip("git is not installed")
    if diff.returncode > 1:
        pytest.skip("not a git checkout")
    cfg = BenchPlannerConfig(
        grasp_model=None, reach_model=None, n_grasp=3, n_reach=4, n_slices=8, n_problems=6, repeats=6,
        numpy_repeats=1, out_dir=str(tmp_path), planner=PlannerConfig(palm_axis="-x", steps=8),
        baseline="HEAD", baseline_rounds=2, baseline_best_of=1,
    )  # fmt: skip
    m = run(cfg)
    assert len(m["baseline"]) == 40 and m["baseline_config_dropped"] == []
    assert m["baseline_ms_median"] > 0.0 and m["planner_ms_median_interleaved"] > 0.0
    assert m["ratio_vs_baseline"] > 0.0
    if diff.returncode == 0:
        assert m["baseline_same_plan_rate"] == 1.0
    assert (tmp_path / "baseline" / f"_bench_baseline_planner_{m['baseline'][:12]}.py").is_file()
