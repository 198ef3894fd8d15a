"""Throw datasets on disk, and learning samples for torch.

Layout of a dataset folder (one per object)::

    data/bottle/
      manifest.json          format version, object, rate, noise, seed, config, files per split
      train/0000.npz ...     one throw per file
      test/0000.npz ...

Each ``.npz`` holds the measured ``t, pos, quat`` (observed frames only) and the truth on the full
sampling grid (``observed, true_t, true_xi, true_xi_dot, true_xi_ddot, true_omega, true_com``),
the initial state (``init_*``), ``object`` and ``rate_hz``. Files are read with
``allow_pickle=False``.

Writing is atomic for the whole folder: :class:`DatasetWriter` fills a temporary sibling folder
and only renames it onto the destination when everything, manifest included, is written. A run
that fails leaves what was on disk untouched (a crash between the two renames of the swap leaves
the previous dataset as ``.<name>.old-*`` next to it, never a half-written one).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import torch

from torchcatch.data.preprocess import PreprocessConfig, Trajectory, preprocess
from torchcatch.data.recording import Recording
from torchcatch.exceptions import DataError, ShapeError
from torchcatch.io import read_json, write_json
from torchcatch.sim.throws import ThrowInit

__all__ = [
    "FORMAT_VERSION",
    "MANIFEST",
    "SPLITS",
    "save_recording",
    "load_recording",
    "DatasetWriter",
    "read_manifest",
    "load_recordings",
    "load_trajectories",
    "ThrowSamples",
    "split_throws",
]

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
SPLITS = ("train", "test")
KIND = "throw_dataset"

_ARRAYS = ("t", "pos", "quat", "observed", "true_t", "true_xi", "true_xi_dot", "true_xi_ddot", "true_omega",
           "true_com")  # fmt: skip
_INIT = ("x0", "q0", "v0", "w0", "internal_qpos")


def save_recording(path: str | Path, rec: Recording) -> Path:
    """Write one recorded throw as ``.npz`` (not atomic by itself: :class:`DatasetWriter` makes it so)."""
    arrays: dict[str, Any] = {name: getattr(rec, name) for name in _ARRAYS}
    arrays.update({f"init_{name}": np.asarray(getattr(rec.init, name)) for name in _INIT})
    np.savez(Path(path), object=np.array(rec.object), rate_hz=np.array(rec.rate_hz), **arrays)
    return Path(path)


def load_recording(path: str | Path) -> Recording:
    """Read a throw written by :func:`save_recording`.

    Raises:
        DataError: missing file, not an npz, or a missing array (named).
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"throw file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    except (OSError, ValueError) as err:
        raise DataError(f"{path}: not a readable .npz throw file: {err}") from err
    needed = ("object", "rate_hz", *_ARRAYS, *(f"init_{n}" for n in _INIT))
    missing = [k for k in needed if k not in data]
    if missing:
        raise DataError(f"{path}: missing arrays {', '.join(missing)}")
    init = ThrowInit(**{name: data[f"init_{name}"] for name in _INIT})
    return Recording(
        object=str(data["object"]),
        rate_hz=float(data["rate_hz"]),
        init=init,
        **{name: data[name] for name in _ARRAYS},
    )


class DatasetWriter:
    """Write a dataset folder atomically: ``with DatasetWriter(root, manifest) as w: w.add("train", rec)``.

    Args:
        root: destination folder, e.g. ``data/bottle``; replaced only when the block succeeds.
        manifest: entries for ``manifest.json`` (object, rate, noise, seed, config...); the writer
            adds ``format_version``, ``kind`` and the files of each split.
    """

    def __init__(self, root: str | Path, manifest: Mapping[str, Any]) -> None:
        self.root = Path(root)
        self.manifest = dict(manifest)
        self.files: dict[str, list[str]] = {split: [] for split in SPLITS}
        self._tmp: Path | None = None

    def __enter__(self) -> DatasetWriter:
        self.root.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.root.name}.", suffix=".tmp", dir=self.root.parent))
        return self

    def add(self, split: str, rec: Recording) -> Path:
        """Write ``rec`` as the next throw of ``split`` ("train" or "test")."""
        if self._tmp is None:
            raise RuntimeError("DatasetWriter.add called outside its with-block")
        if split not in self.files:
            raise DataError(f"unknown split {split!r}; known: {', '.join(SPLITS)}")
        rel = f"{split}/{len(self.files[split]):04d}.npz"
        (self._tmp / split).mkdir(exist_ok=True)
        save_recording(self._tmp / rel, rec)
        self.files[split].append(rel)
        return self._tmp / rel

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        tmp, self._tmp = self._tmp, None
        if tmp is None:
            return
        try:
            if exc_type is not None:
                return
            manifest = {"format_version": FORMAT_VERSION, "kind": KIND, **self.manifest}
            manifest["counts"] = {split: len(f) for split, f in self.files.items()}
            manifest["files"] = self.files
            write_json(tmp / MANIFEST, manifest)
            old = None
            if self.root.exists():
                old = self.root.with_name(f".{self.root.name}.old-{uuid.uuid4().hex[:8]}")
                os.replace(self.root, old)
            try:
                os.replace(tmp, self.root)
            except BaseException:
                if old is not None:
                    os.replace(old, self.root)
                raise
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)


