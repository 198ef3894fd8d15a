"""What every ``eval`` entry point shares: writing ``metrics.json`` and printing it as the last line."""

from __future__ import annotations

import json
import math
import statistics
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from torchcatch import config
from torchcatch.io import _jsonable, write_json

# settings of eval.catching that change no throw's record: eval.compare_catching does not compare them, and a run
# may be resumed (``--resume``) with other values of them
RECORD_FREE = (
    "out_dir",
    "progress_bar",
    "workers",
    "resume",
    "video_throws",
    "video_fps",
    "video_size",
    "camera",
)


def emit_metrics(out_dir: str | Path, metrics: Mapping[str, Any]) -> Path:
    """Write ``metrics.json`` in ``out_dir`` (atomically) and print the same JSON as one stdout line.

    The printed line is always the last thing an eval entry point writes to stdout, so scripts can
    read the result with ``tail -n 1``.
    """
    path = write_json(Path(out_dir) / "metrics.json", dict(metrics))
    print(json.dumps(dict(metrics), default=_jsonable), flush=True)
    return path


def settings_diff(a: Mapping[str, Any], b: Mapping[str, Any]) -> dict[str, list[Any]]:
    """``{dotted key: [value in a, value in b]}`` of the settings that differ between two flattened configs
    (:func:`~torchcatch.config.flat_keys`), leaving out :data:`RECORD_FREE`; a key one of them lacks counts as
    None there."""
    return config.settings_diff(a, b, ignore=RECORD_FREE)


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


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float] | None:
    """Wilson score interval ``(low, high)`` of a success rate ``successes / n`` (95% at ``z`` 1.96);
    None when ``n`` is 0. Unlike ``p +- z sqrt(p (1 - p) / n)`` it stays in [0, 1] and is not empty at 0 or n."""
    if not 0 <= successes <= n:
        raise ValueError(f"wilson_interval: expected 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return None
    p, z2 = successes / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def mcnemar_exact_p(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value of paired outcomes: ``only_a`` pairs where only A succeeded,
    ``only_b`` where only B did (the binomial test of the discordant pairs against 1/2; 1.0 with none)."""
    if only_a < 0 or only_b < 0:
        raise ValueError(f"mcnemar_exact_p: expected counts >= 0, got {only_a}, {only_b}")
    n, k = only_a + only_b, min(only_a, only_b)
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def count_by_kind(pairs: Iterable[tuple[str, str]], kinds: Iterable[str]) -> dict[str, dict[str, int]]:
    """``{kind: {"throws", "success", "bounced"}}`` of ``(kind, outcome)`` pairs of catching throws, every one of
    ``kinds`` present: which way they met the hand (``torchcatch.catching.online.CONTACT_DIRECTIONS``) or what
    they touched first (``FIRST_TOUCHES``)."""
    met = {k: {"throws": 0, "success": 0, "bounced": 0} for k in kinds}
    for kind, outcome in pairs:
        m = met[kind]
        m["throws"] += 1
        m["success"] += outcome == "success"
        m["bounced"] += outcome == "bounced"
    return met
