"""The mixture training stage (EM in the Lightning loop, K by BIC) and the reachable-space stage end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from torchcatch import config
from torchcatch.catching.reachable import ReachableSpace, reachable_samples
from torchcatch.exceptions import ConfigError, DataError
from torchcatch.mixtures import GaussianMixture
from torchcatch.robot.chain import RobotChain
from train.base import TrainerConfig, make_logger
from train.mixtures import GMMStageConfig, fit_gmm, sweep_bic
from train.reachable import ReachStageConfig, run


def _events(log_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar in the TensorBoard event files under ``log_dir``: tag -> [(step, value)]."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out: dict[str, list[tuple[int, float]]] = {}
    for f in sorted(log_dir.rglob("events.out.tfevents.*")):
        acc = EventAccumulator(str(f))
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            out.setdefault(tag, []).extend((e.step, e.value) for e in acc.Scalars(tag))
    return out


def _three_blobs(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    centers = np.array([[0.0, 0.0], [6.0, 0.0], [0.0, 6.0]])
    covs = [np.array([[1.0, 0.6], [0.6, 1.0]]), np.array([[0.5, 0.0], [0.0, 2.0]]), np.eye(2) * 0.8]
    label = rng.integers(0, 3, size=n)
    L = np.stack([np.linalg.cholesky(c) for c in covs])
    return centers[label] + np.einsum("nij,nj->ni", L[label], rng.normal(size=(n, 2)))


def test_bic_sweep_picks_the_true_number_of_components(tmp_path: Path):
    X = _three_blobs(900, seed=3)
    cfg = GMMStageConfig(components=[1, 2, 3, 4, 5], max_iter=100, tol=1e-4, seed=0)
    trainer = TrainerConfig(log_dir=tmp_path, progress_bar=False)
    logger = make_logger(trainer, "mixtures", "blobs")
    best, table = sweep_bic(X, cfg, trainer, logger, png_path=tmp_path / "bic.png")
    assert best.n_components == 3
    assert [row["K"] for row in table] == cfg.components
    bics = [row["bic"] for row in table]
    assert int(np.argmin(bics)) == 2 and bics[0] > bics[1] > bics[2]
    assert (tmp_path / "bic.png").stat().st_size > 0
    scalars = _events(Path(logger.log_dir))
    logged = dict(scalars["bic"])
    assert sorted(logged) == cfg.components
    np.testing.assert_allclose([logged[k] for k in cfg.components], bics, rtol=1e-6)
    assert "em/K=3/mean_log_likelihood" in scalars


def test_fit_gmm_is_em_and_honours_max_iter():
    X = _three_blobs(600, seed=4)
    cfg = GMMStageConfig(max_iter=7, tol=0.0, seed=2)
    gmm, info = fit_gmm(X, 3, cfg, TrainerConfig(progress_bar=False), None)
    assert info["n_iter"] == 7 and not info["converged"]
    plain = GaussianMixture(3, max_iter=7, tol=0.0, seed=2, reg_covar=cfg.reg_covar)
    plain.fit(X)
    torch.testing.assert_close(gmm.means, plain.means)
    torch.testing.assert_close(gmm.covariances, plain.covariances)


def test_sweep_bad_input():
    with pytest.raises(DataError, match=r"10 samples cannot fit K = \[20\]"):
        sweep_bic(np.random.default_rng(0).normal(size=(10, 2)), GMMStageConfig(components=[2, 20]))
    X = _three_blobs(50, seed=0)
    X[3, 1] = np.nan
    with pytest.raises(DataError, match="NaN or infinite"):
        fit_gmm(X, 2, GMMStageConfig(), TrainerConfig(progress_bar=False), None)


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"gmm": {"components": []}}, "needs at least one number of components"),
        ({"gmm": {"components": [4, 0]}}, "must be positive integers"),
        ({"gmm": {"components": [4, 4]}}, "repeated values"),
        ({"gmm": {"componets": [4]}}, "unknown key 'gmm.componets'"),
        ({"threshold_quantile": 1.5}, r"'threshold_quantile' must be in \[0, 1\)"),
        ({"sampling": {"mode": "sobol"}}, "unknown choice 'sobol'; valid choices: 'uniform', 'grid'"),
        ({"sampling": {"n_samples": None}}, "mode 'uniform' needs 'n_samples'"),
        (
            {"sampling": {"n_samples": 10}, "gmm": {"components": [22]}},
            "more components than sampling.n_samples",
        ),
        ({"filter": {"palm_down_cone_deg": -5}}, "palm_down_cone_deg"),
        ({"shell": {"margin": -0.001}}, r"shell: 'margin' must be in \[0, 0.1\) m, got -0.001"),
        ({"shell": {"n_fit": 3}}, "shell: 'n_fit' must be an integer >= 10, got 3"),
    ],
)
def test_bad_stage_config(data, match):
    with pytest.raises(ConfigError, match=match):
        config.from_dict(ReachStageConfig, data)


def test_shipped_config_loads():
    cfg = config.load(
        ReachStageConfig, Path(__file__).resolve().parents[2] / "configs" / "reach" / "iiwa.yaml"
    )
    assert cfg.model_path == Path("models/reach/iiwa.safetensors")
    assert cfg.filter.z_min == 0.1 and cfg.filter.palm_normal == "+x"
    assert 22 in cfg.gmm.components
    assert cfg.shell.enabled and 0.0 < cfg.shell.margin <= 0.005


def _tiny(tmp_path: Path) -> ReachStageConfig:
    return config.from_dict(
        ReachStageConfig,
        {
            "name": "tiny",
            "hand": "bare",
            "sampling": {"n_samples": 3000, "chunk_size": 5000},
            "filter": {"palm_normal": "+z"},
            "gmm": {"components": [2, 5], "max_iter": 30},
            "sweep_samples": 1500,
            "threshold_quantile": 0.01,
            "model_path": str(tmp_path / "models" / "reach.safetensors"),
            "plot_samples": 500,
            "trainer": {"log_dir": str(tmp_path / "runs"), "progress_bar": False},
            "seed": 7,
        },
    )


@pytest.mark.slow  # several Lightning fits and the FK sampling: about 10 s
def test_stage_end_to_end(tmp_path: Path):
    cfg = _tiny(tmp_path)
    summary = run(cfg)
    run_dir = Path(summary["run_dir"])
    assert run_dir.is_relative_to(tmp_path / "runs" / "reach" / "tiny")
    for name in ("bic.png", "contours.png"):
        assert (run_dir / name).stat().st_size > 1000
    assert json.loads((run_dir / "summary.json").read_text())["n_components"] == summary["n_components"]
    assert summary["n_components"] in (2, 5) and summary["sweep_samples"] == 1500
    assert summary["peak_rss_mb"] < 4096
    scalars = _events(run_dir)
    assert sorted(step for step, _ in scalars["bic"]) == [2, 5]
    assert f"em/final/K={summary['n_components']}/mean_log_likelihood" in scalars

    space = ReachableSpace.load(cfg.model_path, robot="iiwa", hand="bare")
    assert space.n_components == summary["n_components"]
    assert space.shell is not None and space.shell.to_dict() == summary["shell"]
    assert summary["train_accept_fraction"] == summary["train_density_accept_fraction"]  # all feasible
    # The same seed draws the same training samples; the model accepts all but its quantile of them.
    chain = RobotChain.from_name("iiwa", "bare")
    X = reachable_samples(
        chain,
        space.limits,
        n_samples=3000,
        filt=space.filt,
        generator=torch.Generator().manual_seed(7),
        chunk_size=5000,
    ).eta.double()
    accepted = float(space.accepts(X).double().mean())
    assert accepted == pytest.approx(summary["train_accept_fraction"])
    assert 0.985 <= accepted <= 1.0
    fresh = reachable_samples(
        chain, space.limits, n_samples=3000, filt=space.filt, generator=torch.Generator().manual_seed(99)
    ).eta.double()
    assert float(space.accepts(fresh).double().mean()) > 0.95


@pytest.mark.slow  # trains the tiny model, then every eval figure at small counts: about 20 s
def test_eval_spaces_on_the_tiny_model(tmp_path: Path, capsys):
    from eval.spaces import SpacesConfig
    from eval.spaces import run as eval_run

    cfg = _tiny(tmp_path)
    run(cfg)
    ecfg = config.from_dict(
        SpacesConfig,
        {
            "reach_model": str(cfg.model_path),
            "reach_fresh": 4000,
            "false_accept_samples": 30,
            "tradeoff_quantiles": [0.05],
            "ik": {"pos_tol": 1e-3, "rot_tol": 1e-2, "restarts": 2},
            "em_samples": 2000,
            "em_components": 4,
            "grasp_objects": [],  # the grasp half runs hold trials; it has tests of its own
            "out_dir": str(tmp_path / "eval"),
        },
    )
    metrics = eval_run(ecfg)
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == json.loads(
        (tmp_path / "eval" / "metrics.json").read_text()
    )
    assert metrics["reach_fresh_configs"] == 4000
    # The threshold is at 1% of the training samples, so about 1% of fresh reachable poses fall below it.
    assert 0.0 <= metrics["reach_outside_fraction"] < 0.05
    # the shell rejects no reachable pose, so the outside fraction is the density threshold's
    assert metrics["reach_fresh_infeasible"] == 0.0
    assert metrics["reach_outside_fraction"] == metrics["reach_outside_fraction_density"]
    assert metrics["reach_shell"]["r_min"] < metrics["reach_shell"]["r_max"]
    assert 0.0 <= metrics["reach_false_accept_rate_density_only"] <= 1.0
    assert 0.0 <= metrics["reach_false_accept_rate"] <= metrics["reach_false_accept_rate_filtered"] <= 1.0
    assert metrics["reach_tradeoff"][0]["quantile"] == 0.05
    assert metrics["em_n_iter"] == metrics["em_n_iter_sklearn"]
    assert metrics["em_mean_log_likelihood"] == pytest.approx(
        metrics["em_mean_log_likelihood_sklearn"], rel=5e-3
    )
    assert metrics["grasp_holdout_accept"] == {} and metrics["grasp_false_accept_rate"] == {}
