"""eval.prediction on a tiny dataset: documented metric keys, figures, and bad model files."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from eval.prediction import MODELS, SLIDING, PredictionEvalConfig, run
from torchcatch.config import from_dict
from torchcatch.exceptions import ConfigError, ModelFileError
from torchcatch.flight import ObjectDynamics
from train.dynamics import DynamicsConfig, load_samples

TINY_DATA = {
    "object": "bottle",
    "seed": 5,
    "n_train": 3,
    "n_test": 2,
    "progress": False,
    "throw": {"preset": "table1", "max_time": 1.0},
    "recording": {"rate_hz": 100.0},
}


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("pred")
    (root / "data.yaml").write_text(yaml.safe_dump(TINY_DATA))
    dcfg = DynamicsConfig(object="bottle", data_dir=str(root / "data"), data_config=str(root / "data.yaml"),
                          max_samples=150)  # fmt: skip
    s = load_samples(dcfg)
    model = ObjectDynamics.fit(s.zeta, s.target, C=1.0, gamma=0.05, epsilon=0.1)
    model.save(root / "models" / "bottle.safetensors", "bottle", config={"max_samples": 150})
    cfg = {
        "objects": ["bottle"],
        "plot_object": "bottle",
        "model_dir": str(root / "models"),
        "data_dir": str(root / "data"),
        "data_config": str(root / "data.yaml"),
        "n_test": 1,
        "horizons": [0.1, 0.2],
        "curve_lead_s": 0.2,
        "curve_step_frames": 10,
        "train_throws": [],
        "out_dir": str(root / "out"),
    }
    return root, cfg


@pytest.mark.slow
def test_metrics_have_documented_keys(setup):
    root, raw = setup
    metrics = run(from_dict(PredictionEvalConfig, raw))
    on_disk = json.loads((root / "out" / "metrics.json").read_text())
    for m in (m for m in MODELS if m != SLIDING):  # the bottle has no sliding mass
        for key, bound in (("pos_err_m", 5.0), ("ori_err_deg", 180.0)):  # metres and degrees
            assert set(on_disk["bottle"][m][key]) == {"0.1", "0.2"}
            values = list(metrics["bottle"][m][key].values())
            assert all(0 <= v <= bound for v in values)
        assert on_disk["bottle"][m]["n_throws"]["0.1"] == 1
        from_true = on_disk["bottle"][m]["from_true_state"]
        assert set(from_true["pos_err_m"]) == {"0.1", "0.2"} and from_true["n_starts"]["0.1"] > 1
        assert ("state_parts" in on_disk["bottle"][m]) == (m == "svr")  # the learned model's study only
    parts = on_disk["bottle"]["svr"]["state_parts"]
    assert sum(parts["n_starts"]) > 1 and set(parts["pos_err_m_median"]) == {
        "filter", "true_velocity", "true_quat_rate", "true_rates", "true_state"
    }  # fmt: skip
    assert (root / "out" / "fig12_prediction_error.png").stat().st_size > 0
    assert (root / "out" / "fig13_bottle.png").stat().st_size > 0
    assert "svr_beats_baselines_every_horizon" in on_disk["targets"]


def _small_model() -> ObjectDynamics:
    gen = torch.Generator().manual_seed(0)
    zeta = torch.randn(30, 14, generator=gen, dtype=torch.float64)
    return ObjectDynamics.fit(zeta, torch.randn(30, 7, generator=gen, dtype=torch.float64), 1.0, 0.1, 0.1)


def _raw(tmp_path: Path) -> dict:
    return {
        "objects": ["bottle"],
        "plot_object": "bottle",
        "model_dir": str(tmp_path),
        "out_dir": str(tmp_path / "o"),
    }


def test_model_for_another_object_is_rejected_before_writing(tmp_path):
    _small_model().save(tmp_path / "bottle.safetensors", "racket")  # a racket model under the bottle's name
    cfg = from_dict(PredictionEvalConfig, _raw(tmp_path))
    with pytest.raises(ModelFileError, match="made for object 'racket', expected 'bottle'"):
        run(cfg)
    assert not (tmp_path / "o").exists()


def test_model_of_another_format_version_is_rejected_before_writing(tmp_path):
    src = _small_model().save(tmp_path / "src.safetensors", "bottle")
    with safe_open(str(src), framework="pt") as f:
        meta = f.metadata()
    header = json.loads(meta["torchcatch"])
    header["format_version"] = 99
    save_file(
        load_file(str(src)), str(tmp_path / "bottle.safetensors"), metadata={"torchcatch": json.dumps(header)}
    )
    cfg = from_dict(PredictionEvalConfig, _raw(tmp_path))
    with pytest.raises(ModelFileError, match="format version 99"):
        run(cfg)
    assert not (tmp_path / "o").exists()


def test_bad_config_names_the_problem():
    with pytest.raises(Exception, match="plot_object 'box' is not one of the evaluated objects"):
        PredictionEvalConfig(objects=["bottle"], plot_object="box")
    with pytest.raises(ConfigError, match="sliding_mass: 'bottle' has no internal joints"):
        PredictionEvalConfig(objects=["bottle"], plot_object="", sliding_mass={"bottle": "box"})
    with pytest.raises(ConfigError, match="the air model of 'water_bottle' must be a rigid object"):
        PredictionEvalConfig(
            objects=["water_bottle"], plot_object="", sliding_mass={"water_bottle": "water_bottle"}
        )
    with pytest.raises(ConfigError, match="'hammer' is not one of the evaluated objects"):
        PredictionEvalConfig(objects=["water_bottle"], plot_object="", sliding_mass={"hammer": "bottle"})


def test_sliding_mass_model_is_filtered_and_forecast_in_its_own_state(tmp_path):
    """The water bottle's svr_sliding_mass: its 20-D filter and forecasts through the same error functions."""
    from eval.prediction import forecast_errors, make_filter, sliding_models, true_state_errors
    from torchcatch.data.recording import RecordingConfig, simulate_recording
    from torchcatch.flight import SlidingMassEKF
    from torchcatch.sim.throws import ThrowConfig

    cfg = PredictionEvalConfig(
        objects=["water_bottle"], plot_object="", sliding_mass={"water_bottle": "bottle"}, horizons=[0.1],
        catch_center=(-0.55, 0.0, 0.79), true_state_every_s=0.1,
    )  # fmt: skip
    with pytest.raises(ConfigError, match="'box' has another shell"):
        sliding_models(dataclasses.replace(cfg, sliding_mass={"water_bottle": "box"}))
    model = sliding_models(cfg)["water_bottle"]
    assert isinstance(make_filter(model, cfg), SlidingMassEKF)
    rec, _ = simulate_recording(
        "water_bottle", ThrowConfig(preset="table1"), RecordingConfig(), np.random.default_rng(5)
    )
    errs = forecast_errors(model, rec, len(rec.true_t) // 2, [24], cfg)
    pos, ori = errs[24]
    assert 0.0 < pos < 0.05 and 0.0 < ori < 30.0
    out = true_state_errors(model, [rec], cfg)
    assert out["n_starts"]["0.1"] > 3 and out["pos_err_m"]["0.1"] < 0.03


def test_true_state_errors_measure_the_model_alone_at_each_horizon() -> None:
    """A parabola with 1 m/s^2 more than gravity along x: the ballistic forecast from its true state is
    off by exactly a t^2 / 2 at horizon t, whatever the start, and the orientation (no spin) not at all."""
    import numpy as np

    from eval.prediction import true_state_errors
    from torchcatch.data.recording import Recording
    from torchcatch.flight import BallisticModel

    rate, extra = 100.0, 1.0
    t = np.arange(80) / rate
    a = np.array([extra, 0.0, -9.81])
    p0, v0 = np.array([-2.5, 0.1, 0.8]), np.array([5.0, 0.2, 3.0])
    pos = p0 + np.outer(t, v0) + 0.5 * np.outer(t**2, a)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    xi = np.concatenate([pos, quat], axis=1)
    xi_dot = np.concatenate([v0 + np.outer(t, a), np.zeros((len(t), 4))], axis=1)
    rec = Recording("bottle", rate, t, pos, quat, np.ones(len(t), bool), t, xi, xi_dot, np.zeros_like(xi),
                    np.zeros((len(t), 3)), pos, None)  # fmt: skip
    cfg = PredictionEvalConfig(
        objects=["bottle"], plot_object="", horizons=[0.1, 0.3], true_state_every_s=0.05
    )
    out = true_state_errors(BallisticModel(), [rec], cfg)
    for h in (0.1, 0.3):
        assert out["pos_err_m"][f"{h:g}"] == pytest.approx(0.5 * extra * h**2, rel=1e-6)
        assert out["pos_err_m_median"][f"{h:g}"] == pytest.approx(0.5 * extra * h**2, rel=1e-6)
        assert out["ori_err_deg"][f"{h:g}"] < 1e-6
    # starts every 5 frames (0, 5, ..., 75) with a true pose h later: 70 / 5 = 14 of 16 at 0.1 s, 10 at 0.3 s
    assert out["n_starts"] == {"0.1": 14, "0.3": 10}
    with pytest.raises(ConfigError, match=r"true_state_every_s must be >= 0 \(0: none\), got -1"):
        PredictionEvalConfig(true_state_every_s=-1.0)


def test_scaling_study_fits_with_the_shipped_models_prior(setup, monkeypatch):
    import eval.prediction as prediction
    from torchcatch.flight import RigidBodyModel
    from torchcatch.sim.objects import get_object

    root, cfg = setup
    spec = get_object("bottle")
    prior = RigidBodyModel(spec.inertia, spec.com_in_measurement).body_prior()
    dcfg = DynamicsConfig(object="bottle", data_dir=str(root / "data"), data_config=str(root / "data.yaml"),
                          max_samples=150)  # fmt: skip
    s = load_samples(dcfg)
    shipped = ObjectDynamics.fit(s.zeta, s.target, C=1.0, gamma=0.05, epsilon=0.1, inputs="body", prior=prior)
    path = shipped.save(root / "prior_models" / "bottle.safetensors", "bottle", config={"max_samples": 150})
    fitted = []  # the models the study evaluates (their errors are not what this test is about)
    monkeypatch.setattr(
        prediction, "evaluate_object", lambda n, m, r, c: (fitted.append(m["svr"]), ({"svr": {}}, {}))[1]
    )
    pcfg = from_dict(
        PredictionEvalConfig,
        {
            **cfg,
            "model_dir": str(path.parent),
            "train_throws": [2, 3],
            "scaling_data_dir": str(root / "data"),
        },
    )
    out = prediction.scaling_study(pcfg, "bottle", shipped, [])
    assert list(out) == ["2", "3"] and len(fitted) == 2
    for model in fitted:  # the shipped model's inputs, hyperparameters and prior, on fewer throws
        assert model.inputs == "body" and model.hparams == shipped.hparams
        assert torch.equal(model.prior, prior)


def test_state_parts_split_the_filters_error_from_the_models() -> None:
    """A drag-free parabola measured with 1 mm noise, filtered and forecast with the ballistic model (the exact
    physics here): from the true state the forecast is exact, and from the filter's pose with the true rates
    it is off by exactly the filter's position error at the start (and its orientation error, no spin)."""
    from eval.prediction import STATE_PARTS, filter_states, state_part_errors
    from torchcatch.data.recording import Recording
    from torchcatch.flight import BallisticModel
    from torchcatch.geometry import quat_angle_between

    rate = 100.0
    t = np.arange(90) / rate
    g = np.array([0.0, 0.0, -9.81])
    p0, v0 = np.array([-2.5, 0.1, 0.8]), np.array([5.0, 0.2, 3.0])
    pos = p0 + np.outer(t, v0) + 0.5 * np.outer(t**2, g)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    xi = np.concatenate([pos, quat], axis=1)
    xi_dot = np.concatenate([v0 + np.outer(t, g), np.zeros((len(t), 4))], axis=1)
    noisy = pos + np.random.default_rng(0).normal(0.0, 1e-3, pos.shape)
    rec = Recording("bottle", rate, t, noisy, quat, np.ones(len(t), bool), t, xi, xi_dot, np.zeros_like(xi),
                    np.zeros((len(t), 3)), pos, None)  # fmt: skip
    cfg = PredictionEvalConfig(objects=["bottle"], plot_object="", state_parts_horizon=0.2,
                               state_parts_every_frames=5, state_parts_bins=[0.1, 0.3])  # fmt: skip
    model = BallisticModel()
    out = state_part_errors(model, [rec], cfg)
    assert out["bins_s"] == [[0.0, 0.1], [0.1, 0.3], [0.3, None]]
    # starts every 5 frames with a true pose 20 frames later (0, 5, ..., 65), from the filter's start (frame 2)
    cuts = list(range(5, 70, 5))
    assert sum(out["n_starts"]) == len(cuts) and all(n > 0 for n in out["n_starts"])
    assert set(out["pos_err_m_median"]) == set(STATE_PARTS)
    assert max(out["pos_err_m_median"]["true_state"]) < 1e-9
    assert max(out["ori_err_deg_median"]["true_state"]) < 1e-6
    states = filter_states(model, rec, cuts, cfg)
    since = np.array([t[k] for k in cuts])
    off = np.array([float(np.linalg.norm(states[k][:3].numpy() - pos[k])) for k in cuts])
    ang = np.array(
        [float(np.degrees(quat_angle_between(states[k][3:7], torch.as_tensor(quat[k])))) for k in cuts]
    )
    for i, (lo, hi) in enumerate([(0.0, 0.1), (0.1, 0.3), (0.3, np.inf)]):
        m = (since >= lo) & (since < hi)
        assert out["pos_err_m_median"]["true_rates"][i] == pytest.approx(float(np.median(off[m])), rel=1e-6)
        assert out["ori_err_deg_median"]["true_rates"][i] == pytest.approx(float(np.median(ang[m])), abs=1e-6)
    # the filter's own state is worse than with the true rates once its velocity is off (1 mm noise at 100 Hz)
    assert out["velocity_err_m_s"][0] > 0 and out["pos_err_m_median"]["filter"][0] > 0
    with pytest.raises(ConfigError, match=r"state_parts_bins must be increasing positive seconds"):
        PredictionEvalConfig(state_parts_bins=[0.3, 0.1])
    with pytest.raises(ConfigError, match=r"state_parts_horizon must be >= 0 seconds \(0: none\), got -1"):
        PredictionEvalConfig(state_parts_horizon=-1.0)
