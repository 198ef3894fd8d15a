"""Train the graspable-space model of one object (paper Sec. II-B1, eq. 4, Fig. 3-5, 18-19).

``python -m train.graspable --config configs/grasp/<object>.yaml``

1. collect simulated grasp demonstrations (:func:`torchcatch.catching.graspable.collect_grasps`): hand
   poses around the object's graspable part that the closing hand holds under gravity and shaking,
   cached in ``data/grasps/<object>.npz`` so that reruns skip the simulation;
2. split the successful grasps into training and held-out sets (``holdout_fraction``);
3. fit a GMM per candidate K in the unified Lightning loop and keep the lowest BIC
   (:func:`train.mixtures.sweep_bic`); threshold at ``threshold_quantile`` of the training grasps (the
   paper's 99%: 0.01);
4. write the model file (kind ``"grasp_gmm"``, default ``models/grasp/<object>.safetensors``), the BIC
   curve and likelihood contours like Fig. 3-4 to ``<trainer.log_dir>/grasp/<name>/version_N``, and
   measure :func:`~torchcatch.catching.graspable.grasp_metrics` on the held-out grasps.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchcatch import config, provenance
from torchcatch.catching.graspable import (
    GraspableSpace,
    GraspSampling,
    TrialConfig,
    collect_grasps,
    grasp_metrics,
)
from torchcatch.exceptions import ConfigError
from torchcatch.io import write_json
from torchcatch.mixtures import GaussianMixture
from torchcatch.sim.objects import get_object, object_names
from train.base import TrainerConfig, log_figure, make_logger
from train.mixtures import GMMStageConfig, sweep_bic

__all__ = [
    "CollectConfig",
    "GraspStageConfig",
    "run",
    "main",
    "contour_figure",
    "split_holdout",
    "unscale_mixture",
]


@dataclasses.dataclass
class CollectConfig:
    """How the demonstrations are gathered (see :func:`collect_grasps`).

    Attributes:
        n_accept: successful grasps to collect (the paper: 300).
        cache_dir: where ``<object>.npz`` and ``<object>.json`` are kept; reruns read them (a cache of other
            settings, another graspable part or other arm, hand or object models is refused).
        workers: processes running hold trials (the machine has 2 cores).
        batch_size: candidates per batch and per cache write.
        max_trials: give up after this many candidates.
        overwrite: discard a cache collected with other settings instead of stopping with an error.
        progress: tqdm bar.
    """

    n_accept: int = 300
    cache_dir: Path = Path("data/grasps")
    workers: int = 1
    batch_size: int = 32
    max_trials: int = 20_000
    overwrite: bool = False
    progress: bool = True

    def __post_init__(self) -> None:
        for name in ("n_accept", "workers", "batch_size", "max_trials"):
            if getattr(self, name) < 1:
                raise ConfigError(f"collect: '{name}' must be >= 1, got {getattr(self, name)}")


def _default_gmm() -> GMMStageConfig:
    return GMMStageConfig(components=[1, 2, 3, 4, 6, 8, 10, 12, 15], reg_covar=1e-3, tol=1e-4, max_iter=300)


@dataclasses.dataclass
class GraspStageConfig:
    """Options of the graspable-space stage (``configs/grasp/<object>.yaml``).

    Attributes:
        object: the object (``torchcatch.sim.objects.object_names()``).
        name: run name (TensorBoard logs in ``<trainer.log_dir>/grasp/<name>/version_N``); default the object.
        sampling: ranges of the candidate hand poses.
        trial: the hold trial that accepts a candidate.
        collect: collection options.
        holdout_fraction: fraction of the successful grasps kept out of training, for ``grasp_holdout_accept``.
        gmm: candidate K and EM options.
        position_scale: EM runs on the poses with positions multiplied by this (30: units of 3.3 cm),
            so that the scalar ``gmm.reg_covar`` regularizes positions by ``reg_covar / position_scale**2``
            m^2 and the rotation columns by ``reg_covar``; the fitted mixture is mapped back to metres
            exactly. Without it, a regularization large enough to keep the rotation part of 40-sample
            components from overfitting would blur positions by centimetres; at 10 (1e-3 -> a 3 mm
            standard deviation) the bottles' 4 mm range of palm gaps is blurred enough that one model
            sample in six starts with the palm inside the neck or the cap, at 30 (1 mm) one in 25.
        threshold_quantile: fraction of the training grasps below the likelihood threshold (paper: 0.01).
        model_path: the model file; default ``models/grasp/<object>.safetensors``.
        n_false_accept: model samples tried in simulation for ``grasp_false_accept_rate`` (0: skip).
        plot_slices: draw the contour figures.
        trainer: the Lightning loop's options.
        seed: seeds candidates, trials, the split, EM and the model samples.
    """

    object: str = "hammer"
    name: str | None = None
    sampling: GraspSampling = dataclasses.field(default_factory=GraspSampling)
    trial: TrialConfig = dataclasses.field(default_factory=TrialConfig)
    collect: CollectConfig = dataclasses.field(default_factory=CollectConfig)
    holdout_fraction: float = 0.2
    gmm: GMMStageConfig = dataclasses.field(default_factory=_default_gmm)
    position_scale: float = 30.0
    threshold_quantile: float = 0.01
    model_path: Path | None = None
    n_false_accept: int = 100
    plot_slices: bool = True
    trainer: TrainerConfig = dataclasses.field(default_factory=TrainerConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.object not in object_names():
            get_object(self.object)  # raises the "unknown object ...; known: ..." error
        if not 0.0 < self.holdout_fraction < 1.0:
            raise ConfigError(f"'holdout_fraction' must be in (0, 1), got {self.holdout_fraction}")
        if not (math.isfinite(self.position_scale) and self.position_scale > 0):
            raise ConfigError(f"'position_scale' must be a positive number, got {self.position_scale}")
        if not 0.0 <= self.threshold_quantile < 1.0:
            raise ConfigError(f"'threshold_quantile' must be in [0, 1), got {self.threshold_quantile}")
        if self.n_false_accept < 0:
            raise ConfigError(f"'n_false_accept' must be >= 0, got {self.n_false_accept}")
        n_train = self.collect.n_accept - math.ceil(self.holdout_fraction * self.collect.n_accept)
        if max(self.gmm.components) > n_train:
            raise ConfigError(
                f"gmm.components {self.gmm.components} asks for more components than the {n_train} training "
                f"grasps (collect.n_accept = {self.collect.n_accept}, holdout_fraction = {self.holdout_fraction})"
            )


def split_holdout(eta: np.ndarray, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A seeded random split of ``eta (N, 9)`` into ``(train, held_out)``, ``ceil(fraction N)`` held out."""
    gen = torch.Generator().manual_seed(int(seed))
    perm = torch.randperm(eta.shape[0], generator=gen).numpy()
    n_out = math.ceil(fraction * eta.shape[0])
    return eta[perm[n_out:]], eta[perm[:n_out]]


