"""Files: atomic writes, JSON, and model files (safetensors with JSON metadata, never pickle).

A model file carries a format version, the kind of model, and the config that produced it.
Every write goes to a temporary file in the same folder first and is renamed into place,
so a crash or a failed check never leaves a half-written file or clobbers a good one.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from torchcatch.exceptions import ModelFileError

FORMAT_VERSION = 1

__all__ = [
    "digest",
    "FORMAT_VERSION",
    "atomic_path",
    "locked",
    "write_text",
    "write_json",
    "read_json",
    "save_model",
    "load_model",
]


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it is renamed onto ``path``.

    If the body raises, the temporary file is removed and ``path`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp makes the file owner-only; give it the mode an ordinary open() would have
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextlib.contextmanager
def locked(path: str | Path) -> Iterator[None]:
    """Hold an exclusive lock on ``path`` (its ``.lock`` file beside it) for a read-modify-write of it.

    Processes that update the same file under it take turns, so none loses another's change; the lock is
    released when the body ends or the process dies. Where the OS has no ``fcntl`` (Windows) it does not lock.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with open(path.parent / f".{path.name}.lock", "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def digest(*parts: str | bytes) -> str:
    """SHA-256 (hex) of the texts or bytes ``parts``, each marked off from the next (("ab", "c") is not ("a", "bc")):
    what a cache or a dataset records of the models it was made with."""
    h = hashlib.sha256()
    for part in parts:
        data = part.encode() if isinstance(part, str) else bytes(part)
        h.update(len(data).to_bytes(8, "little") + data)
    return h.hexdigest()


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def _jsonable(value: Any) -> Any:
    if isinstance(value, torch.Tensor):
        return value.tolist()
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented JSON atomically (tensors and numpy values become lists)."""
    return write_text(path, json.dumps(data, indent=2, default=_jsonable) + "\n")


def read_json(path: str | Path) -> Any:
    return json.loads(Path(path).read_text())


def save_model(
    path: str | Path,
    tensors: Mapping[str, torch.Tensor],
    kind: str,
    config: Mapping[str, Any] | None = None,
    meta: Mapping[str, Any] | None = None,
) -> Path:
    """Save tensors as safetensors with JSON metadata ``{format_version, kind, config, meta}``.

    Args:
        path: destination file (``.safetensors``).
        tensors: name -> tensor; made contiguous and moved to the CPU.
        kind: what the model is, e.g. ``"kernel_svr"``; checked by :func:`load_model`.
        config: the config that produced the model.
        meta: anything else worth keeping (object name, input scaling, fit info).
    """
    header = {
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "config": dict(config or {}),
        "meta": dict(meta or {}),
    }
    blob = {k: v.detach().to("cpu").contiguous() for k, v in tensors.items()}
    with atomic_path(path) as tmp:
        save_file(blob, str(tmp), metadata={"torchcatch": json.dumps(header, default=_jsonable)})
    return Path(path)


def load_model(
    path: str | Path, kind: str, expect: Mapping[str, Any] | None = None
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Load a model file written by :func:`save_model` and check what it is.

    Args:
        path: the file.
        kind: the kind of model expected.
        expect: entries that must match in the file's ``meta`` (e.g. ``{"object": "bottle"}``).

    Returns:
        ``(tensors, header)`` with ``header`` holding ``format_version``, ``kind``, ``config``, ``meta``.

    Raises:
        ModelFileError: missing file, not a torchcatch model, another format version, kind or object.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"model file not found: {path}")
    try:
        with safe_open(str(path), framework="pt") as f:
            raw = (f.metadata() or {}).get("torchcatch")
    except Exception as err:  # safetensors raises its own error types for a corrupt header
        raise ModelFileError(f"{path} is not a safetensors model file: {err}") from err
    if raw is None:
        raise ModelFileError(f"{path} has no torchcatch metadata; not a torchcatch model file")
    header = json.loads(raw)
    if header.get("format_version") != FORMAT_VERSION:
        raise ModelFileError(
            f"{path}: format version {header.get('format_version')!r}, this torchcatch reads {FORMAT_VERSION}"
        )
    if header.get("kind") != kind:
        raise ModelFileError(f"{path}: holds a {header.get('kind')!r} model, expected {kind!r}")
    for key, value in (expect or {}).items():
        if header["meta"].get(key) != value:
            raise ModelFileError(f"{path}: made for {key} {header['meta'].get(key)!r}, expected {value!r}")
    return load_file(str(path)), header
