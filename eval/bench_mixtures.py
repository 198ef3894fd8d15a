"""EM fit time of torchcatch's GaussianMixture against sklearn's, on the reachable space's problem size.

Issue 6 asks for ``em_fit_s`` and ``em_fit_s_sklearn`` on 200,000 9-D hand poses with K = 22, EM at
most as slow as sklearn's. Until the robot model is ready this benchmark uses a synthetic pose data
set of the same size and kind: clusters of palm poses eta = [p; R[:,0]; R[:,1]] around an arm's
workspace (positions in a shell 0.3-0.8 m from the base, above z = 0.1 m; orientations scattered
around a random rotation per cluster). ``eval.spaces`` measures the same figures on the real
reachable samples.

Both fits start from the same parameters (this module's seeded k-means++ initialization, handed to
sklearn as ``weights_init`` / ``means_init`` / ``precisions_init``) with the same ``tol``,
``max_iter`` and ``reg_covar``, in the same process, single-threaded (torch and sklearn's BLAS both limited to one thread). sklearn's timed ``fit`` also
runs its own (cheap, ``random_from_data``) initialization pass, which the given parameters then
override; ``em_fit_s`` includes this module's equivalent set-up (``init_em`` with
``init="current"``). The k-means++ initialization is timed separately as ``init_s``.

Run: ``python -m eval.bench_mixtures`` (full size) or ``--n_samples 50000`` for a quick run.
"""

from __future__ import annotations

import dataclasses
import resource
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from eval.common import emit_metrics, median
from torchcatch.config import parse_cli
from torchcatch.exceptions import ConfigError
from torchcatch.mixtures import GaussianMixture


@dataclasses.dataclass
class BenchMixturesConfig:
    """Options of the mixture benchmark."""

    seed: int = 0
    n_samples: int = 200000
    n_components: int = 22
    dim: int = 9  # 9: synthetic pose vectors; any other value: clustered Gaussian data of that dimension
    n_clusters: int = 30  # clusters in the synthetic data (more than K, so the fit is not exact)
    max_iter: int = 100
    tol: float = 1e-3
    reg_covar: float = 1e-6
    repeats: int = 1
    sklearn: bool = True
    out_dir: str = "runs/bench_mixtures"

    def __post_init__(self) -> None:
        for name in ("n_samples", "n_components", "dim", "n_clusters", "max_iter", "repeats"):
            if getattr(self, name) < 1:
                raise ConfigError(f"key '{name}' must be >= 1, got {getattr(self, name)}")
        if self.n_samples < self.n_components:
            raise ConfigError(
                f"key 'n_samples' ({self.n_samples}) must be >= n_components ({self.n_components})"
            )


def synthetic_poses(n: int, n_clusters: int, seed: int) -> np.ndarray:
    """Clustered palm poses ``(n, 9)``: eta = [p; R[:,0]; R[:,1]], p in a shell above z = 0.1 m."""
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=(n_clusters, 3))
    direction[:, 2] = np.abs(direction[:, 2]) + 0.2
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    centers = direction * rng.uniform(0.3, 0.8, size=(n_clusters, 1))
    centers[:, 2] += 0.1
    spread = rng.uniform(0.03, 0.12, size=(n_clusters, 3))  # per-axis position std, m
    mixing = Rotation.random(n_clusters, random_state=rng).as_matrix()
    base = Rotation.random(n_clusters, random_state=rng)
    scatter = rng.uniform(0.15, 0.5, size=n_clusters)  # orientation scatter, rad
    label = rng.choice(n_clusters, size=n, p=rng.dirichlet(np.full(n_clusters, 3.0)))
    local = rng.normal(size=(n, 3)) * spread[label]
    pos = centers[label] + np.einsum("nij,nj->ni", mixing[label], local)
    pos[:, 2] = np.maximum(pos[:, 2], 0.1)
    tilt = Rotation.from_rotvec(rng.normal(size=(n, 3)) * scatter[label, None])
    R = (base[label] * tilt).as_matrix()
    return np.concatenate([pos, R[:, :, 0], R[:, :, 1]], axis=1)


