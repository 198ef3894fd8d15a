"""CSV throws: round trip through the reader and the same preprocessing; every bad input named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from torchcatch.data.csv_reader import COLUMNS, load_csv_trajectories, read_csv, write_csv
from torchcatch.data.preprocess import preprocess
from torchcatch.exceptions import DataError


def _throw(n: int = 60) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = 0.5 + np.arange(n) / 240.0
    pos = np.column_stack([-2.5 + 5 * t, 0.1 * t, 0.8 + 3 * t - 4.905 * t**2])
    th = 6.0 * t
    quat = np.column_stack([np.cos(th / 2), np.sin(th / 2), np.zeros(n), np.zeros(n)])
    return t, pos, quat


def _write_rows(path: Path, header: list[str], rows: list[list[object]]) -> Path:
    path.write_text("\n".join([",".join(header)] + [",".join(map(str, r)) for r in rows]) + "\n")
    return path


def _rows() -> list[list[object]]:
    t, pos, quat = _throw()
    return np.column_stack([t, pos, quat]).tolist()


def test_round_trip(tmp_path: Path) -> None:
    t, pos, quat = _throw()
    path = write_csv(tmp_path / "throw_000.csv", t, pos, quat)
    t2, pos2, quat2 = read_csv(path)
    assert np.array_equal(t, t2) and np.array_equal(pos, pos2) and np.array_equal(quat, quat2)
    (segs,) = load_csv_trajectories(tmp_path)
    (ref,) = preprocess(t, pos, quat, source=str(path))
    assert torch.equal(segs[0].xi_ddot, ref.xi_ddot) and segs[0].source == str(path)


def test_columns_in_any_order_and_extra_columns(tmp_path: Path) -> None:
    t, pos, quat = _throw()
    header = ["frame", "qz", "qy", "qx", "qw", "z", "y", "x", "t"]
    rows = [[i, *quat[i, ::-1], *pos[i, ::-1], t[i]] for i in range(len(t))]
    t2, pos2, quat2 = read_csv(_write_rows(tmp_path / "a.csv", header, rows))
    assert np.allclose(t2, t) and np.allclose(pos2, pos) and np.allclose(quat2, quat)


def test_missing_column(tmp_path: Path) -> None:
    rows = [r[:7] for r in _rows()]
    path = _write_rows(tmp_path / "m.csv", list(COLUMNS[:7]), rows)
    with pytest.raises(DataError, match=r"m\.csv: missing column 'qz'; need t, x, y, z, qw, qx, qy, qz"):
        read_csv(path)


def test_nan(tmp_path: Path) -> None:
    rows = _rows()
    rows[6][2] = "nan"
    with pytest.raises(DataError, match=r"n\.csv, row 7: column 'y' is nan \(NaN or infinite\)"):
        read_csv(_write_rows(tmp_path / "n.csv", list(COLUMNS), rows))


def test_not_a_number(tmp_path: Path) -> None:
    rows = _rows()
    rows[2][1] = "1;5"
    with pytest.raises(DataError, match=r"s\.csv, row 3: column 'x' is not a number: '1;5'"):
        read_csv(_write_rows(tmp_path / "s.csv", list(COLUMNS), rows))


def test_non_increasing_time(tmp_path: Path) -> None:
    rows = _rows()
    rows[10][0] = rows[9][0]
    with pytest.raises(DataError, match=r"t\.csv, row 11: time t = .* is not after the previous row's"):
        read_csv(_write_rows(tmp_path / "t.csv", list(COLUMNS), rows))


def test_non_unit_quaternion(tmp_path: Path) -> None:
    rows = _rows()
    rows[20][4:8] = [0.9, 0.0, 0.0, 0.0]
    with pytest.raises(
        DataError,
        match=r"q\.csv, row 21: quaternion norm 0.9000 differs from 1 by more than the tolerance 0.01",
    ):
        read_csv(_write_rows(tmp_path / "q.csv", list(COLUMNS), rows))
    read_csv(tmp_path / "q.csv", quat_tol=0.2)  # within a looser tolerance it is accepted


def test_too_short(tmp_path: Path) -> None:
    path = _write_rows(tmp_path / "short.csv", list(COLUMNS), _rows()[:5])
    with pytest.raises(
        DataError, match=r"short\.csv, rows 1-5: 5 rows, too short to differentiate \(need at least 12\)"
    ):
        read_csv(path)


def test_empty_folder_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="no .csv files"):
        load_csv_trajectories(tmp_path)
    with pytest.raises(DataError, match="nope.csv: file not found"):
        read_csv(tmp_path / "nope.csv")
