"""``make train``: retrain every shipped model from scratch, stage after stage.

Each stage is the same ``run(cfg)`` that its own entry point calls, with the shipped config:

1. ``train.throws``    -> ``data/<object>/``               (simulated throws, recorded like mocap)
2. ``train.dynamics``  -> ``models/dynamics/<object>``      (SVR-RBF flight dynamics, eq. 1-3)
3. ``train.reachable`` -> ``models/reach/iiwa``             (reachable-space GMM)
4. ``train.graspable`` -> ``models/grasp/<object>``         (graspable-space GMMs from simulated grasps)
5. ``train.motion``    -> ``models/motion/``                (SEDS position/orientation DS, CDS fingers)

``--stages`` picks a subset (for example ``--stages "[dynamics]"``); ``--objects`` the objects.
On 2 cores the whole run takes tens of minutes; every stage writes its files atomically, so an
interrupted run leaves the previous models in place.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import torch

from torchcatch import config
from torchcatch.exceptions import ConfigError

Stage = Literal["throws", "dynamics", "reachable", "graspable", "motion"]
STAGES: tuple[str, ...] = ("throws", "dynamics", "reachable", "graspable", "motion")
OBJECTS: tuple[str, ...] = ("bottle", "water_bottle", "racket", "box", "hammer")


@dataclasses.dataclass
class TrainAllConfig:
    """Which stages and objects to retrain; each stage reads its own shipped config."""

    seed: int = 0  # each stage's own config carries the seed it uses; this one is for the record
    stages: list[Stage] = dataclasses.field(default_factory=lambda: list(STAGES))
    objects: list[str] = dataclasses.field(default_factory=lambda: list(OBJECTS))
    configs: Path = Path("configs")

    def __post_init__(self) -> None:
        unknown = sorted(set(self.objects) - set(OBJECTS))
        if unknown:
            raise ConfigError(
                f"key 'objects': unknown object(s) {unknown}; known: {', '.join(sorted(OBJECTS))}"
            )


def run(cfg: TrainAllConfig) -> dict[str, Any]:
    torch.set_num_threads(1)
    summary: dict[str, Any] = {}
    for stage in [s for s in STAGES if s in cfg.stages]:
        t0 = time.perf_counter()
        if stage == "throws":
            from train.throws import DataConfig
            from train.throws import run as run_stage

            out = {
                o: run_stage(config.load(DataConfig, cfg.configs / "data" / f"{o}.yaml")) for o in cfg.objects
            }
        elif stage == "dynamics":
            from train.dynamics import DynamicsConfig
            from train.dynamics import run as run_stage

            out = {
                o: run_stage(config.load(DynamicsConfig, cfg.configs / "dynamics" / f"{o}.yaml"))
                for o in cfg.objects
            }
        elif stage == "reachable":
            from train.reachable import ReachStageConfig
            from train.reachable import run as run_stage

            out = run_stage(config.load(ReachStageConfig, cfg.configs / "reach" / "iiwa.yaml"))
        elif stage == "graspable":
            from train.graspable import GraspStageConfig
            from train.graspable import run as run_stage

            out = {
                o: run_stage(config.load(GraspStageConfig, cfg.configs / "grasp" / f"{o}.yaml"))
                for o in cfg.objects
            }
        else:
            from train.motion import MotionStageConfig
            from train.motion import run as run_stage

            out = run_stage(config.load(MotionStageConfig, cfg.configs / "motion" / "iiwa.yaml"))
        summary[stage] = {"seconds": round(time.perf_counter() - t0, 1)}
        print(f"[train.all] {stage} done in {summary[stage]['seconds']} s", flush=True)
        del out
    return summary


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = config.parse_cli(TrainAllConfig, argv, prog="python -m train.all", description=__doc__)
    summary = run(cfg)
    print(summary, flush=True)
    return summary


if __name__ == "__main__":
    main()