def synthetic_gaussians(n: int, dim: int, n_clusters: int, seed: int) -> np.ndarray:
    """Clustered Gaussian data ``(n, dim)`` with random full covariances."""
    rng = np.random.default_rng(seed)
    centers = rng.normal(scale=3.0, size=(n_clusters, dim))
    factors = rng.normal(scale=0.5, size=(n_clusters, dim, dim))
    label = rng.choice(n_clusters, size=n)
    return centers[label] + np.einsum("nij,nj->ni", factors[label], rng.normal(size=(n, dim)))


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def run(cfg: BenchMixturesConfig) -> dict[str, Any]:
    """Fit both implementations from the same initialization and return the metrics."""
    torch.set_num_threads(1)
    if cfg.dim == 9:
        X = synthetic_poses(cfg.n_samples, cfg.n_clusters, cfg.seed)
    else:
        X = synthetic_gaussians(cfg.n_samples, cfg.dim, cfg.n_clusters, cfg.seed)
    kw = dict(reg_covar=cfg.reg_covar, tol=cfg.tol, max_iter=cfg.max_iter, seed=cfg.seed)
    rss_before = _peak_rss_mb()  # imports and data: the baseline the fits add to

    start = GaussianMixture(cfg.n_components, **kw)
    t0 = time.perf_counter()
    start.init_em(X)
    init_s = time.perf_counter() - t0
    w0, m0, c0 = (t.detach().clone() for t in (start.weights, start.means, start.covariances))

    times, fits = [], []
    for _ in range(cfg.repeats):
        gmm = GaussianMixture.from_parameters(w0, m0, c0, **kw)
        t0 = time.perf_counter()
        info = gmm.fit(X, init="current")
        times.append(time.perf_counter() - t0)
        fits.append((gmm, info))
    gmm, info = fits[-1]
    metrics: dict[str, Any] = {
        "n_samples": cfg.n_samples,
        "n_components": cfg.n_components,
        "dim": cfg.dim,
        "em_fit_s": median(times),
        "init_s": init_s,
        "n_iter": info.n_iter,
        "converged": info.converged,
        "mean_log_likelihood": gmm.score(X),
        "peak_rss_mb_before_fit": rss_before,
        "peak_rss_mb_torch": _peak_rss_mb(),
    }
    if cfg.sklearn:
        from sklearn.mixture import GaussianMixture as SkGaussianMixture
        from threadpoolctl import threadpool_limits

        precisions = torch.linalg.inv(c0).numpy()
        sk_times = []
        for _ in range(cfg.repeats):
            sk = SkGaussianMixture(
                cfg.n_components,
                covariance_type="full",
                tol=cfg.tol,
                reg_covar=cfg.reg_covar,
                max_iter=cfg.max_iter,
                init_params="random_from_data",
                weights_init=w0.numpy(),
                means_init=m0.numpy(),
                precisions_init=precisions,
                random_state=cfg.seed,
            )
            with threadpool_limits(limits=1):  # one BLAS thread, as torch.set_num_threads(1)
                t0 = time.perf_counter()
                sk.fit(X)
                sk_times.append(time.perf_counter() - t0)
        sk_ll = float(sk.score(X))
        metrics.update(
            em_fit_s_sklearn=median(sk_times),
            em_fit_ratio=metrics["em_fit_s"] / median(sk_times),
            n_iter_sklearn=int(sk.n_iter_),
            converged_sklearn=bool(sk.converged_),
            mean_log_likelihood_sklearn=sk_ll,
            mean_log_likelihood_rel_diff=abs(metrics["mean_log_likelihood"] - sk_ll) / abs(sk_ll),
        )
    metrics["peak_rss_mb"] = _peak_rss_mb()
    emit_metrics(cfg.out_dir, metrics)
    return metrics


def main(argv: Sequence[str] | None = None) -> None:
    cfg = parse_cli(BenchMixturesConfig, argv, prog="python -m eval.bench_mixtures", description=__doc__)
    run(cfg)


if __name__ == "__main__":
    main(sys.argv[1:])
