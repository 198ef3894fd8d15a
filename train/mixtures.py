"""The Gaussian-mixture training stage shared by the graspable and reachable spaces.

EM runs through the unified loop of :mod:`train.base`: :func:`fit_gmm` makes each EM iteration one
Lightning training step (``GaussianMixture.init_em`` once, then ``em_step`` per step), so the mean
log-likelihood and its change are logged to TensorBoard as the fit goes. :func:`sweep_bic` fits one
mixture per candidate number of components, logs each one's BIC against K (``add_scalar("bic", bic,
K)``), draws the BIC curve (the paper's Fig. 5 and 8) and keeps the mixture with the lowest BIC.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lightning.pytorch.loggers import TensorBoardLogger

from torchcatch.exceptions import ConfigError, ConvergenceError, DataError
from torchcatch.mixtures import GaussianMixture
from train.base import TrainerConfig, fit_solver, log_figure

__all__ = ["GMMStageConfig", "fit_gmm", "sweep_bic", "bic_figure"]


@dataclasses.dataclass
class GMMStageConfig:
    """How a stage fits its mixture: the candidate numbers of components and the EM options.

    Attributes:
        components: candidate K; one value skips the sweep, several choose K by the lowest BIC.
        reg_covar: added to every covariance diagonal at each M-step (bounds variances from below).
        tol: EM stops when the mean log-likelihood changes by less than this.
        max_iter: most EM iterations per K (each one is a Lightning training step).
        kmeans_iter: Lloyd iterations after the k-means++ seeding.
        seed: seeds the k-means++ initialization.
    """

    components: list[int] = dataclasses.field(default_factory=lambda: [22])
    reg_covar: float = 1e-6
    tol: float = 1e-3
    max_iter: int = 100
    kmeans_iter: int = 10
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.components:
            raise ConfigError("gmm: 'components' needs at least one number of components, got []")
        for k in self.components:
            if isinstance(k, bool) or not isinstance(k, int) or k < 1:
                raise ConfigError(f"gmm: 'components' must be positive integers, got {self.components}")
        if len(set(self.components)) != len(self.components):
            raise ConfigError(f"gmm: 'components' has repeated values: {self.components}")
        if not (math.isfinite(self.reg_covar) and self.reg_covar >= 0):
            raise ConfigError(f"gmm: 'reg_covar' must be a finite number >= 0, got {self.reg_covar}")
        if not (math.isfinite(self.tol) and self.tol >= 0):
            raise ConfigError(f"gmm: 'tol' must be a finite number >= 0, got {self.tol}")
        for name, least in (("max_iter", 1), ("kmeans_iter", 0)):
            if getattr(self, name) < least:
                raise ConfigError(f"gmm: '{name}' must be >= {least}, got {getattr(self, name)}")


def _as_data(X: torch.Tensor | np.ndarray) -> torch.Tensor:
    x = torch.as_tensor(X, dtype=torch.float64)
    if x.ndim != 2:
        raise DataError(f"training data must be (N, D), got shape {tuple(x.shape)}")
    return x


def fit_gmm(
    X: torch.Tensor | np.ndarray,
    n_components: int,
    cfg: GMMStageConfig,
    trainer: TrainerConfig | None = None,
    logger: TensorBoardLogger | None = None,
    prefix: str | None = None,
) -> tuple[GaussianMixture, dict[str, Any]]:
    """Fit one mixture by EM in the Lightning loop, one EM iteration per training step.

    Args:
        X: ``(N, D)`` training samples (float64 is used for EM).
        n_components: K.
        cfg: EM options (``components`` is ignored here).
        trainer: loop options; ``max_steps`` is taken from ``cfg.max_iter``.
        logger: TensorBoard logger, or ``None`` for no logs.
        prefix: TensorBoard tag prefix; default ``"em/K=<K>/"``.

    Returns:
        ``(gmm, info)`` with ``info`` holding ``K``, ``n_iter``, ``converged``, ``mean_log_likelihood``
        and ``fit_s`` (wall time of initialization and EM, Lightning's set-up included).

    Raises:
        DataError: bad data (NaN, fewer samples than components), from :meth:`GaussianMixture.init_em`.
    """
    x = _as_data(X)
    trainer = trainer if trainer is not None else TrainerConfig(progress_bar=False)
    gmm = GaussianMixture(
        n_components,
        reg_covar=cfg.reg_covar,
        tol=cfg.tol,
        max_iter=cfg.max_iter,
        seed=cfg.seed,
        kmeans_iter=cfg.kmeans_iter,
    )
    t0 = time.perf_counter()
    gmm.init_em(x)

    def step() -> dict[str, Any]:
        info = gmm.em_step(x)
        # The loop stops on `converged`. Lightning's max_steps counts optimizer steps, and the solver
        # loop has no optimizer, so the iteration cap is enforced here: `converged` means "stop", and
        # `tol_reached` says whether the tolerance was met.
        return {
            "iteration": info.iteration,
            "mean_log_likelihood": info.mean_log_likelihood,
            "change": info.change,
            "tol_reached": info.converged,
            "converged": info.converged or info.iteration >= cfg.max_iter,
        }

    module = fit_solver(
        gmm,
        step,
        trainer,
        logger,
        prefix=prefix if prefix is not None else f"em/K={n_components}/",
        max_steps=cfg.max_iter,
    )
    fit_s = time.perf_counter() - t0
    last = module.last_info
    info = {
        "K": n_components,
        "n_iter": int(last["iteration"]),
        "converged": bool(last["tol_reached"]),
        "mean_log_likelihood": float(last["mean_log_likelihood"]),
        "fit_s": fit_s,
    }
    return gmm, info


def bic_figure(table: Sequence[dict[str, Any]], title: str = "BIC") -> Any:
    """The BIC curve over K (the paper's Fig. 5 and 8), with the chosen K marked; a matplotlib figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ks = [row["K"] for row in table]
    bics = [row["bic"] for row in table]
    best = min(table, key=lambda row: row["bic"])
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(ks, bics, "o-", color="tab:blue")
    ax.plot([best["K"]], [best["bic"]], "o", ms=10, mfc="none", mec="tab:red", label=f"K = {best['K']}")
    ax.set_xlabel("number of Gaussians K")
    ax.set_ylabel("BIC")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return fig


def sweep_bic(
    X: torch.Tensor | np.ndarray,
    cfg: GMMStageConfig,
    trainer: TrainerConfig | None = None,
    logger: TensorBoardLogger | None = None,
    png_path: Path | None = None,
    title: str = "BIC",
) -> tuple[GaussianMixture, list[dict[str, Any]]]:
    """Fit a mixture for every K in ``cfg.components`` and keep the one with the lowest BIC.

    Each K's BIC is logged as ``add_scalar("bic", bic, K)`` (the x axis of that TensorBoard plot is K),
    and the curve is drawn to ``png_path`` and to TensorBoard (tag ``"bic_curve"``).

    Args:
        X: ``(N, D)`` training samples.
        cfg: candidate K and EM options.
        trainer: loop options.
        logger: TensorBoard logger or ``None``.
        png_path: where to save the BIC curve (``None``: not saved; still sent to the logger).
        title: the figure's title.

    Returns:
        ``(best_gmm, table)``: the lowest-BIC mixture and one row per K, in the order of
        ``cfg.components``, with ``K``, ``bic``, ``mean_log_likelihood``, ``n_iter``, ``converged``, ``fit_s``.
    """
    x = _as_data(X)
    too_many = [k for k in cfg.components if k > x.shape[0]]
    if too_many:
        raise DataError(
            f"{x.shape[0]} samples cannot fit K = {too_many}: EM needs at least one sample per component"
        )
    table: list[dict[str, Any]] = []
    best: GaussianMixture | None = None
    best_bic = math.inf
    for k in cfg.components:
        gmm, info = fit_gmm(x, k, cfg, trainer, logger)
        info["bic"] = gmm.bic(x)
        table.append(info)
        if logger is not None:
            logger.experiment.add_scalar("bic", info["bic"], k)
        if info["bic"] < best_bic:
            best, best_bic = gmm, info["bic"]
    if len(table) > 1 or png_path is not None:
        fig = bic_figure(table, title)
        log_figure(logger, "bic_curve", fig, png_path)
        import matplotlib.pyplot as plt

        plt.close(fig)
    if logger is not None:
        logger.experiment.flush()
    if best is None:
        raise ConvergenceError(f"no finite BIC for any K in {cfg.components}: {[r['bic'] for r in table]}")
    return best, table
