"""What the graspable and reachable spaces share: drawing valid poses that a pose mixture accepts."""

from __future__ import annotations

import torch
from torch import Tensor

from torchcatch.exceptions import DataError
from torchcatch.geometry import orthonormalize_pose9
from torchcatch.mixtures import GaussianMixture


def sample_accepted_poses(
    gmm: GaussianMixture,
    n: int,
    log_threshold: float,
    generator: torch.Generator | None = None,
    batch: int = 1024,
    max_batches: int = 1000,
) -> Tensor:
    """``n`` valid 9-D poses drawn from ``gmm`` whose log-density is at least ``log_threshold``, ``(n, 9)``.

    A draw from a 9-D Gaussian has non-orthonormal rotation columns; each is projected onto a valid pose
    (Gram-Schmidt, :func:`orthonormalize_pose9`) and kept if the projected pose is accepted, as a planner
    would query it.

    Raises:
        DataError: fewer than ``n`` accepted poses within ``max_batches`` batches.
    """
    out: list[Tensor] = []
    got = 0
    for _ in range(max_batches):
        eta = orthonormalize_pose9(gmm.sample(batch, generator))
        eta = eta[gmm.log_prob(eta) >= log_threshold]
        out.append(eta)
        got += eta.shape[0]
        if got >= n:
            return torch.cat(out)[:n]
    raise DataError(f"only {got} of {max_batches * batch} projected samples are accepted; wanted {n}")
