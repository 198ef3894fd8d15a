"""k-means++ seeding and a few Lloyd iterations, used to initialize EM.

Distances are computed in chunks as ``|x|^2 - 2 x.c + |c|^2`` (one GEMM per chunk), so memory stays
at a few chunk-sized buffers whatever the number of samples.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["kmeans_plusplus", "lloyd"]


def _sq_dist(X: Tensor, x_sq: Tensor, centers: Tensor) -> Tensor:
    """Squared distances ``(N, C)`` between rows of X ``(N, D)`` and centers ``(C, D)``."""
    d = torch.addmm(x_sq.unsqueeze(1), X, centers.T, alpha=-2.0) + centers.square().sum(1)
    return d.clamp_min_(0.0)


def kmeans_plusplus(
    X: Tensor, k: int, generator: torch.Generator, n_local_trials: int | None = None
) -> Tensor:
    """Greedy k-means++ seeding (Arthur and Vassilvitskii 2007, with sklearn's local trials).

    Each new center is drawn with probability proportional to the squared distance to the nearest
    chosen center; of ``n_local_trials`` draws, the one that lowers the total potential most is kept.

    Args:
        X: ``(N, D)`` samples.
        k: number of centers, ``k <= N``.
        generator: the random source (seeded by the caller).
        n_local_trials: draws per center (default ``2 + floor(log k)``).

    Returns:
        ``(k,)`` indices of the chosen rows of X.
    """
    n = X.shape[0]
    trials = n_local_trials or 2 + int(math.log(k))
    x_sq = X.square().sum(1)
    first = int(torch.randint(n, (1,), generator=generator, device=X.device))
    indices = [first]
    closest = _sq_dist(X, x_sq, X[first : first + 1]).squeeze(1)
    for _ in range(1, k):
        potential = closest.sum()
        if potential <= 0:  # every sample coincides with a center: any row is as good as any other
            cand = torch.randint(n, (trials,), generator=generator, device=X.device)
        else:
            draws = torch.rand(trials, generator=generator, dtype=X.dtype, device=X.device) * potential
            cand = torch.searchsorted(torch.cumsum(closest, 0), draws).clamp_max_(n - 1)
        dist = torch.minimum(closest.unsqueeze(1), _sq_dist(X, x_sq, X[cand]))  # (N, trials)
        best = int(torch.argmin(dist.sum(0)))
        indices.append(int(cand[best]))
        closest = dist[:, best].contiguous()
    return torch.tensor(indices, device=X.device)


def lloyd(X: Tensor, centers: Tensor, n_iter: int, chunk_rows: int) -> tuple[Tensor, Tensor]:
    """Lloyd iterations from ``centers`` until the labels stop changing or ``n_iter`` is reached.

    A center that loses all its samples stays where it is.

    Args:
        X: ``(N, D)``.
        centers: ``(C, D)`` initial centers.
        n_iter: most iterations (0 only assigns labels).
        chunk_rows: rows per distance chunk.

    Returns:
        ``(centers (C, D), labels (N,))``.
    """
    x_sq = X.square().sum(1)
    k = centers.shape[0]

    def assign(c: Tensor) -> Tensor:
        return torch.cat(
            [
                _sq_dist(xc, sq, c).argmin(1)
                for xc, sq in zip(X.split(chunk_rows), x_sq.split(chunk_rows), strict=True)
            ]
        )

    labels = assign(centers)
    for _ in range(n_iter):
        counts = torch.bincount(labels, minlength=k).to(X.dtype)
        sums = torch.zeros_like(centers).index_add_(0, labels, X)
        centers = torch.where(counts.unsqueeze(1) > 0, sums / counts.clamp_min(1).unsqueeze(1), centers)
        new = assign(centers)
        if torch.equal(new, labels):
            break
        labels = new
    return centers, labels
