"""The LightningDataModule splits by throw, never by sample (slow: importing lightning takes seconds)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from torchcatch.config import from_dict
from torchcatch.data.csv_reader import write_csv
from torchcatch.data.recording import RecordingConfig, simulate_recording
from torchcatch.sim.throws import ThrowConfig
from train.throws import DataConfig, run

pytestmark = pytest.mark.slow


def _rows_of(data) -> set[tuple[float, ...]]:
    return {tuple(r) for r in data.zeta.tolist()}


def test_dataset_folder_is_split_by_throw(tmp_path: Path) -> None:
    from train.datamodules import ThrowDataConfig, ThrowDataModule

    run(from_dict(DataConfig, {"object": "bottle", "n_train": 6, "n_test": 2, "out_dir": str(tmp_path),
                               "progress": False, "throw": {"max_time": 0.4}}))  # fmt: skip
    dm = ThrowDataModule(ThrowDataConfig(path=str(tmp_path / "bottle"), val_fraction=0.34, batch_size=64))
    dm.setup("fit")
    train_src = {seg.source for throw in dm.train_throws for seg in throw}
    val_src = {seg.source for throw in dm.val_throws for seg in throw}
    assert len(dm.train_throws) == 4 and len(dm.val_throws) == 2
    assert not train_src & val_src and len(train_src | val_src) == 6
    assert not _rows_of(dm.train_set) & _rows_of(dm.val_set)  # no sample on both sides
    assert len(dm.test_set) > 0 and dm.test_set.n_throws == 2
    zeta, target = next(iter(dm.train_dataloader()))
    assert zeta.shape == (64, 14) and target.shape == (64, 7) and zeta.dtype == torch.float64
    dm2 = ThrowDataModule(ThrowDataConfig(path=str(tmp_path / "bottle"), val_fraction=0.34, batch_size=64))
    dm2.setup("fit")
    assert {s.source for t in dm2.val_throws for s in t} == val_src  # seeded


def test_csv_folder(tmp_path: Path) -> None:
    from train.datamodules import ThrowDataConfig, ThrowDataModule

    rng = np.random.default_rng(0)
    for i in range(5):
        rec, _ = simulate_recording("box", ThrowConfig(max_time=0.4), RecordingConfig(dropout_prob=0), rng)
        write_csv(tmp_path / f"throw_{i}.csv", rec.t, rec.pos, rec.quat)
    dm = ThrowDataModule(ThrowDataConfig(path=str(tmp_path), val_fraction=0.2))
    dm.setup()
    assert len(dm.train_throws) == 4 and len(dm.val_throws) == 1 and dm.test_set is None
    assert not _rows_of(dm.train_set) & _rows_of(dm.val_set)
