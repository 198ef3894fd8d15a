"""``make demo``: catch a few throws of every object with the shipped models and print the result.

Runs :func:`eval.catching.run` on ``configs/eval/catching.yaml`` with 3 throws per object (override
with ``--throws``), writes ``runs/demo/metrics.json`` and ``runs/demo/catching.mp4``, and prints the
success rates and where the video is. The full evaluation is ``python -m eval.catching``.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering on the CPU; before mujoco is imported


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    from eval.catching import main as catching_main

    args = list(sys.argv[1:] if argv is None else argv)
    defaults = ["--config", "configs/eval/catching.yaml", "--throws", "3", "--video_throws", "1"]
    defaults += ["--out_dir", "runs/demo"]
    metrics = catching_main(defaults + args)  # later flags win

    def rate(x: float | None) -> str:  # None: every throw of the object was unreachable
        return "n/a" if x is None else f"{x:.2f}"

    rates = ", ".join(f"{name} {rate(r)}" for name, r in metrics["success_rate"].items())
    source = metrics.get("forecast_source", "model")
    note = " (DIAGNOSTIC: true flights, not the result)" if source == "truth" else ""
    print(
        f"demo: forecast source {source}{note}; success rate per object: {rates}; "
        f"overall {rate(metrics['success_rate_overall'])} "
        f"({metrics['excluded_unreachable']} unreachable throws excluded); failures: {metrics['failures']}; "
        f"video: {metrics.get('video')}",
        file=sys.stderr,
    )
    return metrics


if __name__ == "__main__":
    main()
