"""The unified training loop: every learning stage runs its solver through one LightningModule.

The torchcatch modules (KernelSVR, GaussianMixture, SEDS, ...) fit themselves with iterative solvers
(an SMO working-set step, an EM step, an augmented-Lagrangian inner step with multiplier updates).
:class:`SolverModule` turns one solver iteration into one Lightning training step with manual
optimization, logs every scalar the solver reports to TensorBoard, stops when the solver says it has
converged, and leaves writing the model file to the stage. Stages in ``train/`` only say how to make
the solver and what to do with the fitted model.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import warnings
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.pytorch.loggers import TensorBoardLogger
from torch.utils.data import DataLoader, IterableDataset

__all__ = ["TrainerConfig", "SolverModule", "fit_solver", "scalars", "make_logger"]


@dataclasses.dataclass
class TrainerConfig:
    """Options of the Lightning loop shared by every stage."""

    max_steps: int = 10_000  # solver iterations at most (the solver's own tolerance usually stops it first)
    log_dir: Path = Path("runs")  # TensorBoard logs go to <log_dir>/<stage>/<name>/version_N
    log_every_n_steps: int = 1
    progress_bar: bool = True
    checkpoint_every_n_steps: int = 0  # 0: no Lightning checkpoints (the model file is written at the end)


class _Ticks(IterableDataset):
    """An endless stream of step indices: the solver holds the data, the loop only counts iterations."""

    def __iter__(self) -> Iterator[int]:
        i = 0
        while True:
            yield i
            i += 1


def scalars(info: Any, prefix: str = "") -> dict[str, float]:
    """Flatten a solver's info (dataclass or mapping) into loggable scalars.

    Numbers and one-element tensors are logged as they are; small vectors (for instance one value per
    output of a multi-output SVR) as ``name/0``, ``name/1``, ...; anything else is skipped.
    """
    items = dataclasses.asdict(info).items() if dataclasses.is_dataclass(info) else dict(info).items()
    out: dict[str, float] = {}
    for key, value in items:
        name = f"{prefix}{key}"
        if isinstance(value, bool):
            out[name] = float(value)
        elif isinstance(value, (int, float)):
            out[name] = float(value)
        elif isinstance(value, torch.Tensor) and value.numel() == 1:
            out[name] = float(value.item())
        elif isinstance(value, torch.Tensor) and value.ndim == 1 and value.numel() <= 32:
            for i, v in enumerate(value.tolist()):
                out[f"{name}/{i}"] = float(v)
        elif (
            isinstance(value, (list, tuple))
            and 0 < len(value) <= 32
            and all(isinstance(v, (int, float)) for v in value)
        ):
            for i, v in enumerate(value):
                out[f"{name}/{i}"] = float(v)
    return {k: v for k, v in out.items() if math.isfinite(v)}


class SolverModule(L.LightningModule):
    """Runs ``step()`` of an iterative solver once per training step (manual optimization).

    Args:
        model: the torchcatch module being fitted; registered so checkpoints hold its state.
        step: one solver iteration; returns an info dataclass or mapping. If it has a truthy
            ``converged`` entry the loop stops after logging it.
        prefix: TensorBoard tag prefix, e.g. ``"svr/"`` or ``"em/K=12/"``.
    """

    def __init__(
        self, model: torch.nn.Module, step: Callable[[], Any], prefix: str = "", max_steps: int | None = None
    ) -> None:
        super().__init__()
        self.automatic_optimization = False
        self.model = model
        self._step = step
        self._prefix = prefix
        self._max_steps = max_steps
        self.last_info: Any = None
        self.history: list[dict[str, float]] = []

    def training_step(self, batch: Any, batch_idx: int) -> None:
        info = self._step()
        self.last_info = info
        logged = scalars(info, self._prefix)
        self.history.append(logged)
        if logged:
            self.log_dict(logged, on_step=True, prog_bar=False, batch_size=1)
        converged = info.get("converged") if isinstance(info, Mapping) else getattr(info, "converged", False)
        # Lightning counts optimizer steps toward Trainer(max_steps); a solver loop has no optimizer, so the
        # module counts its own steps.
        if bool(torch.as_tensor(converged).all()) or (
            self._max_steps is not None and len(self.history) >= self._max_steps
        ):
            self.trainer.should_stop = True

    def configure_optimizers(self) -> None:  # the solver owns its updates
        return None

    def train_dataloader(self) -> DataLoader:
        return DataLoader(_Ticks(), batch_size=None)


def make_logger(cfg: TrainerConfig, stage: str, name: str = "default") -> TensorBoardLogger:
    return TensorBoardLogger(save_dir=str(cfg.log_dir / stage), name=name, default_hp_metric=False)


def _quiet_lightning() -> None:
    # The loop has no validation set or optimizer by design; Lightning's hints about that are noise.
    logging.getLogger("lightning.pytorch.utilities.rank_zero").setLevel(logging.WARNING)
    logging.getLogger("lightning.pytorch.accelerators.cuda").setLevel(logging.WARNING)
    for pattern in [
        ".*does not have many workers.*",
        ".*`training_step` returned `None`.*",
        ".*configure_optimizers` returned `None`.*",
        ".*LeafSpec.*",
    ]:
        warnings.filterwarnings("ignore", message=pattern)


def fit_solver(
    model: torch.nn.Module,
    step: Callable[[], Any],
    cfg: TrainerConfig,
    logger: TensorBoardLogger | None,
    prefix: str = "",
    max_steps: int | None = None,
) -> SolverModule:
    """Run ``step`` in a Lightning loop until it converges or ``max_steps``; return the module.

    The returned module's ``last_info`` is the solver's final info and ``history`` every logged step.
    """
    _quiet_lightning()
    callbacks = []
    if cfg.checkpoint_every_n_steps > 0 and logger is not None:
        callbacks.append(
            L.pytorch.callbacks.ModelCheckpoint(
                dirpath=os.path.join(logger.log_dir, "checkpoints"),
                every_n_train_steps=cfg.checkpoint_every_n_steps,
                save_last=True,
            )
        )
    trainer = L.Trainer(
        accelerator="cpu",
        devices=1,
        max_steps=max_steps or cfg.max_steps,
        logger=logger if logger is not None else False,
        log_every_n_steps=cfg.log_every_n_steps,
        enable_progress_bar=cfg.progress_bar,
        enable_checkpointing=bool(callbacks),
        enable_model_summary=False,
        callbacks=callbacks,
        num_sanity_val_steps=0,
    )
    module = SolverModule(model, step, prefix, max_steps=max_steps or cfg.max_steps)
    trainer.fit(module)
    return module


def log_figure(logger: TensorBoardLogger | None, tag: str, figure: Any, path: Path | None = None) -> None:
    """Send a matplotlib figure to TensorBoard and, if ``path`` is given, save it as a PNG."""
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        figure.savefig(path, dpi=120, bbox_inches="tight")
    if logger is not None:
        logger.experiment.add_figure(tag, figure, close=False)
