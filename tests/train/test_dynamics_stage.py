"""train.dynamics: grouped cross-validation, warm starts, and the whole stage on a tiny simulated dataset."""

import numpy as np
import pytest
import torch
import yaml

from torchcatch.config import from_dict, to_dict
from torchcatch.exceptions import ConfigError, DataError
from torchcatch.flight import BallisticModel, ObjectDynamics, forecast
from torchcatch.provenance import object_digest
from train.dynamics import DynamicsConfig, GridConfig, ensure_dataset, grid_search, physics_prior, run
from train.throws import DataConfig, dataset_differences

TINY_DATA = {
    "object": "bottle",
    "seed": 3,
    "n_train": 6,
    "n_test": 3,
    "progress": False,
    "throw": {"preset": "table1", "max_time": 1.0},
    "recording": {"rate_hz": 100.0},
}


@pytest.mark.parametrize("n_folds", [2, 3])
def test_grid_search_folds_keep_throws_whole(n_folds, rng):
    n_throws, per = 7, 9
    throw_id = torch.arange(n_throws).repeat_interleave(per)
    X = torch.as_tensor(rng.normal(size=(len(throw_id), 3)))
    Y = torch.stack([torch.sin(X[:, 0]), X[:, 1] * X[:, 2]], 1)
    grid = GridConfig(C=[0.5, 2.0], gamma=[0.3], epsilon=[0.1], folds=n_folds)
    sel = grid_search(X, Y, throw_id, grid, seed=1, progress=False)
    for f in range(n_folds):
        val = set(throw_id[sel.folds == f].tolist())
        train = set(throw_id[sel.folds != f].tolist())
        assert val and not val & train
    assert len(sel.candidates) == 2 and sel.best in [
        {k: c[k] for k in ("C", "gamma", "epsilon")} for c in sel.candidates
    ]
    assert sel.best_val_rmse == min(c["val_rmse"] for c in sel.candidates)


@pytest.mark.parametrize(
    ("grid", "message"),
    [
        ({"C": [1.0, -2.0]}, r"grid\.C: every value must be finite and > 0"),
        ({"gamma": []}, r"grid\.gamma: needs at least one value"),
        ({"epsilon": [-0.1]}, r"grid\.epsilon: every value must be finite and >= 0"),
        ({"folds": 1}, r"grid\.folds must be >= 2"),
    ],
)
def test_bad_grid_is_a_config_error(grid, message):
    with pytest.raises(ConfigError, match=message):
        from_dict(DynamicsConfig, {"grid": grid})


def test_unknown_object_is_a_config_error():
    with pytest.raises(Exception, match="unknown object 'botle'; known: bottle, box"):
        DynamicsConfig(object="botle")


def test_bad_prior_is_a_config_error():
    with pytest.raises(ConfigError, match="prior must be one of none, rigid_body, got 'rigid'"):
        DynamicsConfig(prior="rigid")
    with pytest.raises(ConfigError, match="prior 'rigid_body' needs inputs 'body'"):
        DynamicsConfig(prior="rigid_body", inputs="state")


def test_rigid_body_prior_is_the_objects_mjcf_rigid_body():
    from torchcatch.flight import RigidBodyModel
    from torchcatch.sim.objects import get_object

    assert physics_prior(DynamicsConfig(object="racket")) is None
    spec = get_object("racket")
    expected = RigidBodyModel(spec.inertia, spec.com_in_measurement).body_prior()
    assert torch.equal(physics_prior(DynamicsConfig(object="racket", prior="rigid_body")), expected)


@pytest.fixture(scope="module")
def stage(tmp_path_factory):
    root = tmp_path_factory.mktemp("stage")
    data_cfg = root / "data.yaml"
    data_cfg.write_text(yaml.safe_dump(TINY_DATA))
    cfg = from_dict(
        DynamicsConfig,
        {
            "object": "bottle",
            "data_dir": str(root / "data"),
            "data_config": str(data_cfg),
            "max_samples": 240,
            "prior": "rigid_body",  # as the shipped configs
            "model_dir": str(root / "models"),
            "grid": {"C": [1.0, 4.0], "gamma": [0.03, 0.1], "epsilon": [0.1], "folds": 2},
            "trainer": {"iters_per_step": 50, "log_dir": str(root / "runs"), "progress_bar": False},
        },
    )
    return cfg, run(cfg)


