"""Gaussian mixture regression whose every local regression passes through the origin.

Both SEDS and the CDS inference model are a GMM over ``[input; output]`` used through GMR,
with each component's regression offset ``b_k = mu_k^out - A_k mu_k^in`` fixed at zero. Fixing it
by construction (the output means are *derived* as ``A_k mu_k^in``) rather than by a constraint
leaves only the stability constraint of SEDS to the augmented Lagrangian.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import nn

from torchcatch.exceptions import NotFittedError, ShapeError

__all__ = ["ZeroBiasGMR"]

_DIAG_FLOOR = 1e-4  # smallest Cholesky diagonal in normalized units: keeps likelihood fits from collapsing


class ZeroBiasGMR(nn.Module):
    """GMR with zero offsets: ``y = sum_k h_k(x) A_k (x - x0)``.

    The joint model is ``p(x, y) = sum_k pi_k N([x - x0; y]; [mu_k; A_k mu_k], Sigma_k)`` with
    ``A_k = Sigma_k^{yx} (Sigma_k^{xx})^{-1}`` and ``h_k(x)`` the posterior of component ``k`` given
    ``x`` alone. Every term vanishes at ``x = x0``, which is what eq. (14) of the paper asks of the CDS
    inference model and what SEDS (Khansari-Zadeh and Billard 2011) asks of ``b_k``.

    Parameters live in normalized coordinates ``z = (x - x0) / s_in`` and ``w = y / s_out`` with scalar
    scales, so a sign-definiteness property of ``A_k`` holds equally in physical units. They are
    stored raw: priors as logits, covariances as a Cholesky factor with a log-diagonal.

    Args:
        n_components: number of Gaussians K.
        d_in: input dimension (0 defers allocation to the first fit or load).
        d_out: output dimension.
    """

    def __init__(self, n_components: int, d_in: int = 0, d_out: int = 0) -> None:
        super().__init__()
        if isinstance(n_components, bool) or not isinstance(n_components, int) or n_components < 1:
            raise ValueError(f"n_components must be a positive int, got {n_components!r}")
        self.n_components = n_components
        self.register_buffer("origin", torch.zeros(d_in, dtype=torch.float64))
        self.register_buffer("in_scale", torch.ones((), dtype=torch.float64))
        self.register_buffer("out_scale", torch.ones((), dtype=torch.float64))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))
        self._allocate(d_in, d_out)

    def _allocate(self, d_in: int, d_out: int) -> None:
        k, dim = self.n_components, d_in + d_out
        self.d_in, self.d_out = d_in, d_out
        dev = self.in_scale.device
        self.logits = nn.Parameter(torch.zeros(k, dtype=torch.float64, device=dev))
        self.mu_in = nn.Parameter(torch.zeros(k, d_in, dtype=torch.float64, device=dev))
        self.chol_raw = nn.Parameter(torch.zeros(k, dim, dim, dtype=torch.float64, device=dev))
        self.origin = torch.zeros(d_in, dtype=torch.float64, device=dev)

    # ------------------------------------------------------------------ derived parameters
    def cholesky(self) -> torch.Tensor:
        """Cholesky factors of the normalized joint covariances, (K, D, D)."""
        raw = self.chol_raw
        diag = torch.exp(torch.diagonal(raw, dim1=-2, dim2=-1)) + _DIAG_FLOOR
        return torch.tril(raw, -1) + torch.diag_embed(diag)

    def _gains(self, chol: torch.Tensor) -> torch.Tensor:
        # Sigma^{yx} (Sigma^{xx})^{-1} = L21 L11^T (L11 L11^T)^{-1} = L21 L11^{-1}.
        l11, l21 = chol[:, : self.d_in, : self.d_in], chol[:, self.d_in :, : self.d_in]
        return torch.linalg.solve_triangular(l11, l21, upper=False, left=False)

    def gains_normalized(self) -> torch.Tensor:
        """``A_k`` in normalized coordinates, (K, d_out, d_in)."""
        return self._gains(self.cholesky())

    @property
    def priors(self) -> torch.Tensor:
        """Mixture weights pi_k, (K,)."""
        return torch.softmax(self.logits, dim=0)

    @property
    def gains(self) -> torch.Tensor:
        """``A_k`` in physical units, (K, d_out, d_in)."""
        return self.gains_normalized() * (self.out_scale / self.in_scale)

    @property
    def means(self) -> torch.Tensor:
        """Joint means ``[mu_k^in; mu_k^out]`` in physical units, (K, d_in + d_out)."""
        mu_out = torch.einsum("koi,ki->ko", self.gains_normalized(), self.mu_in)
        return torch.cat([self.origin + self.in_scale * self.mu_in, self.out_scale * mu_out], dim=-1)

    @property
    def covariances(self) -> torch.Tensor:
        """Joint covariances in physical units, (K, D, D)."""
        chol = self.cholesky()
        scale = torch.cat([self.in_scale.expand(self.d_in), self.out_scale.expand(self.d_out)]).to(chol.dtype)
        cov = chol @ chol.transpose(-1, -2)
        return cov * scale[:, None] * scale[None, :]

    # ------------------------------------------------------------------ evaluation
    def _log_weights(self, z: torch.Tensor, chol: torch.Tensor) -> torch.Tensor:
        """log pi_k + log N(z; mu_k, Sigma_k^{xx}) for z (B, d_in) -> (B, K)."""
        l11 = chol[:, : self.d_in, : self.d_in]
        diff = (z[:, None, :] - self.mu_in[None]).transpose(0, 1)  # (K, B, d_in)
        sol = torch.linalg.solve_triangular(l11, diff.transpose(1, 2), upper=False)  # (K, d_in, B)
        log_det = torch.log(torch.diagonal(l11, dim1=-2, dim2=-1)).sum(-1)
        log_pdf = -0.5 * sol.pow(2).sum(1) - log_det[:, None] - 0.5 * self.d_in * math.log(2 * math.pi)
        return log_pdf.T + torch.log_softmax(self.logits, dim=0)[None]

    def _predict_normalized(self, z: torch.Tensor) -> torch.Tensor:
        chol = self.cholesky()
        h = torch.softmax(self._log_weights(z, chol), dim=-1)  # (B, K)
        return torch.einsum("bk,koi,bi->bo", h, self._gains(chol), z)

    def _mean_log_likelihood(self, z: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """Mean joint log-likelihood of normalized samples (z (N, d_in), w (N, d_out))."""
        chol = self.cholesky()
        gains = self._gains(chol)
        mean = torch.cat([self.mu_in, torch.einsum("koi,ki->ko", gains, self.mu_in)], dim=-1)  # (K, D)
        diff = (torch.cat([z, w], dim=-1)[:, None, :] - mean[None]).transpose(0, 1)  # (K, N, D)
        sol = torch.linalg.solve_triangular(chol, diff.transpose(1, 2), upper=False)
        log_det = torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
        dim = self.d_in + self.d_out
        log_pdf = -0.5 * sol.pow(2).sum(1) - log_det[:, None] - 0.5 * dim * math.log(2 * math.pi)
        joint = log_pdf.T + torch.log_softmax(self.logits, dim=0)[None]
        return torch.logsumexp(joint, dim=-1).mean()

    def _check_input(self, x: torch.Tensor, name: str = "x") -> torch.Tensor:
        if not bool(self.fitted):
            raise NotFittedError(f"{type(self).__name__} is used before fit() or load()")
        x = torch.as_tensor(x)
        if x.ndim < 1 or x.shape[-1] != self.d_in:
            raise ShapeError(f"{name}: expected shape (..., {self.d_in}), got {tuple(x.shape)}")
        return x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """GMR output ``E[y | x]``.

        Args:
            x: (..., d_in) inputs in physical units; any float dtype, differentiable.

        Returns:
            (..., d_out) outputs in physical units, in the dtype of ``x``.
        """
        x = self._check_input(x)
        dtype = x.dtype if x.is_floating_point() else self.in_scale.dtype
        lead = x.shape[:-1]
        z = (x.reshape(-1, self.d_in).to(self.in_scale.dtype) - self.origin) / self.in_scale
        y = self._predict_normalized(z) * self.out_scale
        return y.reshape(*lead, self.d_out).to(dtype)

    # ------------------------------------------------------------------ initialization
    def _set_parameters(self, priors: torch.Tensor, mu_in: torch.Tensor, chol: torch.Tensor) -> None:
        """Set priors (K,), normalized input means (K, d_in) and joint Cholesky factors (K, D, D)."""
        diag = torch.diagonal(chol, dim1=-2, dim2=-1)
        raw = torch.tril(chol, -1) + torch.diag_embed(torch.log((diag - _DIAG_FLOOR).clamp_min(1e-8)))
        with torch.no_grad():
            self.logits.copy_(torch.log(priors.clamp_min(1e-12)))
            self.mu_in.copy_(mu_in)
            self.chol_raw.copy_(raw)

    def _set_from_gmm(self, priors: torch.Tensor, means: torch.Tensor, covs: torch.Tensor) -> None:
        """Load a normalized joint GMM; its output means are dropped (b_k = 0 by construction)."""
        self._set_parameters(priors, means[:, : self.d_in], torch.linalg.cholesky(covs))

    def _init_from_responsibilities(
        self,
        z: torch.Tensor,
        w: torch.Tensor,
        priors: torch.Tensor,
        resp: torch.Tensor,
        project: Callable[[torch.Tensor], torch.Tensor] | None = None,
        iters: int = 300,
    ) -> None:
        """A start with ``b_k = 0`` from the responsibilities (N, K) of a joint EM fit.

        Dropping the EM output means to get ``b_k = 0`` wrecks the regression, so each component's gain
        is refitted instead: a responsibility-weighted least-squares ``w ~ A_k z`` through the origin,
        optionally over a convex feasible set (``project`` is the Euclidean projection onto it) by
        accelerated projected gradient. This follows the idea of SEDS's own initialization, which
        refits every component alone under the constraints. The input part keeps the EM statistics and
        the conditional covariance is the weighted second moment of the residuals.
        """
        d_in = self.d_in
        eye_in = torch.eye(d_in, dtype=z.dtype, device=z.device)
        eye_out = torch.eye(self.d_out, dtype=z.dtype, device=z.device)
        nk = resp.sum(0).clamp_min(1e-8)
        mu = (resp.T @ z) / nk[:, None]
        diff = z[None] - mu[:, None]
        sxx = torch.einsum("nk,kni,knj->kij", resp, diff, diff) / nk[:, None, None] + 1e-6 * eye_in
        zz = torch.einsum("nk,ni,nj->kij", resp, z, z) / nk[:, None, None]  # (K, d_in, d_in)
        wz = torch.einsum("nk,ni,nj->kij", resp, w, z) / nk[:, None, None]  # (K, d_out, d_in)
        a = torch.linalg.solve(zz + 1e-9 * eye_in, wz.transpose(-1, -2)).transpose(-1, -2)
        if project is not None:
            a = project(a)
            step = 1.0 / torch.linalg.eigvalsh(zz)[:, -1].clamp_min(1e-12)  # 1 / Lipschitz constant
            y, t = a.clone(), 1.0
            for _ in range(iters):  # FISTA on 0.5 E||w - A z||^2
                a_next = project(y - step[:, None, None] * (y @ zz - wz))
                t_next = 0.5 * (1 + (1 + 4 * t * t) ** 0.5)
                y = a_next + ((t - 1) / t_next) * (a_next - a)
                a, t = a_next, t_next
        res = w[None] - torch.einsum("kij,nj->kni", a, z)
        cond = torch.einsum("nk,kni,knj->kij", resp, res, res) / nk[:, None, None] + 1e-6 * eye_out
        l11 = torch.linalg.cholesky(sxx)
        chol = torch.zeros(
            self.n_components, d_in + self.d_out, d_in + self.d_out, dtype=z.dtype, device=z.device
        )
        chol[:, :d_in, :d_in] = l11
        chol[:, d_in:, :d_in] = a @ l11
        chol[:, d_in:, d_in:] = torch.linalg.cholesky(cond)
        self._set_parameters(priors, mu, chol)
