"""What every ``eval`` entry point shares: writing ``metrics.json`` and printing it as the last line."""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from torchcatch.io import _jsonable, write_json


def emit_metrics(out_dir: str | Path, metrics: Mapping[str, Any]) -> Path:
    """Write ``metrics.json`` in ``out_dir`` (atomically) and print the same JSON as one stdout line.

    The printed line is always the last thing an eval entry point writes to stdout, so scripts can
    read the result with ``tail -n 1``.
    """
    path = write_json(Path(out_dir) / "metrics.json", dict(metrics))
    print(json.dumps(dict(metrics), default=_jsonable), flush=True)
    return path


def time_ms(fn: Callable[[], Any], repeats: int = 20, warmup: int = 3) -> list[float]:
    """Wall-clock milliseconds of ``fn()`` over ``repeats`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def median(xs: list[float]) -> float:
    return float(statistics.median(xs))
