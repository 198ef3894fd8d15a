"""The graspable-space stage end to end on a tiny config: demonstrations, BIC sweep, model file, figures."""

import json
import math

import numpy as np
import pytest
import torch

from torchcatch import config
from torchcatch.catching.graspable import GraspableSpace
from torchcatch.exceptions import ConfigError, UnknownNameError
from torchcatch.mixtures import GaussianMixture
from train.graspable import GraspStageConfig, run, split_holdout, unscale_mixture


def _tiny(tmp_path, **over):
    data = {
        "object": "hammer",
        "sampling": {
            "along": [0.2, 0.8],
            "roll_deg": [-20, 20],
            "gap": [0.002, 0.01],
            "palm_offset": [0.0, 0.03],
        },
        "trial": {"duration": 0.1},
        "collect": {
            "n_accept": 10,
            "cache_dir": str(tmp_path / "grasps"),
            "workers": 1,
            "batch_size": 8,
            "progress": False,
        },
        "holdout_fraction": 0.2,
        "gmm": {"components": [1, 2], "reg_covar": 1e-4, "max_iter": 50},
        "model_path": str(tmp_path / "models" / "hammer.safetensors"),
        "n_false_accept": 2,
        "trainer": {"log_dir": str(tmp_path / "runs"), "progress_bar": False},
        "seed": 1,
        **over,
    }
    return config.from_dict(GraspStageConfig, data)


@pytest.mark.slow
def test_stage_runs_end_to_end_and_reruns_from_the_cache(tmp_path):
    summary = run(_tiny(tmp_path))
    assert summary["n_accepted"] == 10 and summary["n_train"] == 8 and summary["n_held_out"] == 2
    assert summary["n_components"] in (1, 2) and len(summary["bic_table"]) == 2
    assert summary["n_components"] == min(summary["bic_table"], key=lambda r: r["bic"])["K"]
    assert 0.0 <= summary["grasp_holdout_accept"] <= 1.0
    assert summary["grasp_false_accept_rate"] in (0.0, 0.5, 1.0)
    assert summary["train_accept_fraction"] >= 0.875  # 8 training grasps: at most one below the 1% quantile
    run_dir = tmp_path / "runs" / "grasp" / "hammer"
    (version,) = run_dir.iterdir()
    for name in ("bic.png", "contours.png", "summary.json", "held_out.npy"):
        assert (version / name).is_file(), name
    assert json.loads((version / "summary.json").read_text())["n_components"] == summary["n_components"]
    assert any(p.name.startswith("events.out.tfevents") for p in version.iterdir())
    space = GraspableSpace.load(tmp_path / "models" / "hammer.safetensors", "hammer")
    assert space.n_components == summary["n_components"]
    held_out = np.load(version / "held_out.npy")
    assert float(space.accepts(held_out).double().mean()) == pytest.approx(summary["grasp_holdout_accept"])
    again = run(_tiny(tmp_path, n_false_accept=0, plot_slices=False))
    assert again["from_cache"] == again["n_tried"] == summary["n_tried"]
    assert again["n_components"] == summary["n_components"]
    assert again["log_threshold"] == pytest.approx(summary["log_threshold"], abs=1e-9)


def test_stage_config_errors(tmp_path):
    with pytest.raises(UnknownNameError, match="unknown object 'botle'; known: bottle, box"):
        _tiny(tmp_path, object="botle")
    with pytest.raises(ConfigError, match=r"more components than the 8 training grasps"):
        _tiny(tmp_path, gmm={"components": [2, 9]})
    with pytest.raises(ConfigError, match=r"'holdout_fraction' must be in \(0, 1\)"):
        _tiny(tmp_path, holdout_fraction=1.0)
    with pytest.raises(ConfigError, match="unknown key"):
        _tiny(tmp_path, samplng={})


def test_split_is_seeded_and_disjoint():
    eta = np.arange(90, dtype=float).reshape(10, 9)
    train, held = split_holdout(eta, 0.2, seed=4)
    assert train.shape == (8, 9) and held.shape == (2, 9)
    assert sorted(np.concatenate([train, held])[:, 0].tolist()) == eta[:, 0].tolist()
    train2, held2 = split_holdout(eta, 0.2, seed=4)
    np.testing.assert_array_equal(held, held2)


def test_unscaled_mixture_is_the_same_density_in_metres():
    gen = torch.Generator().manual_seed(0)
    eta = torch.randn(400, 9, generator=gen, dtype=torch.float64) * torch.tensor(
        [0.02] * 3 + [0.3] * 6, dtype=torch.float64
    )
    S = torch.tensor([10.0] * 3 + [1.0] * 6, dtype=torch.float64)
    scaled = GaussianMixture(2, seed=0)
    scaled.fit(eta * S)
    metres = unscale_mixture(scaled, 10.0)
    # p_eta(eta) = p_y(S eta) |det S|, det S = 10^3.
    torch.testing.assert_close(
        metres.log_prob(eta), scaled.log_prob(eta * S) + 3 * math.log(10.0), rtol=0, atol=1e-9
    )


@pytest.mark.parametrize("name", ["bottle", "water_bottle", "box", "hammer", "racket"])
def test_shipped_model_was_trained_with_the_shipped_config(name):
    from torchcatch.io import load_model

    cfg = config.load(GraspStageConfig, f"configs/grasp/{name}.yaml")
    _, header = load_model(cfg.model_path, kind="grasp_gmm", expect={"object": name})
    shipped, trained = config.to_dict(cfg), header["config"]
    # Everything that decides the demonstrations, the fit and the threshold (not workers or logging).
    for key in (
        "sampling",
        "trial",
        "gmm",
        "position_scale",
        "threshold_quantile",
        "holdout_fraction",
        "seed",
    ):
        assert trained[key] == shipped[key], key
    assert trained["collect"]["n_accept"] == shipped["collect"]["n_accept"]
    space = GraspableSpace.load(cfg.model_path, name)
    assert space.n_components <= 15  # the planner multiplies it with the reach mixture
    assert space.threshold_quantile == cfg.threshold_quantile