def _pose_scale(position_scale: float) -> torch.Tensor:
    return torch.tensor([position_scale] * 3 + [1.0] * 6, dtype=torch.float64)


def unscale_mixture(gmm: GaussianMixture, position_scale: float) -> GaussianMixture:
    """The mixture of the poses in metres from one fitted to poses with positions times ``position_scale``.

    With ``S = diag(s, s, s, 1, ..., 1)`` and ``y = S eta``: ``mu_eta = S^-1 mu_y``,
    ``Sigma_eta = S^-1 Sigma_y S^-1`` (densities differ by the constant ``|det S|``, which the threshold,
    computed afterwards on metres, absorbs).
    """
    inv = 1.0 / _pose_scale(position_scale).to(gmm.dtype)
    with torch.no_grad():
        cov = gmm.covariances * inv[:, None] * inv[None, :]
        cfg = gmm.config_dict()
        for key in ("n_components", "dim", "dtype"):
            cfg.pop(key)
        return GaussianMixture.from_parameters(
            gmm.weights.detach(), gmm.means.detach() * inv, cov.detach(), dtype=gmm.dtype, **cfg
        )


def _sphere_grid(az0: float, n: int = 90) -> tuple[np.ndarray, np.ndarray, torch.Tensor]:
    az = az0 + np.linspace(-np.pi, np.pi, 2 * n)
    el = np.linspace(-np.pi / 2, np.pi / 2, n)
    A, E = np.meshgrid(az, el, indexing="xy")
    dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1)
    return A, E, torch.as_tensor(dirs, dtype=torch.float64)


