"""LightningDataModules. ``ThrowDataModule``: flight samples split by throw, never by sample.

Samples of one throw are strongly correlated (240 per second of one smooth flight), so a split by
sample would leak the validation throws into training. The module shuffles whole throws with a
seeded generator and puts ``val_fraction`` of them aside; the test split is the dataset's own
``test`` folder.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import lightning as L
import torch
from torch.utils.data import DataLoader

from torchcatch.data.csv_reader import load_csv_trajectories
from torchcatch.data.dataset import MANIFEST, ThrowSamples, load_trajectories, read_manifest, split_throws
from torchcatch.data.preprocess import PreprocessConfig, Trajectory
from torchcatch.exceptions import ConfigError, DataError

__all__ = ["ThrowDataConfig", "ThrowDataModule"]


@dataclasses.dataclass
class ThrowDataConfig:
    """Where the throws come from and how they are split.

    Attributes:
        path: a dataset folder written by ``train.throws`` (with ``manifest.json``) or a folder of
            CSV throws (``t, x, y, z, qw, qx, qy, qz``; no test split then).
        val_fraction: fraction of the training throws held out for validation (whole throws).
        batch_size: samples per batch.
        seed: seed of the throw shuffle and of the batch shuffle.
        num_workers: DataLoader workers.
        quat_tol: CSV only: largest allowed | |q| - 1 |.
        preprocess: filter and spline options.
    """

    path: str = "data/bottle"
    val_fraction: float = 0.2
    batch_size: int = 1024
    seed: int = 0
    num_workers: int = 0
    quat_tol: float = 0.01
    preprocess: PreprocessConfig = dataclasses.field(default_factory=PreprocessConfig)

    def __post_init__(self) -> None:
        if not 0.0 <= self.val_fraction < 1.0:
            raise ConfigError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.batch_size < 1:
            raise ConfigError(f"batch_size must be >= 1, got {self.batch_size}")


class ThrowDataModule(L.LightningDataModule):
    """Train / val / test samples (zeta: (B, 14), xi_ddot: (B, 7)) of one object's throws.

    After :meth:`setup`, ``train_throws`` and ``val_throws`` hold the trajectories of each split
    (one list of segments per throw) and ``train_set`` / ``val_set`` / ``test_set`` the
    :class:`~torchcatch.data.dataset.ThrowSamples`.
    """

    def __init__(self, cfg: ThrowDataConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.train_throws: list[list[Trajectory]] = []
        self.val_throws: list[list[Trajectory]] = []
        self.test_throws: list[list[Trajectory]] = []
        self.train_set: ThrowSamples | None = None
        self.val_set: ThrowSamples | None = None
        self.test_set: ThrowSamples | None = None

    def setup(self, stage: str | None = None) -> None:
        root = Path(self.cfg.path)
        if (root / MANIFEST).is_file():
            read_manifest(root)
            throws = load_trajectories(root, "train", self.cfg.preprocess)
            self.test_throws = load_trajectories(root, "test", self.cfg.preprocess)
        elif root.is_dir():
            throws = load_csv_trajectories(root, self.cfg.preprocess, self.cfg.quat_tol)
            self.test_throws = []
        else:
            raise DataError(f"no throw dataset or CSV folder at {root}")
        train_idx, val_idx = split_throws(len(throws), self.cfg.val_fraction, self.cfg.seed)
        self.train_throws = [throws[i] for i in train_idx]
        self.val_throws = [throws[i] for i in val_idx]
        self.train_set = ThrowSamples(self.train_throws)
        self.val_set = ThrowSamples(self.val_throws) if self.val_throws else None
        self.test_set = ThrowSamples(self.test_throws) if self.test_throws else None

    def _loader(self, data: ThrowSamples | None, name: str, shuffle: bool) -> DataLoader:
        if data is None:
            raise DataError(f"no {name} throws (call setup first, or the split is empty)")
        gen = torch.Generator().manual_seed(self.cfg.seed) if shuffle else None
        return DataLoader(
            data,
            batch_size=self.cfg.batch_size,
            shuffle=shuffle,
            generator=gen,
            num_workers=self.cfg.num_workers,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_set, "training", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_set, "validation", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader(self.test_set, "test", shuffle=False)
