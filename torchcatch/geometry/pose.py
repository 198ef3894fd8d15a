"""The 9-D pose vector eta = [p; R[:, 0]; R[:, 1]] of the graspable-space model (paper, eq. 4).

A rotation matrix is redundant but continuous and free of the q / -q ambiguity, which matters
because the Gaussian models compare poses by Euclidean distance (paper, Section II-B1). Its
first two columns suffice; the third is their cross product after Gram-Schmidt.
"""

from __future__ import annotations

import torch

from torchcatch.geometry._checks import check_broadcast, check_last, check_matrix

__all__ = ["gram_schmidt", "pose9_from_pR", "pose9_to_pR", "orthonormalize_pose9"]


def gram_schmidt(x: torch.Tensor, y: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """Rotation matrix whose first column is along x and second is y made orthogonal to x.

    Columns: ``e1 = x / |x|``, ``e2 = (y - (e1 . y) e1) / |...|``, ``e3 = e1 x e2``, so the result
    is orthonormal with det +1 whenever x != 0 and y is not parallel to x (otherwise degenerate).

    Args:
        x: (..., 3) first direction.
        y: (..., 3) second direction; batch shape broadcastable with x's.
        eps: floor on the norms, so degenerate inputs give finite numbers instead of NaN.

    Returns:
        (..., 3, 3) rotation matrices with columns e1, e2, e3.
    """
    check_last(x, 3, "x", "first column")
    check_last(y, 3, "y", "second column")
    check_broadcast(x.shape[:-1], y.shape[:-1], "x and y")
    e1 = x / torch.linalg.vector_norm(x, dim=-1, keepdim=True).clamp_min(eps)
    u2 = y - (e1 * y).sum(-1, keepdim=True) * e1
    e2 = u2 / torch.linalg.vector_norm(u2, dim=-1, keepdim=True).clamp_min(eps)
    e1, e2 = torch.broadcast_tensors(e1, e2)
    e3 = torch.linalg.cross(e1, e2, dim=-1)
    return torch.stack((e1, e2, e3), dim=-1)


def pose9_from_pR(p: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """Pose vector ``eta = [p; R[:, 0]; R[:, 1]]``.

    Args:
        p: (..., 3) positions (m).
        R: (..., 3, 3) rotation matrices; batch shape broadcastable with p's.

    Returns:
        (..., 9) pose vectors eta.
    """
    check_last(p, 3, "p", "position")
    check_matrix(R, "R")
    batch = check_broadcast(p.shape[:-1], R.shape[:-2], "p and R")
    parts = (p, R[..., :, 0], R[..., :, 1])
    return torch.cat([part.expand(batch + (3,)) for part in parts], dim=-1)


def pose9_to_pR(eta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Position and rotation matrix of a pose vector; the columns are re-orthonormalized.

    Args:
        eta: (..., 9) pose vectors [p; r1; r2], r1 and r2 not necessarily orthonormal.

    Returns:
        p: (..., 3) positions, and R: (..., 3, 3) rotation matrices ``gram_schmidt(r1, r2)``.
    """
    check_last(eta, 9, "eta", "pose [p; R[:, 0]; R[:, 1]]")
    return eta[..., :3], gram_schmidt(eta[..., 3:6], eta[..., 6:9])


def orthonormalize_pose9(eta: torch.Tensor) -> torch.Tensor:
    """Project a pose vector onto valid poses: its rotation part becomes two orthonormal columns.

    Args:
        eta: (..., 9) pose vectors, for example a GMM mean or an optimizer's iterate.

    Returns:
        (..., 9) pose vectors with the same position and Gram-Schmidt-orthonormalized columns.
    """
    p, R = pose9_to_pR(eta)
    return pose9_from_pR(p, R)