def _az_el(v: np.ndarray, az0: float) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth (wrapped into az0 +- pi) and elevation of directions ``v (N, 3)``."""
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    az = az0 + np.angle(np.exp(1j * (np.arctan2(v[:, 1], v[:, 0]) - az0)))
    return az, np.arcsin(np.clip(v[:, 2], -1, 1))


def contour_figure(gmm: GaussianMixture, eta: np.ndarray, title: str = "") -> Any:
    """Likelihood contours of a graspable space, like the paper's Fig. 3-4.

    Top row: the demonstrations' palm positions and the position log-density in the three coordinate
    planes through the demonstrations' median position (the paper's "eta_pos(i) = const" slices).
    Bottom row: at that fixed position, the log-density of the palm's x axis (the palm normal,
    ``eta[3:6]``) and y axis (``eta[6:9]``) over directions (azimuth, elevation in the object frame),
    from the conditional mixture p(eta_ori | eta_pos) (the paper's sub-figure (c)/(d)), with the
    directions of the demonstrations within 2 cm of that position.

    Args:
        gmm: the 9-D grasp mixture.
        eta: ``(N, 9)`` demonstrations.
        title: figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pos = eta[:, :3]
    centre = np.median(pos, axis=0)
    lo, hi = pos.min(0) - 0.03, pos.max(0) + 0.03
    marginal = gmm.marginal([0, 1, 2])
    fig, axes = plt.subplots(2, 3, figsize=(14, 8.5))
    names = "xyz"
    for col, (i, j) in enumerate([(0, 1), (0, 2), (1, 2)]):
        ax = axes[0, col]
        k = 3 - i - j
        gi = np.linspace(lo[i], hi[i], 120)
        gj = np.linspace(lo[j], hi[j], 120)
        A, B = np.meshgrid(gi, gj, indexing="xy")
        pts = np.zeros(A.shape + (3,))
        pts[..., i], pts[..., j], pts[..., k] = A, B, centre[k]
        with torch.no_grad():
            logp = marginal.log_prob(torch.as_tensor(pts, dtype=marginal.dtype)).numpy()
        top = float(logp.max())
        levels = np.linspace(top - 15.0, top, 11)
        cs = ax.contourf(A, B, np.clip(logp, levels[0] - 1, None), levels=levels, cmap="viridis", alpha=0.8)
        fig.colorbar(cs, ax=ax, label="log p(position)")
        ax.scatter(pos[:, i], pos[:, j], s=3, color="k", alpha=0.5, label="demonstrations")
        ax.set_xlabel(f"{names[i]} [m]")
        ax.set_ylabel(f"{names[j]} [m]")
        ax.set_title(f"eta_pos({k + 1}) = {centre[k]:.3f} m")
        ax.set_aspect("equal")
    near = eta[np.linalg.norm(pos - centre, axis=1) < 0.02]
    for col, (dims, label) in enumerate([([3, 4, 5], "palm x axis (normal)"), ([6, 7, 8], "palm y axis")]):
        ax = axes[1, col]
        mean_dir = eta[:, dims].mean(0)
        az0 = float(np.arctan2(mean_dir[1], mean_dir[0]))  # centre the map on the demonstrations
        A, E, dirs = _sphere_grid(az0)
        cond = gmm.condition([0, 1, 2], torch.as_tensor(centre, dtype=gmm.dtype), dims_out=dims)
        with torch.no_grad():
            logp = cond.log_prob(dirs.reshape(-1, 3).to(gmm.dtype)).reshape(A.shape).numpy()
        top = float(logp.max())
        levels = np.linspace(top - 15.0, top, 11)
        cs = ax.contourf(
            np.degrees(A), np.degrees(E), np.clip(logp, levels[0] - 1, None), levels=levels, cmap="magma"
        )
        fig.colorbar(cs, ax=ax, label="log p(direction | position)")
        if near.shape[0]:
            az, el = _az_el(near[:, dims], az0)
            ax.scatter(np.degrees(az), np.degrees(el), s=6, color="cyan", label="demonstrations within 2 cm")
            ax.legend(loc="lower left", fontsize=7)
        ax.set_xlabel("azimuth [deg]")
        ax.set_ylabel("elevation [deg]")
        ax.set_title(f"{label} at eta_pos = ({centre[0]:.3f}, {centre[1]:.3f}, {centre[2]:.3f})")
    ax = axes[1, 2]
    shown = eta[: min(300, eta.shape[0])]
    # Palm normals drawn 2 cm long from the palm positions: they point at the graspable part.
    ax.quiver(
        shown[:, 0],
        shown[:, 1],
        shown[:, 3],
        shown[:, 4],
        color="tab:red",
        angles="xy",
        scale_units="xy",
        scale=50,
        width=0.003,
    )
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("palm positions and normals (x-y)")
    ax.set_aspect("equal")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def run(cfg: GraspStageConfig) -> dict[str, Any]:
    """Collect (or load), fit with K by BIC, threshold, evaluate, and write the model and figures."""
    import matplotlib.pyplot as plt

    t_start = time.perf_counter()
    torch.set_num_threads(1)
    name = cfg.name or cfg.object
    model_path = (
        cfg.model_path if cfg.model_path is not None else Path("models/grasp") / f"{cfg.object}.safetensors"
    )
    c = cfg.collect
    t0 = time.perf_counter()
    demos = collect_grasps(
        cfg.object,
        n_accept=c.n_accept,
        seed=cfg.seed,
        cache_dir=c.cache_dir,
        sampling=cfg.sampling,
        trial=cfg.trial,
        workers=c.workers,
        batch_size=c.batch_size,
        max_trials=c.max_trials,
        overwrite=c.overwrite,
        progress=c.progress,
    )
    collect_s = time.perf_counter() - t0
    train, held_out = split_holdout(demos.accepted, cfg.holdout_fraction, cfg.seed)
    X = torch.as_tensor(train, dtype=torch.float64)

    logger = make_logger(cfg.trainer, "grasp", name)
    run_dir = Path(logger.log_dir)
    t0 = time.perf_counter()
    scaled, table = sweep_bic(
        X * _pose_scale(cfg.position_scale),
        cfg.gmm,
        cfg.trainer,
        logger,
        png_path=run_dir / "bic.png",
        title=f"graspable space ({cfg.object}), positions x {cfg.position_scale:g}",
    )
    best = unscale_mixture(scaled, cfg.position_scale)
    fit_s = time.perf_counter() - t0
    log_threshold = best.fit_threshold(X, cfg.threshold_quantile)
    space = GraspableSpace(best, cfg.object)

    if cfg.plot_slices:
        fig = contour_figure(
            best, train, title=f"graspable space of the {cfg.object}: K = {best.n_components}"
        )
        log_figure(logger, "grasp_contours", fig, run_dir / "contours.png")
        plt.close(fig)

    summary: dict[str, Any] = {
        "object": cfg.object,
        **{k: v for k, v in demos.summary().items() if k != "object"},
        "n_train": int(train.shape[0]),
        "n_held_out": int(held_out.shape[0]),
        "n_components": best.n_components,
        "bic_table": table,
        "log_threshold": log_threshold,
        "threshold_quantile": cfg.threshold_quantile,
        "train_accept_fraction": float(space.accepts(X).double().mean()),
        "collect_s": collect_s,
        "fit_s": fit_s,
    }
    space.save(
        model_path,
        config=config.to_dict(cfg),
        meta={
            k: summary[k]
            for k in ("n_train", "n_held_out", "n_tried", "n_accepted", "n_components", "bic_table")
        },
    )
    provenance.record(model_path, provenance.grasp_digest(cfg.object))
    np.save(run_dir / "held_out.npy", held_out)
    t0 = time.perf_counter()
    metrics = grasp_metrics(cfg.object, space, held_out, cfg.n_false_accept, cfg.seed, cfg.trial, c.workers)
    summary.update(metrics)
    summary["metrics_s"] = time.perf_counter() - t0
    for key in ("grasp_holdout_accept", "grasp_false_accept_rate", "acceptance_rate"):
        if isinstance(summary.get(key), float):
            logger.experiment.add_scalar(f"grasp/{key}", summary[key], 0)
    logger.experiment.flush()
    summary["model_path"] = str(model_path)
    summary["run_dir"] = str(run_dir)
    summary["total_s"] = time.perf_counter() - t_start
    write_json(run_dir / "summary.json", summary)
    return summary


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = config.parse_cli(GraspStageConfig, argv, prog="python -m train.graspable", description=__doc__)
    summary = run(cfg)
    print({k: v for k, v in summary.items() if k != "bic_table"}, flush=True)
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
