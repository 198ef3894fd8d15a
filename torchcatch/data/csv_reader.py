"""Users' own recordings: one CSV file per throw, columns ``t, x, y, z, qw, qx, qy, qz``.

Times in seconds, positions in metres, the measurement frame's orientation as a unit quaternion
(w, x, y, z), all in the robot base frame. Extra columns are ignored. A file goes through the same
:func:`~torchcatch.data.preprocess.preprocess` as simulated throws.

Bad input raises :class:`~torchcatch.exceptions.DataError` naming the file, the row (data rows count
from 1, the header is line 1 of the file, so row r is line r + 1) and the problem: a missing
column, a value that is not a number, NaN or infinity, a time not after the previous row's, a
quaternion whose norm is off 1 by more than ``quat_tol``, or too few rows to differentiate.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from torchcatch.data.preprocess import PreprocessConfig, Trajectory, preprocess
from torchcatch.exceptions import DataError

__all__ = ["COLUMNS", "read_csv", "write_csv", "load_csv_trajectories"]

COLUMNS = ("t", "x", "y", "z", "qw", "qx", "qy", "qz")


def read_csv(
    path: str | Path, quat_tol: float = 0.01, min_rows: int = PreprocessConfig.min_samples
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read and check one throw.

    Args:
        path: the CSV file.
        quat_tol: largest allowed | |q| - 1 |.
        min_rows: fewest rows a throw needs to be filtered and differentiated.

    Returns:
        ``(t, pos, quat)`` with shapes (N,), (N, 3), (N, 4), float64.

    Raises:
        DataError: see the module docstring; the message names the file and the row.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    with path.open(newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            raise DataError(f"{path}: empty file; expected a header with columns {', '.join(COLUMNS)}")
        names = [h.strip() for h in header]
        missing = [c for c in COLUMNS if c not in names]
        if missing:
            raise DataError(
                f"{path}: missing column {', '.join(repr(m) for m in missing)}; need {', '.join(COLUMNS)}, "
                f"found {', '.join(names)}"
            )
        cols = [names.index(c) for c in COLUMNS]
        rows = []
        for r, line in enumerate(reader, start=1):
            if not line or all(not cell.strip() for cell in line):
                continue
            if len(line) < len(names):
                raise DataError(f"{path}, row {r}: {len(line)} values, the header has {len(names)} columns")
            values = []
            for c, name in zip(cols, COLUMNS, strict=True):
                cell = line[c].strip()
                try:
                    v = float(cell)
                except ValueError:
                    raise DataError(f"{path}, row {r}: column '{name}' is not a number: {cell!r}") from None
                if not math.isfinite(v):
                    raise DataError(f"{path}, row {r}: column '{name}' is {cell} (NaN or infinite)")
                values.append(v)
            if rows and values[0] <= rows[-1][0]:
                raise DataError(
                    f"{path}, row {r}: time t = {values[0]!r} is not after the previous row's {rows[-1][0]!r} "
                    "(time must increase strictly)"
                )
            norm = math.sqrt(sum(v * v for v in values[4:]))
            if abs(norm - 1.0) > quat_tol:
                raise DataError(
                    f"{path}, row {r}: quaternion norm {norm:.4f} differs from 1 by more than the tolerance "
                    f"{quat_tol}"
                )
            rows.append(values)
    if len(rows) < min_rows:
        raise DataError(
            f"{path}, rows 1-{len(rows)}: {len(rows)} rows, too short to differentiate (need at least {min_rows})"
        )
    arr = np.asarray(rows, dtype=np.float64)
    return arr[:, 0], arr[:, 1:4], arr[:, 4:8]


def write_csv(path: str | Path, t: np.ndarray, pos: np.ndarray, quat: np.ndarray) -> Path:
    """Write one throw in the format :func:`read_csv` reads (full float precision)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        for row in np.column_stack([t, pos, quat]):
            writer.writerow([repr(float(v)) for v in row])
    return path


def load_csv_trajectories(
    paths: str | Path | Iterable[str | Path], cfg: PreprocessConfig | None = None, quat_tol: float = 0.01
) -> list[list[Trajectory]]:
    """Read and preprocess CSV throws: a folder (every ``*.csv`` in it, sorted) or a list of files.

    Returns:
        One list of trajectory segments per file.
    """
    cfg = cfg or PreprocessConfig()
    if isinstance(paths, (str, Path)):
        folder = Path(paths)
        if folder.is_dir():
            files = sorted(folder.glob("*.csv"))
            if not files:
                raise DataError(f"{folder}: no .csv files")
        else:
            files = [folder]
    else:
        files = [Path(p) for p in paths]
    out = []
    for file in files:
        t, pos, quat = read_csv(file, quat_tol=quat_tol, min_rows=cfg.min_samples)
        out.append(preprocess(t, pos, quat, cfg, source=str(file)))
    return out