def read_manifest(root: str | Path, expect_object: str | None = None) -> dict[str, Any]:
    """Read and check a dataset's manifest.

    Raises:
        DataError: no dataset at ``root``, another format version, or another object.
    """
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise DataError(f"no throw dataset at {Path(root)} ({MANIFEST} not found)")
    manifest = read_json(path)
    if manifest.get("kind") != KIND:
        raise DataError(f"{path}: not a throw dataset (kind {manifest.get('kind')!r})")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise DataError(
            f"{path}: format version {manifest.get('format_version')!r}, this torchcatch reads {FORMAT_VERSION}"
        )
    if expect_object is not None and manifest.get("object") != expect_object:
        raise DataError(f"{path}: dataset of object {manifest.get('object')!r}, expected {expect_object!r}")
    return manifest


def load_recordings(root: str | Path, split: str) -> list[Recording]:
    """All throws of ``split`` in the dataset at ``root``, in file order."""
    manifest = read_manifest(root)
    if split not in manifest["files"]:
        raise DataError(f"{Path(root)}: unknown split {split!r}; known: {', '.join(manifest['files'])}")
    return [load_recording(Path(root) / rel) for rel in manifest["files"][split]]


def load_trajectories(
    root: str | Path, split: str, cfg: PreprocessConfig | None = None
) -> list[list[Trajectory]]:
    """Preprocess every throw of ``split``.

    Returns:
        One list per throw (a throw may be split into segments by a long dropout).
    """
    manifest = read_manifest(root)
    out = []
    for rel in manifest["files"].get(split, []):
        rec = load_recording(Path(root) / rel)
        out.append(preprocess(rec.t, rec.pos, rec.quat, cfg, source=str(Path(root) / rel)))
    return out


class ThrowSamples(torch.utils.data.Dataset):
    """Learning samples (zeta, xi_ddot) from whole throws, remembering which throw each came from.

    Args:
        throws: one list of trajectory segments per throw (as :func:`load_trajectories` returns),
            or one trajectory per throw.
        dtype: dtype of the returned tensors.

    Attributes:
        zeta: (N, 14) inputs [xi; xi_dot].
        target: (N, 7) targets xi_ddot.
        throw_id: (N,) index of the throw each sample came from.
    """

    def __init__(
        self, throws: Sequence[Sequence[Trajectory] | Trajectory], dtype: torch.dtype = torch.float64
    ):
        zetas, targets, ids = [], [], []
        for i, throw in enumerate(throws):
            for traj in [throw] if isinstance(throw, Trajectory) else throw:
                zetas.append(traj.zeta)
                targets.append(traj.target)
                ids.append(torch.full((len(traj),), i, dtype=torch.long))
        if not zetas:
            raise DataError("no throws given: a sample set needs at least one trajectory")
        self.zeta = torch.cat(zetas).to(dtype)
        self.target = torch.cat(targets).to(dtype)
        self.throw_id = torch.cat(ids)
        if self.zeta.shape[1] != 14 or self.target.shape[1] != 7:
            raise ShapeError(
                f"expected zeta (N, 14) and target (N, 7), got {self.zeta.shape}, {self.target.shape}"
            )

    def __len__(self) -> int:
        return self.zeta.shape[0]

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        return self.zeta[i], self.target[i]

    @property
    def n_throws(self) -> int:
        return int(self.throw_id.max()) + 1


def split_throws(n: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Seeded split of throw indices 0..n-1 into (train, val); val gets round(val_fraction * n), at least 1
    when ``val_fraction > 0`` and ``n >= 2``."""
    if n < 1:
        raise DataError("no throws to split")
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed)).tolist()
    n_val = round(val_fraction * n)
    if val_fraction > 0 and n >= 2:
        n_val = min(max(n_val, 1), n - 1)
    return sorted(perm[n_val:]), sorted(perm[:n_val])
