"""eval.bench_dynamics on a small problem: near the optimum the two solvers agree."""

import json

import numpy as np
import pytest

from eval.bench_dynamics import BenchDynamicsConfig, run

pytest.importorskip("sklearn")


def test_parity_at_a_tight_tolerance(tmp_path) -> None:
    cfg = BenchDynamicsConfig(
        n_samples=1000, repeats=1, grid_samples=0, forecast_model="", parity_tol=1e-5, out_dir=str(tmp_path)
    )
    m = run(cfg)
    assert json.loads((tmp_path / "metrics.json").read_text())["parity_tol"] == 1e-5
    # predictions within the 1e-3 of the output std, closer than where each solver stops at 1e-3
    assert m["max_abs_pred_diff_over_std_parity"] <= 1e-3
    assert m["max_abs_pred_diff_over_std_parity"] < m["max_abs_pred_diff_over_std"]
    # the counts differ only by a few variables with near-zero alphas, on or off their bound
    diff = np.abs(np.subtract(m["n_support_parity"], m["n_support_sklearn_parity"]))
    assert diff.max() <= 5, (m["n_support_parity"], m["n_support_sklearn_parity"])
    assert m["n_support_max_rel_diff_parity"] == pytest.approx(
        float(np.max(diff / np.asarray(m["n_support_sklearn_parity"])))
    )
