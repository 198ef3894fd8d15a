"""Gram-Schmidt and the 9-D pose vector eta = [p; R[:, 0]; R[:, 1]]."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from torchcatch.exceptions import ShapeError
from torchcatch.geometry import gram_schmidt, orthonormalize_pose9, pose9_from_pR, pose9_to_pR

SHAPES = [(), (5,), (2, 3)]
DTYPES = [torch.float32, torch.float64]
TOL = {torch.float32: 2e-6, torch.float64: 1e-12}


def random_matrices(shape: tuple[int, ...], seed: int, dtype: torch.dtype) -> torch.Tensor:
    R = Rotation.random(max(1, math.prod(shape)), random_state=seed).as_matrix()
    return torch.tensor(R, dtype=dtype).reshape(shape + (3, 3))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_gram_schmidt_gives_orthonormal_right_handed_matrices(shape, dtype, seed):
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(shape + (3,), generator=gen, dtype=dtype) * 3
    y = torch.randn(shape + (3,), generator=gen, dtype=dtype) * 0.2
    R = gram_schmidt(x, y)
    assert R.shape == shape + (3, 3) and R.dtype == dtype
    eye = torch.eye(3, dtype=dtype).expand(shape + (3, 3))
    tol = 10 * TOL[dtype]
    torch.testing.assert_close(R.transpose(-1, -2) @ R, eye, atol=tol, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(shape, dtype=dtype), atol=tol, rtol=0)
    torch.testing.assert_close(R[..., :, 0], x / x.norm(dim=-1, keepdim=True), atol=tol, rtol=0)
    # The second column lies in span(x, y) on y's side of x: it matches QR of [x y] up to QR's signs.
    q, r = np.linalg.qr(torch.stack((x, y), -1).double().reshape(-1, 3, 2).numpy())
    q = q * np.sign(np.diagonal(r, axis1=-2, axis2=-1))[:, None, :]
    ref = torch.tensor(q, dtype=dtype).reshape(shape + (3, 2))
    torch.testing.assert_close(R[..., :, :2], ref, atol=tol, rtol=0)


def test_gram_schmidt_returns_a_rotation_matrix_from_its_own_columns(seed):
    R = random_matrices((10,), seed, torch.float64)
    torch.testing.assert_close(gram_schmidt(R[..., 0], R[..., 1]), R, atol=1e-14, rtol=0)
    torch.testing.assert_close(
        gram_schmidt(2.5 * R[..., 0], R[..., 1] + 0.7 * R[..., 0]), R, atol=1e-14, rtol=0
    )


def test_gram_schmidt_broadcasts_and_is_differentiable(seed):
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(4, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    y = torch.randn(3, generator=gen, dtype=torch.float64, requires_grad=True)
    assert gram_schmidt(x, y).shape == (4, 3, 3)
    assert torch.autograd.gradcheck(gram_schmidt, (x, y), eps=1e-7, atol=1e-6)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_pose9_round_trip(shape, dtype, seed):
    R = random_matrices(shape, seed, dtype)
    p = torch.randn(shape + (3,), generator=torch.Generator().manual_seed(seed), dtype=dtype)
    eta = pose9_from_pR(p, R)
    assert eta.shape == shape + (9,)
    torch.testing.assert_close(eta[..., 3:6], R[..., :, 0])
    torch.testing.assert_close(eta[..., 6:9], R[..., :, 1])
    p2, R2 = pose9_to_pR(eta)
    torch.testing.assert_close(p2, p)
    torch.testing.assert_close(R2, R, atol=10 * TOL[dtype], rtol=0)
    torch.testing.assert_close(orthonormalize_pose9(eta), eta, atol=10 * TOL[dtype], rtol=0)


def test_pose9_from_pR_broadcasts_one_rotation_over_positions(seed):
    R = random_matrices((), seed, torch.float64)
    p = torch.randn(5, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    eta = pose9_from_pR(p, R)
    assert eta.shape == (5, 9)
    torch.testing.assert_close(
        eta[:, 3:], pose9_from_pR(torch.zeros(3, dtype=torch.float64), R)[3:].expand(5, 6)
    )


def test_orthonormalize_pose9_projects_noisy_poses_and_is_idempotent(seed):
    gen = torch.Generator().manual_seed(seed)
    R = random_matrices((20,), seed, torch.float64)
    p = torch.randn(20, 3, generator=gen, dtype=torch.float64)
    noisy = pose9_from_pR(p, R) + 0.05 * torch.randn(20, 9, generator=gen, dtype=torch.float64)
    eta = orthonormalize_pose9(noisy)
    torch.testing.assert_close(eta[:, :3], noisy[:, :3])
    _, R_clean = pose9_to_pR(eta)
    eye = torch.eye(3, dtype=torch.float64).expand(20, 3, 3)
    torch.testing.assert_close(R_clean.transpose(-1, -2) @ R_clean, eye, atol=1e-12, rtol=0)
    torch.testing.assert_close(orthonormalize_pose9(eta), eta, atol=1e-12, rtol=0)
    # Small noise moves the rotation only a little: the projection lands near the clean pose.
    assert float((R_clean - R).abs().max()) < 0.3


@pytest.mark.parametrize(
    "call, match",
    [
        (
            lambda: gram_schmidt(torch.zeros(2), torch.zeros(3)),
            r"x must have shape \(\.\.\., 3\).*got \(2,\)",
        ),
        (
            lambda: gram_schmidt(torch.zeros(2, 3), torch.zeros(4, 3)),
            r"batch shapes of x and y do not broadcast",
        ),
        (lambda: pose9_from_pR(torch.zeros(3), torch.zeros(3, 4)), r"R must have shape \(\.\.\., 3, 3\)"),
        (lambda: pose9_from_pR(torch.zeros(4), torch.eye(3)), r"p must have shape \(\.\.\., 3\)"),
        (lambda: pose9_to_pR(torch.zeros(5, 7)), r"eta must have shape \(\.\.\., 9\).*got \(5, 7\)"),
        (lambda: orthonormalize_pose9(torch.zeros(6)), r"eta must have shape \(\.\.\., 9\)"),
    ],
)
def test_bad_shapes_raise_shape_error(call, match):
    with pytest.raises(ShapeError, match=match):
        call()
