"""Datasets on disk: round trips, atomic writes, manifest checks, split by throw; the generator entry point."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from torchcatch.config import from_dict
from torchcatch.data.dataset import (
    DatasetWriter,
    ThrowSamples,
    load_recording,
    load_recordings,
    load_trajectories,
    read_manifest,
    save_recording,
    split_throws,
)
from torchcatch.data.recording import RecordingConfig, simulate_recording
from torchcatch.exceptions import ConfigError, DataError, UnknownNameError
from torchcatch.sim.throws import ThrowConfig
from train.throws import DataConfig, run


def _rec(seed: int = 0):
    return simulate_recording(
        "bottle", ThrowConfig(max_time=0.4), RecordingConfig(), np.random.default_rng(seed)
    )[0]


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_recording_round_trip(tmp_path: Path) -> None:
    rec = _rec()
    back = load_recording(save_recording(tmp_path / "r.npz", rec))
    assert back.object == "bottle" and back.rate_hz == rec.rate_hz
    for name in (
        "t",
        "pos",
        "quat",
        "observed",
        "true_t",
        "true_xi",
        "true_xi_dot",
        "true_xi_ddot",
        "true_com",
    ):
        assert np.array_equal(getattr(back, name), getattr(rec, name)), name
    assert np.array_equal(back.init.w0, rec.init.w0)


def test_writer_writes_manifest_and_files(tmp_path: Path) -> None:
    root = tmp_path / "data" / "bottle"
    with DatasetWriter(root, {"object": "bottle", "seed": 3}) as w:
        w.add("train", _rec(0))
        w.add("train", _rec(1))
        w.add("test", _rec(2))
    manifest = read_manifest(root, expect_object="bottle")
    assert manifest["counts"] == {"train": 2, "test": 1} and manifest["seed"] == 3
    assert manifest["files"]["train"] == ["train/0000.npz", "train/0001.npz"]
    assert len(load_recordings(root, "train")) == 2
    assert [p.name for p in root.parent.iterdir()] == ["bottle"]  # no temporary folder left


def test_a_failing_run_leaves_the_old_dataset_intact(tmp_path: Path) -> None:
    root = tmp_path / "bottle"
    with DatasetWriter(root, {"object": "bottle"}) as w:
        w.add("train", _rec(0))
    before = _files(root)
    with pytest.raises(RuntimeError, match="simulated crash"), DatasetWriter(root, {"object": "bottle"}) as w:
        w.add("train", _rec(1))
        w.add("train", _rec(2))
        raise RuntimeError("simulated crash")
    assert _files(root) == before
    assert [p.name for p in tmp_path.iterdir()] == ["bottle"]


def test_a_failing_generator_run_leaves_the_old_dataset_intact(tmp_path: Path) -> None:
    cfg = from_dict(DataConfig, {"object": "box", "n_train": 2, "n_test": 1, "out_dir": str(tmp_path),
                                 "progress": False, "throw": {"max_time": 0.3}})  # fmt: skip
    run(cfg)
    before = _files(tmp_path / "box")
    # A visibility range nothing enters: every draw fails, so the run fails after writing nothing.
    bad = from_dict(DataConfig, {"object": "box", "n_train": 2, "n_test": 1, "out_dir": str(tmp_path),
                                 "progress": False, "throw": {"max_time": 0.01},
                                 "recording": {"visibility_range_m": 0.1}})  # fmt: skip
    with pytest.raises(DataError, match="never came within 0.1 m of the robot"):
        run(bad)
    assert _files(tmp_path / "box") == before
    assert [p.name for p in tmp_path.iterdir()] == ["box"]


def test_generator_is_seeded_and_writes_the_manifest(tmp_path: Path) -> None:
    base = {"object": "hammer", "n_train": 2, "n_test": 1, "progress": False, "throw": {"max_time": 0.3},
            "recording": {"rate_hz": 100.0}}  # fmt: skip
    a = run(from_dict(DataConfig, {**base, "out_dir": str(tmp_path / "a")}))
    run(from_dict(DataConfig, {**base, "out_dir": str(tmp_path / "b")}))
    assert a["n_train"] == 2 and Path(a["path"]) == tmp_path / "a" / "hammer"
    ra, rb = (
        load_recordings(tmp_path / "a" / "hammer", "train"),
        load_recordings(tmp_path / "b" / "hammer", "train"),
    )
    assert all(np.array_equal(x.pos, y.pos) for x, y in zip(ra, rb, strict=True))
    assert not np.array_equal(ra[0].pos[:5], ra[1].pos[:5])  # different throws
    manifest = json.loads((tmp_path / "a" / "hammer" / "manifest.json").read_text())
    assert manifest["format_version"] == 1 and manifest["object"] == "hammer" and manifest["rate_hz"] == 100.0
    assert manifest["noise"]["position_m"] == RecordingConfig().position_noise_m and manifest["seed"] == 0
    assert manifest["config"]["throw"]["preset"] == "paper_sim" and manifest["sim_timestep_s"] == 0.002


def test_generator_config_errors() -> None:
    with pytest.raises(UnknownNameError, match="unknown object 'botle'"):
        from_dict(DataConfig, {"object": "botle"})
    with pytest.raises(ConfigError, match="unknown key 'n_trian'"):
        from_dict(DataConfig, {"n_trian": 3})
    with pytest.raises(ConfigError, match="preset 'table1' has no ranges for object 'hammer'"):
        run(from_dict(DataConfig, {"object": "hammer", "throw": {"preset": "table1"}, "progress": False}))


def test_manifest_checks(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="no throw dataset at"):
        read_manifest(tmp_path)
    root = tmp_path / "bottle"
    with DatasetWriter(root, {"object": "bottle"}) as w:
        w.add("train", _rec(0))
    with pytest.raises(DataError, match="dataset of object 'bottle', expected 'box'"):
        read_manifest(root, expect_object="box")
    manifest = json.loads((root / "manifest.json").read_text())
    (root / "manifest.json").write_text(json.dumps({**manifest, "format_version": 99}))
    with pytest.raises(DataError, match="format version 99, this torchcatch reads 1"):
        read_manifest(root)


def test_samples_remember_their_throw(tmp_path: Path) -> None:
    root = tmp_path / "bottle"
    with DatasetWriter(root, {"object": "bottle"}) as w:
        for i in range(3):
            w.add("train", _rec(i))
    throws = load_trajectories(root, "train")
    data = ThrowSamples(throws)
    assert data.n_throws == 3 and len(data) == sum(len(s) for t in throws for s in t)
    zeta, target = data[0]
    assert zeta.shape == (14,) and target.shape == (7,)
    first = torch.cat([s.zeta for s in throws[0]])
    assert torch.equal(data.zeta[data.throw_id == 0], first)


def test_split_is_by_throw_and_seeded() -> None:
    train, val = split_throws(20, 0.2, seed=0)
    assert len(val) == 4 and sorted(train + val) == list(range(20)) and not set(train) & set(val)
    assert split_throws(20, 0.2, seed=0) == (train, val)
    assert split_throws(20, 0.2, seed=1) != (train, val)
    assert split_throws(3, 0.1, seed=0)[1] != []  # at least one validation throw
    assert split_throws(1, 0.5, seed=0) == ([0], [])


CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.mark.parametrize("name", ["bottle", "box", "hammer", "racket", "water_bottle"])
def test_shipped_data_configs_load(name: str) -> None:
    from torchcatch.config import load
    from torchcatch.sim.throws import resolve_ranges

    cfg = load(DataConfig, CONFIGS / "data" / f"{name}.yaml")
    assert cfg.object == name and cfg.n_train == 20 and cfg.n_test == 20
    resolve_ranges(cfg.throw, name)  # the preset exists for this object


def test_shipped_flight_eval_config_loads() -> None:
    from eval.flight import FlightEvalConfig
    from torchcatch.config import load

    cfg = load(FlightEvalConfig, CONFIGS / "eval" / "flight.yaml")
    assert sorted(cfg.objects) == ["bottle", "box", "hammer", "racket", "water_bottle"]