@pytest.mark.slow
def test_stage_writes_model_and_logs(stage):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg, summary = stage
    assert (cfg.dataset_path / "manifest.json").is_file()  # generated because it was missing
    model = ObjectDynamics.load(summary["model_path"], object_name="bottle")
    assert model.hparams == summary["best"]
    assert torch.equal(model.prior, physics_prior(cfg))  # the SVRs were fitted to the residual of this prior
    assert summary["best"] in [{k: c[k] for k in ("C", "gamma", "epsilon")} for c in summary["candidates"]]
    assert len(summary["candidates"]) == 4 and summary["grid_converged"]
    folds, throws = torch.tensor(summary["folds"]), torch.tensor(summary["throw_id"])
    for f in range(cfg.grid.folds):  # the folds the stage used: no throw on both sides
        assert not set(throws[folds == f].tolist()) & set(throws[folds != f].tolist())
    assert summary["final_steps"] >= 1 and 0 < summary["n_samples"] <= 240
    events = EventAccumulator(summary["log_dir"])
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"grid/val_rmse", "grid/best_C", "grid/best_gamma", "grid/best_epsilon"} <= tags
    n_out = model.regressor.n_outputs  # 6 body accelerations (inputs: body, the default), 7 for inputs: state
    assert n_out == (6 if model.inputs == "body" else 7)
    assert {f"svr/{k}/{d}" for k in ("objective", "kkt_violation", "n_support") for d in range(n_out)} <= tags
    assert len(events.Scalars("grid/val_rmse")) == 4
    assert events.Scalars("grid/best_C")[0].value == pytest.approx(summary["best"]["C"])
    kkt = [e.value for e in events.Scalars("svr/kkt_violation/0")]
    assert kkt[-1] < cfg.trainer.tol <= kkt[0]  # the loop ran the solver to its tolerance


def test_dataset_differences_name_each_setting_and_the_object_model():
    cfg = from_dict(DataConfig, TINY_DATA)
    manifest = {"config": to_dict(cfg), "object_model": object_digest("bottle")}
    assert dataset_differences(manifest, cfg) == []
    more = from_dict(DataConfig, {**TINY_DATA, "n_train": 60, "out_dir": "elsewhere", "progress": True})
    assert dataset_differences(manifest, more) == []  # the same throws, more of them, elsewhere
    other = from_dict(DataConfig, {**TINY_DATA, "seed": 4, "recording": {"rate_hz": 240.0}})
    assert dataset_differences(manifest, other) == [
        "recording.rate_hz: 100.0 there, 240.0 now",
        "seed: 3 there, 4 now",
    ]
    old = {"config": to_dict(cfg)}  # a dataset of an older version, or of an edited MJCF
    assert dataset_differences(old, cfg) == [
        "the bottle's MJCF (torchcatch/sim/assets/objects) is not the one its throws were simulated with"
    ]


@pytest.mark.slow
def test_a_dataset_of_other_settings_is_refused_and_kept(stage, tmp_path):
    cfg, _ = stage
    manifest = (cfg.dataset_path / "manifest.json").read_bytes()
    assert ensure_dataset(cfg) == cfg.dataset_path  # the same settings: used as it is
    other = tmp_path / "data.yaml"
    other.write_text(yaml.safe_dump({**TINY_DATA, "seed": 5}))
    with pytest.raises(
        DataError, match=r"holds other throws than .*data.yaml makes \(seed: 3 there, 5 now\): remove"
    ):
        ensure_dataset(from_dict(DynamicsConfig, {**to_dict(cfg), "data_config": str(other)}))
    assert (cfg.dataset_path / "manifest.json").read_bytes() == manifest


@pytest.mark.slow
def test_trained_model_beats_ballistic_at_0_1s(stage):
    from torchcatch.data.dataset import load_recordings

    cfg, summary = stage
    model = ObjectDynamics.load(summary["model_path"], object_name="bottle")
    errs = {"svr": [], "ballistic": []}
    for rec in load_recordings(cfg.dataset_path, "test"):
        steps = round(0.1 * rec.rate_hz)
        k = np.arange(0, len(rec.true_t) - steps, 5)
        zeta0 = torch.as_tensor(np.concatenate([rec.true_xi[k], rec.true_xi_dot[k]], 1))
        truth = torch.as_tensor(rec.true_xi[k + steps, :3])
        for name, m in (("svr", model), ("ballistic", BallisticModel())):
            end = forecast(m, zeta0, 0.1, dt=0.01).zeta[:, -1, :3]
            errs[name].append((end - truth).norm(dim=1))
    svr, ballistic = (float(torch.cat(errs[n]).mean()) for n in ("svr", "ballistic"))
    assert svr < 0.7 * ballistic, (svr, ballistic)


@pytest.mark.parametrize("name", ["bottle", "water_bottle", "box", "hammer", "racket"])
def test_shipped_model_was_trained_with_the_shipped_config(name):
    import json

    from safetensors import safe_open

    from torchcatch import config

    cfg = config.load(DynamicsConfig, f"configs/dynamics/{name}.yaml")
    with safe_open(f"models/dynamics/{name}.safetensors", "pt") as f:
        header = json.loads(f.metadata()["torchcatch"])
    # Through the config class: a key added since the model was trained counts at its default.
    shipped, trained = config.to_dict(cfg), config.to_dict(config.from_dict(DynamicsConfig, header["config"]))
    # Everything that decides the data, the samples and the fit (not logging or progress bars).
    for key in ("object", "seed", "data_config", "max_train_throws", "max_samples", "stride", "inputs", "prior",
                "preprocess", "grid"):  # fmt: skip
        assert trained[key] == shipped[key], f"{name}: models/dynamics was trained with another {key!r}"
    assert header["meta"]["object"] == name
