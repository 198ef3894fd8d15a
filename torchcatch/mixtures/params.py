"""Batched Gaussian-mixture parameters and the closed-form operations the catch planner needs.

:class:`MixtureParams` holds a batch of mixtures as plain tensors, ``log_weights: (*b, K)``,
``means: (*b, K, D)`` and ``scale_tril: (*b, K, D, D)`` (lower Cholesky factors of the
covariances), so that one call moves the graspable-space mixture to all T predicted object poses
(eq. 5-7) or multiplies T of them with the reachable-space mixture (eq. 8-10). Everything is
differentiable and follows the broadcasting rule of ``torch.distributions``: a point tensor has
shape ``(..., *b, D)`` and is matched against the batch from the right.

Covariance factors are never obtained by subtracting covariances from each other: the marginal and
the conditional factors are blocks of a Cholesky factor of the permuted covariance, and the rotated
factor is re-triangularized by a QR decomposition. Both keep the factors exact for the
near-singular covariances that 9-D pose data produces (two unit-norm, orthogonal columns leave only
three of the six orientation directions with real spread).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor
from torch.distributions import Categorical, MixtureSameFamily, MultivariateNormal

from torchcatch.exceptions import DataError, ShapeError

__all__ = ["MixtureParams", "Product", "Regression", "ORTHONORMAL_TOL", "tril_from_factor"]

#: Largest ``max |R^T R - I|`` accepted for a rotation matrix in :meth:`MixtureParams.transformed`.
ORTHONORMAL_TOL = 1e-4

_LOG_2PI = math.log(2.0 * math.pi)


class Product(NamedTuple):
    """The product of two mixtures (eq. 8-10).

    ``p_1(x) p_2(x) = exp(log_normalizer) * mixture.log_prob(x).exp()`` for every x, where
    ``mixture`` has normalized weights.
    """

    mixture: MixtureParams
    log_normalizer: Tensor  # (*b,)


class Regression(NamedTuple):
    """Gaussian mixture regression of the output dimensions given the input dimensions.

    ``mean`` and ``covariance`` are the first two moments of the conditional mixture ``mixture``.
    """

    mean: Tensor  # (..., D_out)
    covariance: Tensor  # (..., D_out, D_out)
    mixture: MixtureParams


def tril_from_factor(factor: Tensor) -> Tensor:
    """Lower Cholesky factor of ``factor @ factor^T``, through a QR decomposition.

    Args:
        factor: ``(..., m, n)`` with ``m <= n`` and full row rank.

    Returns:
        ``(..., m, m)`` lower-triangular ``L`` with a positive diagonal and ``L L^T = A A^T``.
    """
    # A^T = Q R  =>  A A^T = R^T R, so R^T is a triangular factor once its diagonal is made positive.
    _, r = torch.linalg.qr(factor.mT, mode="reduced")
    sign = torch.sign(torch.diagonal(r, dim1=-2, dim2=-1))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    return (r * sign.unsqueeze(-1)).mT


def _precision_cholesky(scale_tril: Tensor) -> Tensor:
    """Upper factor ``P = L^{-T}`` of the precision (``Sigma^{-1} = P P^T``): ``(..., D, D)``."""
    eye = torch.eye(scale_tril.shape[-1], dtype=scale_tril.dtype, device=scale_tril.device)
    return torch.linalg.solve_triangular(scale_tril, eye.expand_as(scale_tril), upper=False).mT


def _half_log_det(scale_tril: Tensor) -> Tensor:
    return torch.log(torch.diagonal(scale_tril, dim1=-2, dim2=-1)).sum(-1)


def _dims(dims: Sequence[int] | Tensor, dim: int, name: str) -> list[int]:
    out = [int(d) for d in (dims.tolist() if isinstance(dims, Tensor) else dims)]
    if not out:
        raise ShapeError(f"{name} is empty; give at least one dimension in 0..{dim - 1}")
    bad = [d for d in out if not 0 <= d < dim]
    if bad:
        raise ShapeError(f"{name} {out} has dimensions {bad} outside 0..{dim - 1}")
    if len(set(out)) != len(out):
        raise ShapeError(f"{name} {out} repeats a dimension")
    return out


@dataclass(frozen=True)
class MixtureParams:
    """A batch of Gaussian mixtures, p(x) = sum_k pi_k N(x | mu_k, Sigma_k) (the paper's eq. 4).

    Attributes:
        log_weights: ``(*b, K)`` log pi_k, normalized over K.
        means: ``(*b, K, D)`` mu_k.
        scale_tril: ``(*b, K, D, D)`` lower Cholesky factors L_k, Sigma_k = L_k L_k^T.
    """

    log_weights: Tensor
    means: Tensor
    scale_tril: Tensor

    def __post_init__(self) -> None:
        lw, mu, L = self.log_weights, self.means, self.scale_tril
        if mu.ndim < 2:
            raise ShapeError(f"means must be (*b, K, D), got shape {tuple(mu.shape)}")
        if lw.shape != mu.shape[:-1]:
            raise ShapeError(
                f"log_weights must be (*b, K) = {tuple(mu.shape[:-1])} to match means, got {tuple(lw.shape)}"
            )
        if L.shape != mu.shape + mu.shape[-1:]:
            raise ShapeError(
                f"scale_tril must be (*b, K, D, D) = {tuple(mu.shape + mu.shape[-1:])}, got {tuple(L.shape)}"
            )

    # ------------------------------------------------------------------ construction and views
    @classmethod
    def from_covariances(
        cls, weights: Tensor, means: Tensor, covariances: Tensor, validate: bool = True
    ) -> MixtureParams:
        """Build from weights ``(*b, K)``, means ``(*b, K, D)`` and covariances ``(*b, K, D, D)``.

        Raises:
            DataError: weights not positive or not summing to 1 (within 1e-6), non-finite values, or a
                covariance that is not symmetric positive definite.
        """
        weights, means, covariances = (torch.as_tensor(t) for t in (weights, means, covariances))
        if validate:
            for name, t in (("weights", weights), ("means", means), ("covariances", covariances)):
                if not torch.isfinite(t).all():
                    raise DataError(f"{name} contain NaN or infinite values")
            if (weights <= 0).any():
                raise DataError(f"weights must be positive, got min {weights.min().item():.3g}")
            total = weights.sum(-1)
            if ((total - 1).abs() > 1e-6).any():
                raise DataError(f"weights must sum to 1 over the components, got sums {total.tolist()}")
            asym = (covariances - covariances.mT).abs().amax() if covariances.numel() else 0.0
            if asym > 1e-8 * max(1.0, float(covariances.abs().amax())):
                raise DataError(f"covariances must be symmetric, max |S - S^T| = {float(asym):.3g}")
        L, info = torch.linalg.cholesky_ex(covariances)
        if (info != 0).any():
            bad = torch.nonzero(info.reshape(-1)).reshape(-1).tolist()
            raise DataError(f"covariances {bad} (flattened index) are not positive definite")
        return cls(torch.log(weights), means, L)

    @property
    def batch_shape(self) -> torch.Size:
        return self.means.shape[:-2]

    @property
    def n_components(self) -> int:
        return self.means.shape[-2]

    @property
    def dim(self) -> int:
        return self.means.shape[-1]

    @property
    def weights(self) -> Tensor:
        """``(*b, K)``."""
        return self.log_weights.exp()

    @property
    def covariances(self) -> Tensor:
        """``(*b, K, D, D)``."""
        return self.scale_tril @ self.scale_tril.mT

    @property
    def precision_cholesky(self) -> Tensor:
        """``(*b, K, D, D)`` upper ``P_k = L_k^{-T}``, with ``Sigma_k^{-1} = P_k P_k^T`` (sklearn's convention)."""
        return _precision_cholesky(self.scale_tril)

    def __getitem__(self, index: int | slice | Tensor | tuple) -> MixtureParams:
        """Index the batch dimensions, e.g. ``params[t]`` is the mixture at time slice t."""
        if not isinstance(index, tuple):
            index = (index,)
        if len(index) > len(self.batch_shape):
            raise ShapeError(f"index {index} has more entries than batch shape {tuple(self.batch_shape)}")
        return MixtureParams(self.log_weights[index], self.means[index], self.scale_tril[index])

    def to(self, *args, **kwargs) -> MixtureParams:
        """Move or cast every tensor, with the arguments of :meth:`torch.Tensor.to`."""
        return MixtureParams(
            self.log_weights.to(*args, **kwargs),
            self.means.to(*args, **kwargs),
            self.scale_tril.to(*args, **kwargs),
        )

    def detach(self) -> MixtureParams:
        return MixtureParams(self.log_weights.detach(), self.means.detach(), self.scale_tril.detach())

    def to_distribution(self) -> MixtureSameFamily:
        """The same mixture as a ``torch.distributions.MixtureSameFamily`` (batch shape ``b``, event ``D``)."""
        return MixtureSameFamily(
            Categorical(logits=self.log_weights), MultivariateNormal(self.means, scale_tril=self.scale_tril)
        )

    # ------------------------------------------------------------------ densities
    def _points(self, x: Tensor | object, name: str = "x") -> Tensor:
        x = torch.as_tensor(x, device=self.means.device)
        if not x.is_floating_point() or x.dtype != self.means.dtype:
            x = x.to(self.means.dtype)
        if x.ndim == 0 or x.shape[-1] != self.dim:
            raise ShapeError(f"{name} must be (..., {self.dim}), got shape {tuple(x.shape)}")
        try:
            torch.broadcast_shapes(x.shape[:-1], self.batch_shape)
        except RuntimeError:
            raise ShapeError(
                f"{name} of shape {tuple(x.shape)} does not broadcast with batch shape "
                f"{tuple(self.batch_shape)}; points are (..., *batch_shape, {self.dim})"
            ) from None
        return x

    def component_log_prob(self, x: Tensor) -> Tensor:
        """log pi_k + log N(x | mu_k, Sigma_k) for every component.

        Args:
            x: ``(..., *b, D)``.

        Returns:
            ``(..., *b, K)``.
        """
        x = self._points(x)
        return self.log_weights + _gaussian_log_prob(x, self.means, self.scale_tril)

    def log_prob(self, x: Tensor) -> Tensor:
        """log p(x), eq. 4, by logsumexp over the components.

        Args:
            x: ``(..., *b, D)``.

        Returns:
            ``(..., *b)``.
        """
        return torch.logsumexp(self.component_log_prob(x), dim=-1)

    def log_responsibilities(self, x: Tensor) -> Tensor:
        """log p(k | x): ``(..., *b, K)``."""
        return torch.log_softmax(self.component_log_prob(x), dim=-1)

    def sample(self, n: int, generator: torch.Generator | None = None) -> Tensor:
        """Draw ``n`` samples from every mixture of the batch: ``(n, *b, D)``."""
        if n < 0:
            raise ShapeError(f"number of samples must be >= 0, got {n}")
        b = self.batch_shape
        flat_w = self.weights.detach().reshape(-1, self.n_components)
        idx = torch.multinomial(flat_w, n, replacement=True, generator=generator).T  # (n, prod b)
        idx = idx.reshape((n, *b))
        mu = self.means.unsqueeze(0).expand((n, *self.means.shape))
        L = self.scale_tril.unsqueeze(0).expand((n, *self.scale_tril.shape))
        gather = idx[..., None, None]
        mu_k = torch.take_along_dim(mu, gather.expand((n, *b, 1, self.dim)), dim=-2).squeeze(-2)
        L_k = torch.take_along_dim(L, gather[..., None].expand((n, *b, 1, self.dim, self.dim)), dim=-3)
        z = torch.randn(
            (n, *b, self.dim, 1), dtype=self.means.dtype, device=self.means.device, generator=generator
        )
        return mu_k + (L_k.squeeze(-3) @ z).squeeze(-1)

    # ------------------------------------------------------------------ marginal and conditional
    def marginal(self, dims: Sequence[int] | Tensor) -> MixtureParams:
        """The mixture of the dimensions ``dims`` (others integrated out); weights are unchanged."""
        dims = _dims(dims, self.dim, "dims")
        rows = self.scale_tril[..., dims, :]
        return MixtureParams(self.log_weights, self.means[..., dims], tril_from_factor(rows))

    def condition(
        self, dims_in: Sequence[int] | Tensor, x_in: Tensor, dims_out: Sequence[int] | Tensor | None = None
    ) -> MixtureParams:
        """The conditional mixture p(x_out | x_in), the core of Gaussian mixture regression.

        Per component, with a = ``dims_in`` and b = ``dims_out``:
        mu_k,b|a = mu_k,b + S_k,ba S_k,aa^-1 (x_a - mu_k,a),  S_k,b|a = S_k,bb - S_k,ba S_k,aa^-1 S_k,ab,
        and weights h_k(x_a) ∝ pi_k N(x_a | mu_k,a, S_k,aa) from the marginal of the inputs.

        Args:
            dims_in: the conditioning dimensions a.
            x_in: ``(..., *b, |a|)`` the values of those dimensions.
            dims_out: the output dimensions (default: all the others); any dimension in neither is
                integrated out.

        Returns:
            A mixture with batch shape ``broadcast(x_in.shape[:-1], b)`` over the ``dims_out`` space.
        """
        a = _dims(dims_in, self.dim, "dims_in")
        out = (
            [d for d in range(self.dim) if d not in a]
            if dims_out is None
            else _dims(dims_out, self.dim, "dims_out")
        )
        if not out:
            raise ShapeError(f"dims_in {a} covers every dimension; nothing is left to condition")
        both = sorted(set(a) & set(out))
        if both:
            raise ShapeError(f"dims_in {a} and dims_out {out} share dimensions {both}")
        x_in = torch.as_tensor(x_in, device=self.means.device).to(self.means.dtype)
        if x_in.ndim == 0 or x_in.shape[-1] != len(a):
            raise ShapeError(f"x_in must be (..., {len(a)}) for dims_in {a}, got shape {tuple(x_in.shape)}")
        # Cholesky factor of the covariance permuted to [a, out]: its blocks are the marginal factor of
        # a, the regression term, and the conditional factor of out, with no subtraction.
        na = len(a)
        L = tril_from_factor(self.scale_tril[..., a + out, :])
        L_aa, L_ba, L_bb = L[..., :na, :na], L[..., na:, :na], L[..., na:, na:]
        diff = x_in.unsqueeze(-2) - self.means[..., a]  # (..., *b, K, |a|)
        z = (diff.unsqueeze(-2) @ _precision_cholesky(L_aa)).squeeze(-2)  # L_aa^-1 (x_a - mu_a)
        log_n = -0.5 * (na * _LOG_2PI + z.square().sum(-1)) - _half_log_det(L_aa)
        log_h = torch.log_softmax(self.log_weights + log_n, dim=-1)
        means = self.means[..., out] + (L_ba @ z.unsqueeze(-1)).squeeze(-1)
        return MixtureParams(log_h, means, L_bb.expand(means.shape + means.shape[-1:]))

    def regress(
        self, x_in: Tensor, dims_in: Sequence[int] | Tensor, dims_out: Sequence[int] | Tensor | None = None
    ) -> Regression:
        """Gaussian mixture regression: mean and covariance of p(x_out | x_in), plus that mixture.

        Args:
            x_in: ``(..., *b, |a|)``.
            dims_in: the conditioning dimensions a.
            dims_out: output dimensions (default: all the others).

        Returns:
            ``Regression(mean (..., D_out), covariance (..., D_out, D_out), mixture)``.
        """
        cond = self.condition(dims_in, x_in, dims_out)
        h = cond.weights.unsqueeze(-1)
        mean = (h * cond.means).sum(-2)
        centred = cond.means - mean.unsqueeze(-2)
        spread = centred.unsqueeze(-1) * centred.unsqueeze(-2)
        cov = (h.unsqueeze(-1) * (cond.covariances + spread)).sum(-3)
        return Regression(mean, cov, cond)

    # ------------------------------------------------------------------ rigid transform and product
    def transformed(self, R: Tensor, p: Tensor) -> MixtureParams:
        """Move a 9-D pose mixture (eta = [pos; R[:,0]; R[:,1]]) by the rigid transform (R, p), eq. 5-7.

        mu'_k = Omega mu_k + P and Sigma'_k = Omega Sigma_k Omega^T, with Omega = blockdiag(R, R, R)
        and P = [p; 0; 0]; then p'(Omega eta + P) = p(eta).

        Args:
            R: ``(*c, 3, 3)`` rotation matrices (the object's orientation in the new frame).
            p: ``(*c, 3)`` positions of the object frame in the new frame.

        Returns:
            A mixture with batch shape ``broadcast(b, c)``.

        Raises:
            ShapeError: the mixture is not 9-D, or R / p have the wrong shapes.
            DataError: R is not orthonormal (max |R^T R - I| > 1e-4), is a reflection, or not finite.
        """
        if self.dim != 9:
            raise ShapeError(
                f"transformed needs a 9-D pose mixture [pos; R[:,0]; R[:,1]], this one is {self.dim}-D"
            )
        dtype, device = self.means.dtype, self.means.device
        R = torch.as_tensor(R, device=device).to(dtype)
        p = torch.as_tensor(p, device=device).to(dtype)
        if R.ndim < 2 or R.shape[-2:] != (3, 3):
            raise ShapeError(f"R must be (..., 3, 3), got shape {tuple(R.shape)}")
        if p.ndim < 1 or p.shape[-1] != 3 or p.shape[:-1] != R.shape[:-2]:
            raise ShapeError(
                f"p must be (..., 3) with the batch shape of R {tuple(R.shape[:-2])}, got {tuple(p.shape)}"
            )
        check_rotation(R)
        m = self.means.unflatten(-1, (3, 3))  # (*b, K, block, 3)
        m = (m @ R.mT.unsqueeze(-3)).flatten(-2)  # each 3-block v -> R v
        offset = torch.cat([p, torch.zeros_like(p), torch.zeros_like(p)], dim=-1)
        means = m + offset.unsqueeze(-2)
        rows = self.scale_tril.unflatten(-2, (3, 3))  # (*b, K, block, 3, D)
        factor = (R[..., None, None, :, :] @ rows).flatten(-3, -2)  # Omega L_k
        log_weights = self.log_weights.expand(means.shape[:-1])
        return MixtureParams(log_weights, means, tril_from_factor(factor))

    def product(self, other: MixtureParams) -> Product:
        """The product density p_1(x) p_2(x) as a K x L mixture, eq. 8-10.

        For each pair (k, l), with S = Sigma_k + Sigma_l:
        Sigma_j = (Sigma_k^-1 + Sigma_l^-1)^-1 = Sigma_k S^-1 Sigma_l,
        mu_j = Sigma_l S^-1 mu_k + Sigma_k S^-1 mu_l,
        pi_j ∝ pi_k pi_l N(mu_k | mu_l, S). Component j = k * L + l (self's index major).
        The forms with S^-1 avoid inverting near-singular covariances and any subtraction.

        Args:
            other: a mixture of the same dimension; batch shapes broadcast.

        Returns:
            ``Product(mixture, log_normalizer)`` with normalized weights and
            ``log p_1(x) + log p_2(x) = log_normalizer + mixture.log_prob(x)``.
        """
        if not isinstance(other, MixtureParams):
            raise TypeError(f"product needs a MixtureParams, got {type(other).__name__}")
        if other.dim != self.dim:
            raise ShapeError(f"product of a {self.dim}-D and a {other.dim}-D mixture; dimensions must match")
        try:
            batch = torch.broadcast_shapes(self.batch_shape, other.batch_shape)
        except RuntimeError:
            raise ShapeError(
                f"batch shapes {tuple(self.batch_shape)} and {tuple(other.batch_shape)} do not broadcast"
            ) from None
        other = other.to(dtype=self.means.dtype, device=self.means.device)
        K, L_, D = self.n_components, other.n_components, self.dim
        cov_k = self.covariances.unsqueeze(-3)  # (*b, K, 1, D, D)
        cov_l = other.covariances.unsqueeze(-4)  # (*b, 1, L, D, D)
        mu_k = self.means.unsqueeze(-2)  # (*b, K, 1, D)
        mu_l = other.means.unsqueeze(-3)  # (*b, 1, L, D)
        S = cov_k + cov_l
        S_chol, info = torch.linalg.cholesky_ex(S)
        if (info != 0).any():
            raise DataError(
                "Sigma_k + Sigma_l is not positive definite for some pair; covariances are invalid"
            )
        a = torch.cholesky_solve(cov_k.expand_as(S), S_chol)  # S^-1 Sigma_k
        b = torch.cholesky_solve(cov_l.expand_as(S), S_chol)  # S^-1 Sigma_l
        cov = a.mT @ cov_l  # Sigma_k S^-1 Sigma_l
        cov = 0.5 * (cov + cov.mT)
        means = (b.mT @ mu_k.unsqueeze(-1) + a.mT @ mu_l.unsqueeze(-1)).squeeze(-1)
        log_n = _gaussian_log_prob(mu_k, mu_l, S_chol, paired=True)  # log N(mu_k | mu_l, S)
        log_w = self.log_weights.unsqueeze(-1) + other.log_weights.unsqueeze(-2) + log_n  # (*b, K, L)
        log_w = log_w.expand((*batch, K, L_)).reshape((*batch, K * L_))
        log_z = torch.logsumexp(log_w, dim=-1)
        chol, info = torch.linalg.cholesky_ex(cov)
        if (info != 0).any():
            raise DataError(
                "a product covariance is not positive definite; the factors are too ill-conditioned"
            )
        mixture = MixtureParams(
            log_w - log_z.unsqueeze(-1),
            means.expand((*batch, K, L_, D)).reshape((*batch, K * L_, D)),
            chol.expand((*batch, K, L_, D, D)).reshape((*batch, K * L_, D, D)),
        )
        return Product(mixture, log_z)


def _gaussian_log_prob(x: Tensor, means: Tensor, scale_tril: Tensor, paired: bool = False) -> Tensor:
    """log N(x | mu_k, L_k L_k^T).

    With ``paired=False``: x ``(..., *b, D)`` against means ``(*b, K, D)`` gives ``(..., *b, K)``.
    With ``paired=True``: x, means and scale_tril broadcast elementwise, giving their broadcast shape.
    """
    D = means.shape[-1]
    P = _precision_cholesky(scale_tril)
    if not paired and means.ndim == 2:
        # One mixture: whiten all points against all components with a single (N, D) x (D, K*D) GEMM,
        # as sklearn does; a broadcast difference would materialize (N, K, D, D) work.
        K = means.shape[0]
        flat = x.reshape(-1, D)
        z = flat @ P.permute(1, 0, 2).reshape(D, K * D) - (means.unsqueeze(-2) @ P).reshape(K * D)
        z = z.reshape((*x.shape[:-1], K, D))
    else:
        diff = (x - means) if paired else (x.unsqueeze(-2) - means)
        z = (diff.unsqueeze(-2) @ P).squeeze(-2)
    return -0.5 * (D * _LOG_2PI + z.square().sum(-1)) - _half_log_det(scale_tril)


def check_rotation(R: Tensor, tol: float = ORTHONORMAL_TOL) -> None:
    """Raise :class:`DataError` unless every ``R: (..., 3, 3)`` is a finite proper rotation."""
    if not torch.isfinite(R).all():
        raise DataError("R contains NaN or infinite values")
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    err = (R.mT @ R - eye).abs().amax(dim=(-2, -1))
    if (err > tol).any():
        worst = float(err.max())
        raise DataError(
            f"R is not orthonormal: max |R^T R - I| = {worst:.3g} > {tol:g}; re-orthonormalize it "
            "(e.g. Gram-Schmidt on its first two columns)"
        )
    if (torch.linalg.det(R) < 0).any():
        raise DataError("R is a reflection (det R = -1); a pose needs a proper rotation with det R = +1")
