"""The motion stage end to end on a tiny config: demonstrations, SEDS and CDS fits, files, checks."""

from __future__ import annotations

import json

import pytest
import torch

from torchcatch import config
from torchcatch.ds import SEDS
from torchcatch.exceptions import ConfigError, ConvergenceError
from train.base import TrainerConfig
from train.motion import MotionStageConfig, SEDSOptions, _checked_save, fit_seds, load_cds, rollout, run

torch.set_num_threads(1)

SMALL_SEDS = {"n_components": 2, "objective": "mse", "max_outer": 8, "max_inner": 50}


def _tiny(tmp_path, **over) -> MotionStageConfig:
    data = {
        "demos": {"n_demos": 3, "n_candidates": 30, "duration": [0.2, 0.3], "settle": 0.1, "rate": 125.0,
                  "source": "sample", "seed": 3},
        "cache": str(tmp_path / "demos.npz"),
        "subsample": 2,
        "position": SMALL_SEDS,
        "orientation": SMALL_SEDS,
        "fingers": {"slave": {**SMALL_SEDS, "n_components": 1}, "inference_components": 2, "inference_iters": 50},
        "check": {"timing_targets": 1, "desired_times": [0.5], "jump": 0.1},
        "model_dir": str(tmp_path / "models"),
        "trainer": {"log_dir": str(tmp_path / "runs"), "progress_bar": False},
        "seed": 1,
        **over,
    }  # fmt: skip
    return config.from_dict(MotionStageConfig, data)


@pytest.mark.slow
def test_stage_runs_end_to_end_and_reruns_from_the_cache(tmp_path, monkeypatch):
    summary = run(_tiny(tmp_path))
    assert summary["demos"]["n_demos"] == 3 and not summary["demos"]["from_cache"]
    models = tmp_path / "models"
    for name in ("position", "orientation", "fingers_slave", "fingers_inference"):
        assert (models / f"{name}.safetensors").is_file(), name
    (version,) = (tmp_path / "runs" / "motion" / "iiwa").iterdir()
    for name in (
        "demonstrations.png",
        "position.png",
        "orientation.png",
        "fingers.png",
        "timing.png",
        "summary.json",
    ):
        assert (version / name).is_file(), name
    events = [p for p in version.iterdir() if p.name.startswith("events.out.tfevents")]
    assert events and sum(p.stat().st_size for p in events) > 1000
    assert json.loads((version / "summary.json").read_text())["models"]["position"]["n_components"] == 2
    for name in ("position", "orientation"):
        report = summary["models"][name]
        assert report["worst_violation"] <= 1e-3 and report["max_eigenvalue"] < 0  # feasibility_tol
        assert report["rollout_reached_fraction"] == 1.0
    # A loaded model is stable (load checks the constraints) and its rollouts reach the attractor.
    position = SEDS.load(models / "position.safetensors")
    assert (position.check_constraints() < 0).all()
    starts = torch.tensor([[0.3, -0.2, 0.25], [-0.4, 0.3, -0.1]], dtype=torch.float64)
    assert rollout(position, starts, 0.002, 3000)[-1].norm(dim=-1).max() < 0.01
    cds = load_cds(models)
    out = cds.rollout(starts, torch.ones(2, 1, dtype=torch.float64))
    assert out.converged and out.xi_f[-1].abs().max() < 0.01 and out.xi_h[-1].norm(dim=-1).max() < 0.01
    fingers = summary["models"]["fingers"]
    assert fingers["cds_converged"] and fingers["inference"]["output_at_psi_0"] == 0.0
    # The toy model (3 reaches, K = 2) is not asked to meet the timing target; the shipped one is.
    assert summary["timing"]["n_runs"] == 2 and "time_error_max_s" in summary["timing"]

    again = run(_tiny(tmp_path, models=["orientation"], plots=False))
    assert again["demos"]["from_cache"] and set(again["models"]) == {"orientation"}
    # demonstrations of another arm or hand model (its MJCF changed) are made again, though the settings are the same
    monkeypatch.setattr("torchcatch.provenance.arm_digest", lambda robot, hand: "another model")
    assert not run(_tiny(tmp_path, models=["orientation"], plots=False))["demos"]["from_cache"]


def test_a_fit_that_violates_the_constraints_is_not_saved(tmp_path):
    # A demonstration that first moves away from the attractor asks for an unstable local gain; one
    # outer iteration with a tiny penalty leaves that component infeasible.
    t = torch.linspace(0, 1, 60, dtype=torch.float64)[:, None]
    x = 1 + torch.sin(torch.pi * t) - t
    v = torch.gradient(x[:, 0], spacing=(t[:, 0],))[0][:, None]
    opts = SEDSOptions(n_components=2, objective="mse", max_outer=1, max_inner=200, penalty=1e-8)
    model = fit_seds("bad", [x], [v], opts, TrainerConfig(log_dir=tmp_path, progress_bar=False), None)
    assert model.fit_info.max_eigenvalue > 0
    path = tmp_path / "bad.safetensors"
    with pytest.raises(ConvergenceError, match="bad SEDS was not saved to .*stability constraint violated"):
        _checked_save(model, "bad", path, {})
    assert not path.exists()


def test_stage_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="unknown choice 'hand'"):
        _tiny(tmp_path, models=["position", "hand"])
    with pytest.raises(ConfigError, match="lists a model twice"):
        _tiny(tmp_path, models=["position", "position"])
    with pytest.raises(ConfigError, match="'subsample' must be >= 1"):
        _tiny(tmp_path, subsample=0)
    with pytest.raises(ConfigError, match="need 0 < feasibility_tol < margin"):
        _tiny(tmp_path, position={"margin": 1e-5})


def test_fingers_alone_need_a_position_model(tmp_path):
    cfg = _tiny(tmp_path, models=["fingers"], plots=False)
    with pytest.raises(ConfigError, match="train 'position' first"):
        run(cfg)
