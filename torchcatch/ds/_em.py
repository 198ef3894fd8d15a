"""A small full-covariance EM for initializing the constrained mixtures of this package.

``torchcatch.mixtures.GaussianMixture`` was not there yet when ``ds`` was written; this private
fit only has to give SEDS and the CDS inference model a sensible starting point, so it stays minimal:
k-means++ seeding, a few k-means rounds, then EM with responsibilities in log space.
"""

from __future__ import annotations

import math

import torch

from torchcatch.exceptions import DataError


def _kmeans_pp(data: torch.Tensor, k: int, gen: torch.Generator) -> torch.Tensor:
    n = data.shape[0]
    centers = [data[torch.randint(n, (1,), generator=gen)].squeeze(0)]
    for _ in range(1, k):
        d2 = torch.cdist(data, torch.stack(centers)).pow(2).min(dim=1).values
        probs = d2 / d2.sum() if d2.sum() > 0 else torch.full_like(d2, 1.0 / n)
        centers.append(data[torch.multinomial(probs, 1, generator=gen)].squeeze(0))
    return torch.stack(centers)


def fit_gmm(
    data: torch.Tensor, k: int, seed: int = 0, iters: int = 200, reg: float = 1e-6, tol: float = 1e-8
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Maximum-likelihood GMM by EM.

    Args:
        data: (N, D) samples, float64.
        k: number of components.
        seed: seeds the k-means++ initialization.
        iters: EM iterations at most.
        reg: added to every covariance diagonal, relative to the data variance.
        tol: stop when the mean log-likelihood improves by less than this.

    Returns:
        ``(priors (K,), means (K, D), covariances (K, D, D))``.
    """
    n, dim = data.shape
    if n < k:
        raise DataError(f"need at least n_components={k} samples to fit a mixture, got {n}")
    gen = torch.Generator().manual_seed(seed)
    eye = torch.eye(dim, dtype=data.dtype)
    reg_mat = reg * data.var(dim=0).mean().clamp_min(1e-12) * eye

    means = _kmeans_pp(data, k, gen)
    for _ in range(10):  # a few Lloyd rounds make EM start from compact clusters
        labels = torch.cdist(data, means).argmin(dim=1)
        for j in range(k):
            members = data[labels == j]
            if len(members) > 0:
                means[j] = members.mean(dim=0)
    labels = torch.cdist(data, means).argmin(dim=1)
    resp = torch.nn.functional.one_hot(labels, k).to(data.dtype)

    prev = -math.inf
    for _ in range(iters):
        nk = resp.sum(dim=0) + 1e-10
        priors = nk / n
        means = (resp.T @ data) / nk[:, None]
        diff = data[None] - means[:, None]  # (K, N, D)
        covs = torch.einsum("kn,kni,knj->kij", resp.T, diff, diff) / nk[:, None, None] + reg_mat
        joint = log_joint(data, priors, means, covs)
        norm = torch.logsumexp(joint, dim=1, keepdim=True)
        resp = torch.exp(joint - norm)
        ll = norm.mean().item()
        if ll - prev < tol:
            break
        prev = ll
    return priors, means, covs


def log_joint(
    data: torch.Tensor, priors: torch.Tensor, means: torch.Tensor, covs: torch.Tensor
) -> torch.Tensor:
    """``log pi_k + log N(x_n; mu_k, Sigma_k)`` for data (N, D) -> (N, K)."""
    dim = data.shape[1]
    chol = torch.linalg.cholesky(covs)
    diff = data[None] - means[:, None]
    sol = torch.linalg.solve_triangular(chol, diff.transpose(1, 2), upper=False)  # (K, D, N)
    log_det = 2 * torch.log(torch.diagonal(chol, dim1=1, dim2=2)).sum(dim=1)
    log_pdf = -0.5 * (sol.pow(2).sum(dim=1) + log_det[:, None] + dim * math.log(2 * math.pi))
    return log_pdf.T + torch.log(priors)[None]
