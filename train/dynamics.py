"""Learn an object's flight dynamics: ``python -m train.dynamics --config configs/dynamics/<object>.yaml``.

The stage of paper section II-A: RBF-kernel SVRs learn xi_ddot = f(xi, xi_dot) (eq. 1-3), by default
in the object's frame (``inputs: body``: 9 body-frame features -> 6 body-frame accelerations, see
:mod:`torchcatch.flight.dynamics`), or literally as printed (``inputs: state``: D = 7 SVRs of the
14-D zeta). It

1. loads the object's throw dataset (``<data_dir>/<object>``), generating it with ``train.throws``
   from ``data_config`` if it is missing, preprocesses it and subsamples every throw with one
   stride so that the SVR problem stays near ``max_samples`` samples;
2. chooses C, gamma and epsilon by grid search with K-fold cross-validation *grouped by throw*
   (the samples of one throw are one smooth, strongly correlated curve: a fold that split a throw
   would validate on its own training data). Each candidate's validation RMSE goes to TensorBoard;
3. fits the chosen candidate on all training throws with the SMO iterations as Lightning training
   steps (``train.base.fit_solver``), logging the dual objective, KKT violation and support-vector
   count of every output;
4. writes ``<model_dir>/<object>.safetensors`` (:meth:`torchcatch.flight.ObjectDynamics.save`: the
   support vectors, dual coefficients, input and output scaling, and this config).

Inputs and outputs are standardized once with the statistics of all training throws (the rule of
:meth:`ObjectDynamics.fit`), so that one kernel matrix per gamma serves every fold and candidate:
the search is :class:`torchcatch.kernels.grid.GridSearch`, which solves all (C, epsilon, fold,
output) problems of one gamma in one batched SMO solver.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor
from tqdm import tqdm

from torchcatch import provenance
from torchcatch.config import load, parse_cli, to_dict
from torchcatch.data.dataset import MANIFEST, ThrowSamples, load_trajectories, read_manifest
from torchcatch.data.preprocess import PreprocessConfig
from torchcatch.exceptions import ConfigError, ConvergenceError, DataError
from torchcatch.flight import ObjectDynamics, RigidBodyModel
from torchcatch.flight.dynamics import INPUTS, regression_data, scaling
from torchcatch.kernels import KernelSVR
from torchcatch.kernels.grid import GridSearch
from torchcatch.sim.objects import get_object

__all__ = [
    "GridConfig",
    "DynamicsConfig",
    "Samples",
    "Selection",
    "ensure_dataset",
    "load_samples",
    "scaling",
    "grid_search",
    "fit_final",
    "run",
    "main",
]

STAGE = "dynamics"
PRIORS = ("none", "rigid_body")  # DynamicsConfig.prior


@dataclasses.dataclass
class GridConfig:
    """Hyperparameter grid and cross-validation.

    Attributes:
        C: box bounds to try (> 0), for standardized outputs.
        gamma: RBF widths to try (> 0), on standardized inputs.
        epsilon: tube half-widths to try (>= 0), in units of each output's standard deviation.
        folds: number of cross-validation folds; throws are dealt to folds, never split.
        tol: KKT tolerance of the solver during the search (libsvm's ``eps``).
        max_iter: SMO iterations per fit at most; a candidate that runs out is scored as it stands.
    """

    C: list[float] = dataclasses.field(default_factory=lambda: [1.0, 10.0])
    gamma: list[float] = dataclasses.field(default_factory=lambda: [0.01, 0.03])
    epsilon: list[float] = dataclasses.field(default_factory=lambda: [0.05, 0.1])
    folds: int = 3
    tol: float = 1e-3
    max_iter: int = 200_000

    def __post_init__(self) -> None:
        for name in ("C", "gamma", "epsilon"):
            values = getattr(self, name)
            if not values:
                raise ConfigError(f"grid.{name}: needs at least one value")
            low_ok = (lambda v: v >= 0) if name == "epsilon" else (lambda v: v > 0)
            bad = [v for v in values if not (math.isfinite(v) and low_ok(v))]
            if bad:
                allowed = ">= 0" if name == "epsilon" else "> 0"
                raise ConfigError(f"grid.{name}: every value must be finite and {allowed}, got {bad}")
            if len(set(values)) != len(values):
                raise ConfigError(f"grid.{name}: values must be distinct, got {values}")
        if self.folds < 2:
            raise ConfigError(f"grid.folds must be >= 2, got {self.folds}")
        if not self.tol > 0:
            raise ConfigError(f"grid.tol must be > 0, got {self.tol}")
        if self.max_iter < 1:
            raise ConfigError(f"grid.max_iter must be >= 1, got {self.max_iter}")

    @property
    def n_candidates(self) -> int:
        return len(self.C) * len(self.gamma) * len(self.epsilon)


@dataclasses.dataclass
class TrainLoopConfig:
    """The Lightning loop of the final fit (see ``train.base.TrainerConfig``).

    Attributes:
        iters_per_step: SMO iterations per Lightning training step (one logged point each).
        max_iter: SMO iterations of the final fit at most; running out is an error.
        tol: KKT tolerance of the final fit.
        log_dir: TensorBoard logs go to ``<log_dir>/dynamics/<object>/version_N``.
        progress_bar: show Lightning's and the grid's progress bars.
        checkpoint_every_n_steps: 0: no Lightning checkpoints (the model file is written at the end).
    """

    iters_per_step: int = 200
    max_iter: int = 1_000_000
    tol: float = 1e-3
    log_dir: str = "runs"
    progress_bar: bool = True
    checkpoint_every_n_steps: int = 0

    def __post_init__(self) -> None:
        if self.iters_per_step < 1 or self.max_iter < 1:
            raise ConfigError(
                f"trainer.iters_per_step and trainer.max_iter must be >= 1, got {self.iters_per_step}, "
                f"{self.max_iter}"
            )
        if not self.tol > 0:
            raise ConfigError(f"trainer.tol must be > 0, got {self.tol}")


@dataclasses.dataclass
class DynamicsConfig:
    """Training of one object's dynamics model.

    Attributes:
        object: object name (bottle, box, hammer, racket, water_bottle).
        seed: seed of the fold assignment (and of the dataset, if it has to be generated).
        data_dir: the dataset is ``<data_dir>/<object>`` (written by ``python -m train.throws``).
        data_config: ``train.throws`` config used to generate the dataset when it is missing;
            ``{object}`` is replaced by the object name; its ``object`` and ``out_dir`` are replaced by
            this config's ``object`` and ``data_dir``.
        max_train_throws: use the first this many training throws; 0 uses all of them.
        max_samples: the stride is raised to ``ceil(n / max_samples)`` (``n`` samples in all), so the
            subsampled set has about this many: each throw keeps every stride-th of its samples, at most
            one more than its share (50 throws at 900: 848-919 samples).
        stride: smallest stride (keep every ``stride``-th sample of each throw); raised to meet
            ``max_samples``.
        model_dir: the model file is ``<model_dir>/<object>.safetensors``.
        inputs: what the SVRs see (:class:`torchcatch.flight.ObjectDynamics`): ``"body"`` (default),
            9 body-frame features -> 6 body-frame accelerations; ``"state"``, the paper's literal
            14-D state -> 7-D xi_ddot.
        prior: ``"none"`` (default, the paper: the SVRs are the whole model) or ``"rigid_body"``: the
            torque-free rigid body of the object's MJCF mass distribution
            (:meth:`torchcatch.flight.RigidBodyModel.body_prior`, gravity, Euler's equations, the tracked
            frame's offset from the COM) is part of the model and the SVRs fit what it leaves out (air
            drag and lift, a liquid's motion); body inputs only.
        preprocess: filter and spline options.
        grid: hyperparameter grid and folds.
        trainer: the Lightning loop of the final fit.
    """

    object: str = "bottle"
    seed: int = 0
    data_dir: str = "data"
    data_config: str = "configs/data/{object}.yaml"
    max_train_throws: int = 0
    max_samples: int = 1200
    stride: int = 1
    model_dir: str = "models/dynamics"
    inputs: str = "body"
    prior: str = "none"
    preprocess: PreprocessConfig = dataclasses.field(default_factory=PreprocessConfig)
    grid: GridConfig = dataclasses.field(default_factory=GridConfig)
    trainer: TrainLoopConfig = dataclasses.field(default_factory=TrainLoopConfig)

    def __post_init__(self) -> None:
        get_object(self.object)  # unknown name -> error listing the known ones
        if self.max_train_throws < 0:
            raise ConfigError(f"max_train_throws must be >= 0 (0: all), got {self.max_train_throws}")
        if self.max_samples < 10:
            raise ConfigError(f"max_samples must be >= 10, got {self.max_samples}")
        if self.stride < 1:
            raise ConfigError(f"stride must be >= 1, got {self.stride}")
        if self.inputs not in INPUTS:
            raise ConfigError(f"inputs must be one of {', '.join(INPUTS)}, got {self.inputs!r}")
        if self.prior not in PRIORS:
            raise ConfigError(f"prior must be one of {', '.join(PRIORS)}, got {self.prior!r}")
        if self.prior != "none" and self.inputs != "body":
            raise ConfigError(
                f"prior {self.prior!r} needs inputs 'body' (it is a form in omega_b), got {self.inputs!r}"
            )

    @property
    def dataset_path(self) -> Path:
        return Path(self.data_dir) / self.object

    @property
    def model_path(self) -> Path:
        return Path(self.model_dir) / f"{self.object}.safetensors"


# --------------------------------------------------------------------------------------------------
# samples
# --------------------------------------------------------------------------------------------------
@dataclasses.dataclass
class Samples:
    """Learning samples of the training throws, subsampled.

    Attributes:
        zeta: (N, 14) states [xi; xi_dot].
        target: (N, 7) accelerations xi_ddot.
        throw_id: (N,) training throw each sample belongs to (0-based).
        stride: the stride used.
        n_throws: training throws used.
        n_available: samples before subsampling.
    """

    zeta: Tensor
    target: Tensor
    throw_id: Tensor
    stride: int
    n_throws: int
    n_available: int


def ensure_dataset(cfg: DynamicsConfig, n_train: int | None = None) -> Path:
    """Return the dataset folder, generating it with ``train.throws`` if it is not there.

    Args:
        cfg: where the dataset is and which ``train.throws`` config makes it.
        n_train: generate at least this many training throws (default: the data config's).

    Raises:
        DataError: the dataset on disk is for another object or of another format version, or holds other throws
            than the data config makes (a setting differs, or the object's MJCF was edited since).
        ConfigError: the data config is missing or wrong.
    """
    from train.throws import DataConfig, dataset_differences
    from train.throws import run as generate

    root = cfg.dataset_path
    overrides: dict[str, Any] = {"object": cfg.object, "out_dir": cfg.data_dir}
    if n_train is not None:
        overrides["n_train"] = n_train
    data_cfg = load(DataConfig, cfg.data_config.format(object=cfg.object), overrides)
    if (root / MANIFEST).is_file():
        manifest = read_manifest(root, expect_object=cfg.object)
        differ = dataset_differences(manifest, data_cfg)
        if differ:
            raise DataError(
                f"{root} holds other throws than {cfg.data_config.format(object=cfg.object)} makes ("
                + "; ".join(differ)
                + "): remove it to have them generated again, or set data_dir to another folder"
            )
        if n_train is None or manifest["counts"]["train"] >= n_train:
            return root
    generate(data_cfg)
    return root


def load_samples(cfg: DynamicsConfig) -> Samples:
    """Load (or generate) the training throws and subsample them to about ``cfg.max_samples`` (at most one
    sample per throw more: every ``ceil(n / max_samples)``-th sample of each throw, centred in it).

    Returns:
        :class:`Samples` with ``zeta (N, 14)``, ``target (N, 7)`` and ``throw_id (N,)``.
    """
    root = ensure_dataset(cfg, cfg.max_train_throws or None)
    throws = load_trajectories(root, "train", cfg.preprocess)
    if cfg.max_train_throws:
        throws = throws[: cfg.max_train_throws]
    if not throws:
        raise DataError(f"{root}: no training throws")
    full = ThrowSamples(throws)
    n = len(full)
    stride = max(cfg.stride, math.ceil(n / cfg.max_samples))
    keep = []
    for i in range(full.n_throws):
        idx = torch.nonzero(full.throw_id == i).squeeze(1)
        # centre the kept samples in each throw so both ends are represented alike
        keep.append(idx[(len(idx) % stride) // 2 :: stride])
    keep_t = torch.cat(keep)
    return Samples(
        zeta=full.zeta[keep_t],
        target=full.target[keep_t],
        throw_id=full.throw_id[keep_t],
        stride=stride,
        n_throws=full.n_throws,
        n_available=n,
    )


# --------------------------------------------------------------------------------------------------
# grid search
# --------------------------------------------------------------------------------------------------
@dataclasses.dataclass
class Selection:
    """Outcome of :func:`grid_search`.

    Attributes:
        best: the chosen ``{"C", "gamma", "epsilon"}``.
        best_val_rmse: its validation RMSE (standardized output units, RMS over the outputs).
        candidates: one dict per candidate: ``C, gamma, epsilon, val_rmse`` and ``val_rmse_per_output``.
        folds: (N,) fold of each sample (whole throws per fold).
        seconds: wall time of the search.
        iterations: SMO iterations per gamma batch.
        converged: every problem met the tolerance.
    """

    best: dict[str, float]
    best_val_rmse: float
    candidates: list[dict[str, Any]]
    folds: Tensor
    seconds: float
    iterations: list[int]
    converged: bool


def grid_search(
    X: Tensor,
    Y: Tensor,
    throw_id: Tensor,
    grid: GridConfig,
    seed: int = 0,
    logger: Any = None,
    progress: bool = True,
    iters_per_call: int = 1000,
) -> Selection:
    """Cross-validated grid search over (C, gamma, epsilon), folds grouped by throw.

    Runs :class:`torchcatch.kernels.grid.GridSearch`: per gamma, one kernel matrix and one batched
    solver for every (C, epsilon, fold, output) problem.

    Args:
        X: (N, n_in) standardized inputs, float64.
        Y: (N, n_out) standardized targets, float64.
        throw_id: (N,) throw of each sample.
        grid: the grid and folds.
        seed: seed of the fold assignment.
        logger: optional TensorBoard logger; gets ``grid/val_rmse`` per candidate and the choice.
        progress: show a progress bar over the gamma batches (postfix: problems still running).
        iters_per_call: SMO iterations between progress updates.

    Returns:
        :class:`Selection`.
    """
    search = GridSearch(X, Y, throw_id, grid.C, grid.gamma, grid.epsilon, grid.folds, grid.tol, seed,
                        grid.max_iter)  # fmt: skip
    bar = tqdm(total=len(grid.gamma), desc=f"grid ({grid.n_candidates} candidates x {grid.folds} folds)",
               unit="gamma", disable=not progress)  # fmt: skip
    while not search.done:
        before = search.gamma_index
        p = search.step(iters_per_call)
        bar.set_postfix(gamma=grid.gamma[min(before, len(grid.gamma) - 1)], running=f"{p.n_running}/{p.n_problems}",
                        kkt=f"{p.kkt_violation:.2g}")  # fmt: skip
        bar.update(search.gamma_index - before)
    bar.close()
    res = search.result()
    rmse = res.val_mse_mean.sqrt()
    candidates = [
        {**c, "val_rmse": float(rmse[k]), "val_rmse_per_output": res.val_mse[k].sqrt().tolist()}
        for k, c in enumerate(res.candidates)
    ]
    best = candidates[res.best_index]
    if logger is not None:
        exp = logger.experiment
        for k, entry in enumerate(candidates):
            exp.add_scalar("grid/val_rmse", entry["val_rmse"], k)
        lines = ["| # | C | gamma | epsilon | val RMSE |", "|---|---|---|---|---|"]
        lines += [
            f"| {k} | {e['C']:g} | {e['gamma']:g} | {e['epsilon']:g} | {e['val_rmse']:.4f} |"
            for k, e in enumerate(candidates)
        ]
        exp.add_text("grid/candidates", "\n".join(lines))
        for name in ("C", "gamma", "epsilon"):
            exp.add_scalar(f"grid/best_{name}", best[name], 0)
        exp.add_scalar("grid/best_val_rmse", best["val_rmse"], 0)
        exp.add_scalar("grid/seconds", res.seconds, 0)
    return Selection(
        best=dict(res.best),
        best_val_rmse=best["val_rmse"],
        candidates=candidates,
        folds=res.folds,
        seconds=res.seconds,
        iterations=list(res.iterations),
        converged=bool(res.converged),
    )


# --------------------------------------------------------------------------------------------------
# final fit in the Lightning loop
# --------------------------------------------------------------------------------------------------
def fit_final(
    X: Tensor, Y: Tensor, hparams: dict[str, float], loop: TrainLoopConfig, logger: Any = None
) -> tuple[KernelSVR, Any]:
    """Fit the D SVRs at ``hparams`` with one Lightning training step per ``loop.iters_per_step`` SMO steps.

    Args:
        X: (N, n_in) standardized inputs.
        Y: (N, n_out) standardized targets.
        hparams: ``{"C", "gamma", "epsilon"}``.
        loop: loop options.
        logger: TensorBoard logger (or None).

    Returns:
        ``(svr, module)``: the fitted :class:`KernelSVR` and the ``SolverModule`` (its ``history``).

    Raises:
        ConvergenceError: ``loop.max_iter`` ran out before the KKT tolerance was met.
    """
    from train.base import TrainerConfig, fit_solver  # late: load_samples and friends work without Lightning

    svr = KernelSVR(C=hparams["C"], gamma=hparams["gamma"], epsilon=hparams["epsilon"], tol=loop.tol,
                    max_iter=loop.max_iter)  # fmt: skip
    solver = svr.make_solver(X, Y)
    trainer_cfg = TrainerConfig(
        max_steps=math.ceil(loop.max_iter / loop.iters_per_step),
        log_dir=Path(loop.log_dir),
        progress_bar=loop.progress_bar,
        checkpoint_every_n_steps=loop.checkpoint_every_n_steps,
    )
    module = fit_solver(svr, lambda: solver.step(loop.iters_per_step), trainer_cfg, logger, prefix="svr/")
    info = svr.finish(solver)
    if not info.converged:
        raise ConvergenceError(
            f"SVR fit did not reach tol={loop.tol:g} in {info.iterations} iterations (trainer.max_iter="
            f"{loop.max_iter}); KKT violation per output {[round(v, 5) for v in info.kkt_violation.tolist()]}"
        )
    return svr, module


def physics_prior(cfg: DynamicsConfig) -> Tensor | None:
    """The ``(6, 9)`` body prior ``cfg.prior`` names for ``cfg.object``, or None for ``"none"``."""
    if cfg.prior == "none":
        return None
    spec = get_object(cfg.object)
    return RigidBodyModel(spec.inertia, spec.com_in_measurement).body_prior()


def run(cfg: DynamicsConfig) -> dict[str, Any]:
    """Grid search, final fit and model file; returns a summary (paths, choice, timings, sizes)."""
    from train.base import make_logger

    torch.manual_seed(cfg.seed)
    samples = load_samples(cfg)
    prior = physics_prior(cfg)
    X, Y = regression_data(samples.zeta, samples.target, cfg.inputs, prior)  # with a prior: its residual
    z_mean, z_std = scaling(X)
    a_mean, a_std = scaling(Y)
    X, Y = (X - z_mean) / z_std, (Y - a_mean) / a_std
    logger = make_logger(_trainer_cfg(cfg.trainer), STAGE, cfg.object)
    logger.log_hyperparams({"object": cfg.object, "n_samples": len(X), "stride": samples.stride,
                            "n_throws": samples.n_throws})  # fmt: skip
    if cfg.grid.n_candidates > 1:
        grid = grid_search(X, Y, samples.throw_id, cfg.grid, cfg.seed, logger, cfg.trainer.progress_bar)
    else:  # nothing to choose: no cross-validation
        best = {"C": cfg.grid.C[0], "gamma": cfg.grid.gamma[0], "epsilon": cfg.grid.epsilon[0]}
        grid = Selection(
            best=best,
            best_val_rmse=float("nan"),
            candidates=[],
            folds=torch.zeros(0),
            seconds=0.0,
            iterations=[],
            converged=True,
        )
        for name, value in best.items():
            logger.experiment.add_scalar(f"grid/best_{name}", value, 0)
    t0 = time.perf_counter()
    svr, module = fit_final(X, Y, grid.best, cfg.trainer, logger)
    fit_s = time.perf_counter() - t0
    info = svr.fit_info
    model = ObjectDynamics(
        svr, z_mean, z_std, a_mean, a_std, hparams=grid.best, object_name=cfg.object, inputs=cfg.inputs,
        prior=prior,
    )  # fmt: skip
    train_pred = svr.predict(X)
    train_rmse = float(((train_pred - Y) ** 2).mean().sqrt())
    logger.log_metrics({"final/train_rmse": train_rmse, "final/fit_seconds": fit_s})
    logger.experiment.add_text("grid/chosen", ", ".join(f"{k}={v:g}" for k, v in grid.best.items()))
    logger.save()
    path = model.save(cfg.model_path, cfg.object, config=to_dict(cfg))
    provenance.record(path, provenance.object_digest(cfg.object))
    summary = {
        "object": cfg.object,
        "model_path": str(path),
        "model_bytes": path.stat().st_size,
        "log_dir": logger.log_dir,
        "n_samples": len(X),
        "inputs": cfg.inputs,
        "n_available": samples.n_available,
        "stride": samples.stride,
        "n_throws": samples.n_throws,
        "best": grid.best,
        "best_val_rmse": grid.best_val_rmse,
        "grid_seconds": grid.seconds,
        "grid_iterations": grid.iterations,
        "grid_converged": grid.converged,
        "candidates": grid.candidates,
        "folds": grid.folds.tolist(),
        "throw_id": samples.throw_id.tolist(),
        "final_fit_seconds": fit_s,
        "final_iterations": int(info.iterations),
        "final_steps": len(module.history),
        "n_support": svr.n_support_.tolist(),
        "n_support_union": int(svr.support_vectors.shape[0]),
        "train_rmse": train_rmse,
    }
    return summary


def _trainer_cfg(loop: TrainLoopConfig) -> Any:
    from train.base import TrainerConfig

    return TrainerConfig(log_dir=Path(loop.log_dir), progress_bar=loop.progress_bar)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = parse_cli(DynamicsConfig, argv, prog="python -m train.dynamics", description=__doc__)
    summary = run(cfg)
    shown = {k: v for k, v in summary.items() if k not in ("candidates", "folds", "throw_id")}
    print(shown, flush=True)
    return summary


if __name__ == "__main__":
    main()
