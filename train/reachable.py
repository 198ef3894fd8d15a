"""Train the reachable-space model of the arm and hand (paper Sec. II-B2, Fig. 7-8).

``python -m train.reachable --config configs/reach/iiwa.yaml``

1. sample the joint space within the conservative ranges and keep the palm poses above ``z_min`` whose
   palm does not face the ground (:func:`torchcatch.catching.reachable.reachable_samples`, chunked FK);
2. fit a GMM per candidate K through the unified Lightning loop and keep the lowest BIC
   (:func:`train.mixtures.sweep_bic`); with ``sweep_samples`` set, the sweep runs on a random subset
   and the chosen K is refitted on every sample;
3. set the likelihood threshold at ``threshold_quantile`` of the training samples;
4. learn the wrist shell from FK of the same chain and set its radii on the training samples
   (:class:`torchcatch.catching.reachable.WristShell`): the kinematic bound the density cannot express;
5. write the model file (kind ``"reach_gmm"``), the BIC curve and the position contours (like Fig. 7)
   to the run folder ``<trainer.log_dir>/reach/<name>/version_N``, with a ``summary.json``.
"""

from __future__ import annotations

import dataclasses
import resource
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import torch

from torchcatch import config, provenance
from torchcatch.catching.reachable import ReachableSpace, ReachFilter, WristShell, reachable_samples
from torchcatch.exceptions import ConfigError
from torchcatch.io import write_json
from torchcatch.mixtures import GaussianMixture
from torchcatch.robot.chain import RobotChain, RobotConfig
from train.base import TrainerConfig, log_figure, make_logger
from train.mixtures import GMMStageConfig, fit_gmm, sweep_bic

__all__ = [
    "ReachSamplingConfig",
    "ShellConfig",
    "ReachStageConfig",
    "run",
    "main",
    "contour_figure",
    "load_robot_config",
]

_REPO = Path(__file__).resolve().parents[1]


@dataclasses.dataclass
class ReachSamplingConfig:
    """How the joint space is covered.

    Attributes:
        mode: ``"uniform"``: random configurations until ``n_samples`` are kept; ``"grid"``: the
            paper's ``slices ** 7`` grid, subsampled to ``n_samples`` kept poses (``null``: all).
        n_samples: kept palm poses to train on.
        slices: values per joint in grid mode (the paper: 10, i.e. 10^7 configurations).
        chunk_size: configurations per FK call (memory stays at a few chunks).
        fk_dtype: dtype of the FK sweep; float32 is twice as fast and accurate to about 1e-6 m.
    """

    mode: Literal["uniform", "grid"] = "uniform"
    n_samples: int | None = 200_000
    slices: int = 10
    chunk_size: int = 10_000
    fk_dtype: Literal["float32", "float64"] = "float32"

    def __post_init__(self) -> None:
        if self.n_samples is not None and self.n_samples < 1:
            raise ConfigError(f"sampling: 'n_samples' must be >= 1 or null, got {self.n_samples}")
        if self.mode == "uniform" and self.n_samples is None:
            raise ConfigError(
                "sampling: mode 'uniform' needs 'n_samples'; null is only valid with mode 'grid'"
            )
        if self.slices < 2:
            raise ConfigError(f"sampling: 'slices' must be >= 2, got {self.slices}")
        if self.chunk_size < 1:
            raise ConfigError(f"sampling: 'chunk_size' must be >= 1, got {self.chunk_size}")


@dataclasses.dataclass
class ShellConfig:
    """The wrist shell stored with the model (:class:`~torchcatch.catching.reachable.WristShell`).

    Attributes:
        enabled: learn it and make it part of the model's acceptance test; ``false`` ships the
            density and the filter alone (the paper's rule).
        margin: widening of the training samples' wrist-distance range on both sides, m. It covers
            float32 FK and the gap between the samples' extremes and the true ones (micrometres);
            a wider one admits poses just past the workspace edge (2 mm: 4 of 3000 accepted poses
            unreachable, all in the margin band).
        n_fit: configurations per least-squares fit of the wrist and shoulder centres.
    """

    enabled: bool = True
    margin: float = 0.0005
    n_fit: int = 2000

    def __post_init__(self) -> None:
        if not (isinstance(self.margin, (int, float)) and 0.0 <= self.margin < 0.1):
            raise ConfigError(f"shell: 'margin' must be in [0, 0.1) m, got {self.margin!r}")
        if isinstance(self.n_fit, bool) or not isinstance(self.n_fit, int) or self.n_fit < 10:
            raise ConfigError(f"shell: 'n_fit' must be an integer >= 10, got {self.n_fit!r}")


@dataclasses.dataclass
class ReachStageConfig:
    """Options of the reachable-space stage (``configs/reach/*.yaml``).

    Attributes:
        name: run name: TensorBoard logs go to ``<trainer.log_dir>/reach/<name>/version_N``.
        robot_config: YAML of the robot (:class:`RobotConfig`: robot, hand, joint limits); a relative
            path is tried from the current directory, then from the repository root.
        hand: overrides the robot config's hand when set.
        sampling: joint-space coverage.
        filter: z and palm-direction filter of the samples.
        gmm: candidate K and EM options.
        sweep_samples: the BIC sweep runs on this many random samples and the chosen K is then
            refitted on all of them (``null``: the sweep uses every sample).
        threshold_quantile: fraction of the training samples below the likelihood threshold
            (the paper's 99% threshold is 0.01).
        shell: the wrist shell learned with the model.
        model_path: where the model file is written.
        plot_samples: samples drawn in the contour figure.
        trainer: the Lightning loop's options.
        seed: seeds the joint-space sampling and the sweep subset.
    """

    name: str = "iiwa"
    robot_config: Path = Path("configs/robot/iiwa.yaml")
    hand: str | None = None
    sampling: ReachSamplingConfig = dataclasses.field(default_factory=ReachSamplingConfig)
    filter: ReachFilter = dataclasses.field(default_factory=ReachFilter)
    gmm: GMMStageConfig = dataclasses.field(default_factory=GMMStageConfig)
    sweep_samples: int | None = 50_000
    threshold_quantile: float = 0.001
    shell: ShellConfig = dataclasses.field(default_factory=ShellConfig)
    model_path: Path = Path("models/reach/iiwa.safetensors")
    plot_samples: int = 4000
    trainer: TrainerConfig = dataclasses.field(default_factory=TrainerConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.threshold_quantile < 1.0:
            raise ConfigError(f"'threshold_quantile' must be in [0, 1), got {self.threshold_quantile}")
        if self.sweep_samples is not None and self.sweep_samples < 1:
            raise ConfigError(f"'sweep_samples' must be >= 1 or null, got {self.sweep_samples}")
        if self.plot_samples < 0:
            raise ConfigError(f"'plot_samples' must be >= 0, got {self.plot_samples}")
        n = self.sampling.n_samples
        if n is not None and max(self.gmm.components) > n:
            raise ConfigError(
                f"gmm.components {self.gmm.components} asks for more components than sampling.n_samples = {n}"
            )


def load_robot_config(path: Path, hand: str | None = None) -> RobotConfig:
    """The robot config at ``path`` (relative paths also tried from the repository root)."""
    if not path.is_absolute() and not path.is_file() and (_REPO / path).is_file():
        path = _REPO / path
    overrides = {} if hand is None else {"hand": hand}
    return config.load(RobotConfig, path, overrides)


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MB (Linux reports ``ru_maxrss`` in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def contour_figure(gmm: GaussianMixture, eta: torch.Tensor, n_plot: int, seed: int, title: str = "") -> Any:
    """Samples and position-marginal log-density contours in the x-y, x-z and y-z planes (like Fig. 7).

    Args:
        gmm: the 9-D reach mixture.
        eta: ``(N, 9)`` training samples; ``n_plot`` of them are drawn.
        n_plot: samples to scatter.
        seed: picks which samples are drawn.

    Returns:
        A matplotlib figure: top row the samples, bottom row the model's contours over faint samples.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gen = torch.Generator().manual_seed(seed)
    shown = eta[torch.randperm(eta.shape[0], generator=gen)[: min(n_plot, eta.shape[0])]].double()
    pos = eta[:, :3].double()
    lo = pos.amin(0) - 0.1
    hi = pos.amax(0) + 0.1
    planes = [((0, 1), "x", "y"), ((0, 2), "x", "z"), ((1, 2), "y", "z")]
    fig, axes = plt.subplots(2, 3, figsize=(13, 8.5))
    for col, ((i, j), ni, nj) in enumerate(planes):
        top, bottom = axes[0, col], axes[1, col]
        top.scatter(shown[:, i], shown[:, j], s=1, alpha=0.4, color="tab:blue")
        top.set_title(f"samples {ni}-{nj}")
        marginal = gmm.marginal([i, j])
        gi = torch.linspace(float(lo[i]), float(hi[i]), 120, dtype=torch.float64)
        gj = torch.linspace(float(lo[j]), float(hi[j]), 120, dtype=torch.float64)
        A, B = torch.meshgrid(gi, gj, indexing="xy")
        with torch.no_grad():
            logp = marginal.log_prob(torch.stack([A, B], dim=-1).to(marginal.dtype))
        levels = torch.linspace(float(logp.max()) - 12.0, float(logp.max()), 13).tolist()
        bottom.scatter(shown[:, i], shown[:, j], s=1, alpha=0.08, color="gray")
        cs = bottom.contour(
            A.numpy(), B.numpy(), logp.clamp_min(levels[0] - 1).numpy(), levels=levels, cmap="viridis"
        )
        fig.colorbar(cs, ax=bottom, label="log p (position marginal)")
        bottom.set_title(f"model {ni}-{nj} (K = {gmm.n_components})")
        for ax in (top, bottom):
            ax.set_xlabel(f"{ni} [m]")
            ax.set_ylabel(f"{nj} [m]")
            ax.set_xlim(float(lo[i]), float(hi[i]))
            ax.set_ylim(float(lo[j]), float(hi[j]))
            ax.set_aspect("equal")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def run(cfg: ReachStageConfig) -> dict[str, Any]:
    """Sample, fit with K by BIC, threshold, and write the model file and figures; return the summary."""
    import matplotlib.pyplot as plt

    t_start = time.perf_counter()
    robot = load_robot_config(cfg.robot_config, cfg.hand)
    chain = RobotChain.from_config(robot)
    gen = torch.Generator().manual_seed(cfg.seed)
    s = cfg.sampling
    t0 = time.perf_counter()
    samples = reachable_samples(
        chain,
        robot.limits,
        n_samples=s.n_samples,
        slices=s.slices if s.mode == "grid" else None,
        filt=cfg.filter,
        generator=gen,
        chunk_size=s.chunk_size,
        dtype=torch.float32 if s.fk_dtype == "float32" else torch.float64,
    )
    sample_s = time.perf_counter() - t0
    X = samples.eta.to(torch.float64)
    keep_fraction, n_drawn = samples.keep_fraction, samples.n_drawn
    del samples  # the joint configurations are not needed for the fit

    logger = make_logger(cfg.trainer, "reach", cfg.name)
    run_dir = Path(logger.log_dir)
    t0 = time.perf_counter()
    sweep_X = X
    if cfg.sweep_samples is not None and cfg.sweep_samples < X.shape[0] and len(cfg.gmm.components) > 1:
        sweep_X = X[torch.randperm(X.shape[0], generator=gen)[: cfg.sweep_samples]]
    best, table = sweep_bic(
        sweep_X,
        cfg.gmm,
        cfg.trainer,
        logger,
        png_path=run_dir / "bic.png",
        title=f"reachable space ({cfg.name})",
    )
    if sweep_X is not X:
        best, final = fit_gmm(
            X, best.n_components, cfg.gmm, cfg.trainer, logger, prefix=f"em/final/K={best.n_components}/"
        )
    else:
        final = next(row for row in table if row["K"] == best.n_components)
    fit_s = time.perf_counter() - t0
    log_threshold = best.fit_threshold(X, cfg.threshold_quantile)
    shell = None
    if cfg.shell.enabled:
        # Its own generator: the joint-space samples and the sweep subset stay those of a run without it.
        shell_gen = torch.Generator().manual_seed(cfg.seed + 1)
        shell = WristShell.fit(chain, robot.limits, X, shell_gen, cfg.shell.margin, cfg.shell.n_fit)
    space = ReachableSpace(best, robot.robot, robot.hand, cfg.filter, robot.limits, shell)

    fig = contour_figure(
        best, X, cfg.plot_samples, cfg.seed, title=f"reachable space: {robot.robot} + {robot.hand}"
    )
    log_figure(logger, "reach_contours", fig, run_dir / "contours.png")
    plt.close(fig)

    summary: dict[str, Any] = {
        "robot": robot.robot,
        "hand": robot.hand,
        "n_samples": int(X.shape[0]),
        "n_configs_drawn": n_drawn,
        "keep_fraction": keep_fraction,
        "n_components": best.n_components,
        "bic_table": table,
        "sweep_samples": int(sweep_X.shape[0]),
        "final_fit": final,
        "log_threshold": log_threshold,
        "threshold_quantile": cfg.threshold_quantile,
        "train_accept_fraction": float(space.accepts(X).double().mean()),
        "train_density_accept_fraction": float(space.accepts(X, density_only=True).double().mean()),
        "shell": None if shell is None else shell.to_dict(),
        "sample_s": sample_s,
        "fit_s": fit_s,
    }
    space.save(
        cfg.model_path,
        config=config.to_dict(cfg),
        meta={k: summary[k] for k in ("n_samples", "n_components", "bic_table", "final_fit", "fit_s")},
    )
    provenance.record(cfg.model_path, provenance.arm_digest(robot.robot, robot.hand))
    summary["model_path"] = str(cfg.model_path)
    summary["run_dir"] = str(run_dir)
    summary["total_s"] = time.perf_counter() - t_start
    summary["peak_rss_mb"] = peak_rss_mb()
    logger.experiment.add_scalar("reach/peak_rss_mb", summary["peak_rss_mb"], 0)
    logger.experiment.flush()
    write_json(run_dir / "summary.json", summary)
    return summary


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = config.parse_cli(ReachStageConfig, argv, prog="python -m train.reachable", description=__doc__)
    summary = run(cfg)
    short = {k: v for k, v in summary.items() if k != "bic_table"}
    print(short, flush=True)
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
