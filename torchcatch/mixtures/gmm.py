"""GaussianMixture: a differentiable full-covariance Gaussian mixture, fitted by EM in log space.

The graspable-space and reachable-space models of the paper (section II-B, eq. 4) are both such
mixtures over 9-D pose vectors eta = [pos; R[:,0]; R[:,1]]. This module stores one mixture as
constrained-by-construction parameters (weights as logits, covariances as raw Cholesky factors),
fits it by EM, and exposes the closed-form operations of :mod:`torchcatch.mixtures.params`
(marginal, conditional / GMR, rigid transform eq. 5-7, product eq. 8-10) on it.

EM is written for the reachable space's size (200,000 samples x 9-D, K = 22). One pass over the data
per iteration does both steps: each chunk of rows is expanded into quadratic features
f(x) = [1, x, vec(x x^T)], so that the Mahalanobis terms of all K components are one GEMM
(f(x) . [mu^T Lambda mu, -2 Lambda mu, vec(Lambda)]) and the sufficient statistics of the M-step
(N_k, sum r x, sum r x x^T) are a second GEMM, resp^T f(x). Memory is a few chunk-sized buffers.
EM always computes in float64 (the data are centred on their mean first so the expansion loses no
precision); the fitted parameters are then stored in the module's dtype.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torch.distributions import MixtureSameFamily

from torchcatch.exceptions import (
    ConfigError,
    ConvergenceError,
    DataError,
    NotFittedError,
    ShapeError,
    unknown,
)
from torchcatch.io import load_model, save_model
from torchcatch.mixtures.kmeans import kmeans_plusplus, lloyd
from torchcatch.mixtures.params import MixtureParams, Regression

__all__ = ["GaussianMixture", "Init", "EMState", "EMStepInfo", "FitInfo"]

_LOG_2PI = math.log(2.0 * math.pi)
_DTYPES = {"float32": torch.float32, "float64": torch.float64}
# Rows per chunk are chosen so one chunk's buffers stay around 32 MB in float64.
_CHUNK_BYTES = 1 << 25


class Init(str, enum.Enum):
    """How EM starts: ``"kmeans++"`` (seeded k-means++ plus Lloyd iterations) or ``"current"``
    (the parameters the module holds, e.g. from :meth:`GaussianMixture.from_parameters`)."""

    KMEANS_PP = "kmeans++"
    CURRENT = "current"

    @classmethod
    def resolve(cls, value: str | Init) -> Init:
        try:
            return cls(value)
        except ValueError:
            raise unknown("init", value, [m.value for m in cls]) from None


@dataclasses.dataclass
class EMState:
    """The running state of EM between :meth:`GaussianMixture.em_step` calls.

    Attributes:
        shift: ``(D,)`` float64 mean of the training data; EM works on ``X - shift``.
        n_samples: rows of the training data.
        init: how the parameters were initialized.
        iteration: EM iterations done.
        mean_log_likelihood: the last one computed (``-inf`` before the first step).
        converged: whether the last change was below ``tol``.
    """

    shift: Tensor
    n_samples: int
    init: str
    iteration: int = 0
    mean_log_likelihood: float = -math.inf
    converged: bool = False


@dataclasses.dataclass(frozen=True)
class EMStepInfo:
    """What one EM iteration reports.

    ``mean_log_likelihood`` is the mean log-likelihood of the data under the parameters this step
    started from (the E-step), as sklearn's ``lower_bound_``; ``change`` is its difference from the
    previous step's; ``converged`` is ``|change| < tol``.
    """

    iteration: int
    mean_log_likelihood: float
    change: float
    converged: bool


@dataclasses.dataclass(frozen=True)
class FitInfo:
    """The result of :meth:`GaussianMixture.fit`.

    Attributes:
        converged: ``|change| < tol`` was reached within ``max_iter`` iterations.
        n_iter: EM iterations run.
        mean_log_likelihood: the last E-step's mean log-likelihood.
        change: its change over the iteration before.
        history: mean log-likelihood of every iteration.
        init: how EM was initialized.
    """

    converged: bool
    n_iter: int
    mean_log_likelihood: float
    change: float
    history: list[float]
    init: str

    @property
    def status(self) -> str:
        return "converged" if self.converged else "max_iter"


class GaussianMixture(nn.Module):
    """Gaussian mixture with full covariances, the paper's eq. 4:

        P(x | M) = sum_{k=1}^{K} pi_k N(x | mu_k, Sigma_k).

    Parameters are stored unconstrained: ``weight_logits`` (pi = softmax), ``loc`` (mu) and
    ``raw_scale_tril`` (Sigma_k = L_k L_k^T with L_k the lower triangle of the raw factor and the
    exponential of its diagonal, as ``torch.distributions.transform_to(constraints.lower_cholesky)``),
    so every value of them is a valid mixture and gradients can move them freely.

    ``fit`` runs EM with ``reg_covar`` added to the diagonal of every covariance at every M-step:
    this is the documented regularization for singular covariances (a constant dimension, duplicated
    samples, data on a manifold like the 6 orientation coordinates of a pose); it bounds every
    variance from below by ``reg_covar`` and so keeps every likelihood finite.

    Args:
        n_components: K.
        dim: D; ``None`` takes it from the first data (``fit``, ``set_parameters`` or ``load_state_dict``).
        reg_covar: added to covariance diagonals in EM (>= 0).
        tol: EM stops when the mean log-likelihood changes by less than this.
        max_iter: most EM iterations.
        seed: seeds the k-means++ initialization.
        dtype: storage dtype of the parameters (``torch.float32`` or ``torch.float64``).
        kmeans_iter: Lloyd iterations after k-means++ seeding (0 keeps the seeds as centers).
        chunk_size: rows per chunk in EM and ``log_prob`` (default: about 32 MB of buffers).
        device: where the parameters live.
    """

    def __init__(
        self,
        n_components: int,
        dim: int | None = None,
        reg_covar: float = 1e-6,
        tol: float = 1e-3,
        max_iter: int = 100,
        seed: int = 0,
        dtype: torch.dtype = torch.float64,
        *,
        kmeans_iter: int = 10,
        chunk_size: int | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        _check_int("n_components", n_components, 1)
        if dim is not None:
            _check_int("dim", dim, 1)
        _check_int("max_iter", max_iter, 1)
        _check_int("kmeans_iter", kmeans_iter, 0)
        _check_int("seed", seed, None)
        if chunk_size is not None:
            _check_int("chunk_size", chunk_size, 1)
        for name, value in (("reg_covar", reg_covar), ("tol", tol)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < math.inf:
                raise ConfigError(f"{name} must be a finite number >= 0, got {value!r}")
        if dtype not in _DTYPES.values():
            raise ConfigError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        self.n_components = n_components
        self.dim = dim
        self.reg_covar = float(reg_covar)
        self.tol = float(tol)
        self.max_iter = max_iter
        self.seed = seed
        self.kmeans_iter = kmeans_iter
        self.chunk_size = chunk_size
        d = dim or 0
        kw = {"dtype": dtype, "device": device}
        self.weight_logits = nn.Parameter(torch.zeros(n_components, **kw))
        self.loc = nn.Parameter(torch.zeros(n_components, d, **kw))
        self.raw_scale_tril = nn.Parameter(torch.zeros(n_components, d, d, **kw))
        self.register_buffer("fitted", torch.tensor(False, device=device))
        self.register_buffer("log_threshold", torch.tensor(math.nan, **kw))
        self.register_buffer("threshold_quantile", torch.tensor(math.nan, **kw))
        self._em: EMState | None = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_parameters(
        cls,
        weights: Tensor | np.ndarray,
        means: Tensor | np.ndarray,
        covariances: Tensor | np.ndarray,
        **kwargs: Any,
    ) -> GaussianMixture:
        """A mixture with the given weights ``(K,)``, means ``(K, D)`` and covariances ``(K, D, D)``.

        ``kwargs`` are the constructor's other arguments (``reg_covar``, ``tol``, ``dtype``...). Fitting
        it with ``fit(X, init="current")`` starts EM from these parameters.
        """
        means_t = torch.as_tensor(means)
        if means_t.ndim != 2:
            raise ShapeError(f"means must be (K, D), got shape {tuple(means_t.shape)}")
        gmm = cls(n_components=means_t.shape[0], dim=means_t.shape[1], **kwargs)
        gmm.set_parameters(weights, means, covariances)
        return gmm

    @classmethod
    def from_params(cls, params: MixtureParams, **kwargs: Any) -> GaussianMixture:
        """A module holding one (unbatched) :class:`MixtureParams`; its values are copied."""
        if params.batch_shape != ():
            raise ShapeError(
                f"a GaussianMixture holds one mixture; got a batch of shape {tuple(params.batch_shape)} "
                "(index it first, e.g. params[t])"
            )
        kwargs.setdefault("dtype", params.means.dtype)
        kwargs.setdefault("device", params.means.device)
        gmm = cls(n_components=params.n_components, dim=params.dim, **kwargs)
        with torch.no_grad():
            gmm._set_cholesky(params.weights, params.means, params.scale_tril)
        return gmm

    def set_parameters(
        self, weights: Tensor | np.ndarray, means: Tensor | np.ndarray, covariances: Tensor | np.ndarray
    ) -> None:
        """Overwrite the parameters (``weights (K,)``, ``means (K, D)``, ``covariances (K, D, D)``).

        Raises:
            ShapeError: shapes do not match ``n_components`` / ``dim``.
            DataError: invalid weights or covariances (see :meth:`MixtureParams.from_covariances`).
        """
        w, m, c = (torch.as_tensor(t, dtype=torch.float64) for t in (weights, means, covariances))
        K = self.n_components
        D = self.dim if self.dim is not None else (m.shape[-1] if m.ndim == 2 else -1)
        if w.shape != (K,) or m.shape != (K, D) or c.shape != (K, D, D):
            raise ShapeError(
                f"expected weights ({K},), means ({K}, {D}), covariances ({K}, {D}, {D}); got "
                f"{tuple(w.shape)}, {tuple(m.shape)}, {tuple(c.shape)}"
            )
        params = MixtureParams.from_covariances(w, m, c)
        self._set_cholesky(params.weights, params.means, params.scale_tril)

    def _materialize(self, dim: int) -> None:
        kw = {"dtype": self.loc.dtype, "device": self.loc.device}
        self.dim = dim
        self.loc = nn.Parameter(torch.zeros(self.n_components, dim, **kw))
        self.raw_scale_tril = nn.Parameter(torch.zeros(self.n_components, dim, dim, **kw))

    def _set_cholesky(self, weights: Tensor, means: Tensor, scale_tril: Tensor) -> None:
        if self.dim is None:
            self._materialize(means.shape[-1])
        diag = torch.diagonal(scale_tril, dim1=-2, dim2=-1)
        raw = scale_tril.tril(-1) + torch.diag_embed(torch.log(diag))
        with torch.no_grad():
            self.weight_logits.copy_(torch.log(weights))
            self.loc.copy_(means)
            self.raw_scale_tril.copy_(raw)
            self.fitted.fill_(True)

    def _load_from_state_dict(
        self, state_dict: Mapping[str, Tensor], prefix: str, *args: Any, **kwargs: Any
    ) -> None:
        # A module built with dim=None takes its dimension from the state it loads.
        key = prefix + "loc"
        if self.dim is None and key in state_dict and state_dict[key].ndim == 2:
            self._materialize(state_dict[key].shape[1])
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # ------------------------------------------------------------------ derived parameters
    @property
    def dtype(self) -> torch.dtype:
        return self.loc.dtype

    @property
    def device(self) -> torch.device:
        return self.loc.device

    @property
    def is_fitted(self) -> bool:
        return bool(self.fitted)

    @property
    def log_weights(self) -> Tensor:
        """``(K,)`` log pi_k."""
        return torch.log_softmax(self.weight_logits, dim=-1)

    @property
    def weights(self) -> Tensor:
        """``(K,)`` pi_k, positive and summing to 1."""
        return torch.softmax(self.weight_logits, dim=-1)

    @property
    def means(self) -> Tensor:
        """``(K, D)`` mu_k."""
        return self.loc

    @property
    def scale_tril(self) -> Tensor:
        """``(K, D, D)`` lower Cholesky factors L_k of the covariances, positive diagonal."""
        raw = self.raw_scale_tril
        return raw.tril(-1) + torch.diag_embed(torch.exp(torch.diagonal(raw, dim1=-2, dim2=-1)))

    @property
    def covariances(self) -> Tensor:
        """``(K, D, D)`` Sigma_k = L_k L_k^T."""
        L = self.scale_tril
        return L @ L.mT

    @property
    def precision_cholesky(self) -> Tensor:
        """``(K, D, D)`` upper P_k = L_k^{-T} with Sigma_k^{-1} = P_k P_k^T (sklearn's ``precisions_cholesky_``)."""
        return self.to_params().precision_cholesky

    @property
    def precisions(self) -> Tensor:
        """``(K, D, D)`` Sigma_k^{-1}."""
        P = self.precision_cholesky
        return P @ P.mT

    @property
    def n_free_parameters(self) -> int:
        """Free parameters counted by BIC: (K - 1) + K D + K D (D + 1) / 2."""
        K, D = self.n_components, self._dim()
        return K - 1 + K * D + K * D * (D + 1) // 2

    def to_params(self) -> MixtureParams:
        """The mixture as a :class:`MixtureParams` (batch shape ``()``), differentiable in the parameters.

        Use it for batched operations, e.g. ``gmm.to_params().transformed(R_t, p_t)`` for T poses.
        """
        self._require_fitted()
        return MixtureParams(self.log_weights, self.loc, self.scale_tril)

    def to_distribution(self) -> MixtureSameFamily:
        """The same mixture as ``torch.distributions.MixtureSameFamily``."""
        return self.to_params().to_distribution()

    # ------------------------------------------------------------------ validation helpers
    def _require_fitted(self) -> None:
        if not bool(self.fitted):
            raise NotFittedError(
                "GaussianMixture has no parameters yet; call fit(X), set_parameters(...), "
                "GaussianMixture.from_parameters(...) or GaussianMixture.load(path) first"
            )

    def _dim(self) -> int:
        if self.dim is None:
            raise NotFittedError("GaussianMixture(dim=None) has no dimension until it is fitted or loaded")
        return self.dim

    def _chunk_rows(self, width: int) -> int:
        if self.chunk_size is not None:
            return self.chunk_size
        return max(1024, _CHUNK_BYTES // (8 * max(1, width)))

    def _points(self, X: Tensor | np.ndarray, name: str = "X", dtype: torch.dtype | None = None) -> Tensor:
        """``X`` as a tensor ``(..., D)`` of ``dtype`` on the module's device, checked finite."""
        dtype = dtype or self.dtype
        x = torch.as_tensor(X, device=self.device)
        if x.dtype != dtype:
            x = x.to(dtype)
        D = self.dim
        if x.ndim == 0 or (D is not None and x.shape[-1] != D):
            raise ShapeError(
                f"{name} must be (..., {D if D is not None else 'D'}), got shape {tuple(x.shape)}"
            )
        bad = ~torch.isfinite(x.detach())
        if bad.any():
            rows = torch.nonzero(bad.reshape(-1, x.shape[-1]).any(-1)).reshape(-1)
            raise DataError(
                f"{name} has {int(bad.sum())} NaN or infinite values in {rows.numel()} rows "
                f"(first rows {rows[:5].tolist()}); remove or impute them"
            )
        return x

    def _fit_data(self, X: Tensor | np.ndarray) -> Tensor:
        x = self._points(X, dtype=torch.float64)
        if x.ndim != 2:
            raise ShapeError(f"X must be (N, D) to fit, got shape {tuple(x.shape)}")
        if x.shape[0] < self.n_components:
            raise DataError(
                f"X has {x.shape[0]} samples, fewer than n_components={self.n_components}; "
                "EM needs at least one sample per component"
            )
        return x.detach()

    # ------------------------------------------------------------------ EM
    def init_em(self, X: Tensor | np.ndarray, init: str | Init = Init.KMEANS_PP) -> EMState:
        """Initialize the parameters for EM on ``X: (N, D)`` and return the EM state.

        Args:
            X: training samples (numpy array or tensor), N >= K, all finite.
            init: ``"kmeans++"`` (seeded by ``seed``) or ``"current"`` (start from the present parameters).

        Raises:
            ShapeError, DataError: bad X; NotFittedError: ``init="current"`` without parameters.
        """
        how = Init.resolve(init)
        x = self._fit_data(X)
        if self.dim is None:
            self._materialize(x.shape[1])
        if how is Init.CURRENT:
            self._require_fitted()
        shift = x.mean(0)
        if how is Init.KMEANS_PP:
            self._kmeans_init(x, shift)
        self._em = EMState(shift=shift, n_samples=x.shape[0], init=how.value)
        return self._em

    def em_step(self, X: Tensor | np.ndarray) -> EMStepInfo:
        """One EM iteration on ``X: (N, D)`` (E-step and M-step in one pass), after :meth:`init_em`.

        Raises:
            NotFittedError: :meth:`init_em` was not called.
            ConvergenceError: a covariance lost positive definiteness (only possible with ``reg_covar = 0``
                and degenerate data).
        """
        state = self._em
        if state is None:
            raise NotFittedError("call init_em(X) before em_step(X)")
        x = self._fit_data(X)
        mean_ll, stats = self._e_pass(x, state.shift)
        weights, means, covs = self._params_from_stats(stats, state.shift)
        self._set_cholesky(weights, means, self._cholesky(covs))
        change = mean_ll - state.mean_log_likelihood
        state.iteration += 1
        state.mean_log_likelihood = mean_ll
        state.converged = abs(change) < self.tol
        return EMStepInfo(state.iteration, mean_ll, change, state.converged)

    def fit(self, X: Tensor | np.ndarray, init: str | Init = Init.KMEANS_PP) -> FitInfo:
        """Fit by EM: :meth:`init_em`, then :meth:`em_step` until ``|change| < tol`` or ``max_iter``.

        Args:
            X: ``(N, D)`` training samples, numpy array or tensor.
            init: ``"kmeans++"`` or ``"current"``.

        Returns:
            :class:`FitInfo`; ``status`` is ``"max_iter"`` when the tolerance was not reached.
        """
        x = self._fit_data(X)
        state = self.init_em(x, init)
        history = []
        info = None
        for _ in range(self.max_iter):
            info = self.em_step(x)
            history.append(info.mean_log_likelihood)
            if info.converged:
                break
        return FitInfo(
            info.converged, info.iteration, info.mean_log_likelihood, info.change, history, state.init
        )

    def _e_pass(self, x: Tensor, shift: Tensor) -> tuple[float, Tensor]:
        """Mean log-likelihood of ``x`` and the sufficient statistics ``(K, 1 + D + D^2)``, in float64."""
        K, D = self.n_components, self._dim()
        with torch.no_grad():
            log_w = self.log_weights.to(torch.float64)
            m = self.loc.to(torch.float64) - shift
            L = self.scale_tril.to(torch.float64)
            eye = torch.eye(D, dtype=torch.float64, device=x.device)
            P = torch.linalg.solve_triangular(L, eye.expand_as(L), upper=False).mT
            lam = P @ P.mT
            lam_m = (lam @ m.unsqueeze(-1)).squeeze(-1)
            # log pi_k N(x | m_k, Lambda_k^-1) = const_k + f(x) . W[:, k], f(x) = [1, x, vec(x x^T)]
            W = torch.cat([(m * lam_m).sum(-1, keepdim=True), -2.0 * lam_m, lam.reshape(K, D * D)], dim=1)
            W = -0.5 * W
            const = log_w - 0.5 * D * _LOG_2PI - torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
            const = const.unsqueeze(1)
            width = 1 + D + D * D
            stats = torch.zeros(K, width, dtype=torch.float64, device=x.device)
            total = torch.zeros((), dtype=torch.float64, device=x.device)
            rows = self._chunk_rows(width + 2 * K)
            feats = torch.empty(min(rows, x.shape[0]), width, dtype=torch.float64, device=x.device)
            for chunk in x.split(rows):
                f = _features(chunk - shift, feats[: chunk.shape[0]])
                # (K, n) layout and a hand-written logsumexp that keeps its exponentials as the
                # responsibilities: one exp per entry instead of two, reduced over contiguous rows.
                resp = torch.addmm(const, W, f.T)
                top = resp.amax(0)
                resp.sub_(top).exp_()
                norm = resp.sum(0)
                total += (top + norm.log()).sum()
                stats.addmm_(resp.div_(norm), f)
        return float(total) / x.shape[0], stats

    def _params_from_stats(self, stats: Tensor, shift: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """M-step from ``stats = sum_n r_nk f(x_n - shift)``: weights, means and regularized covariances."""
        K, D = self.n_components, self._dim()
        # + 10 eps as sklearn, so that an empty component stays finite
        nk = stats[:, 0] + 10 * torch.finfo(torch.float64).eps
        m = stats[:, 1 : 1 + D] / nk.unsqueeze(1)
        cov = stats[:, 1 + D :].reshape(K, D, D) / nk[:, None, None] - m.unsqueeze(2) * m.unsqueeze(1)
        cov = 0.5 * (cov + cov.mT)
        cov.diagonal(dim1=-2, dim2=-1).add_(self.reg_covar)
        return nk / nk.sum(), m + shift, cov

    def _cholesky(self, covs: Tensor) -> Tensor:
        L, info = torch.linalg.cholesky_ex(covs)
        if (info != 0).any():
            bad = torch.nonzero(info).reshape(-1).tolist()
            raise ConvergenceError(
                f"covariances of components {bad} are not positive definite after the M-step "
                f"(degenerate data); increase reg_covar (now {self.reg_covar:g})"
            )
        return L

    def _kmeans_init(self, x: Tensor, shift: Tensor) -> None:
        K, D = self.n_components, self._dim()
        gen = torch.Generator(device=x.device).manual_seed(self.seed)
        xc = x - shift
        seeds = kmeans_plusplus(xc, K, gen)
        rows = self._chunk_rows(1 + D + D * D + K)
        centers, labels = lloyd(xc, xc[seeds], self.kmeans_iter, rows)
        width = 1 + D + D * D
        stats = torch.zeros(K, width, dtype=torch.float64, device=x.device)
        feats = torch.empty(min(rows, x.shape[0]), width, dtype=torch.float64, device=x.device)
        for chunk, lab in zip(xc.split(rows), labels.split(rows), strict=True):
            stats.index_add_(0, lab, _features(chunk, feats[: chunk.shape[0]]))
        weights, means, covs = self._params_from_stats(stats, torch.zeros_like(shift))
        empty = stats[:, 0] == 0  # only with duplicated samples: keep the seed, give it the data's spread
        if empty.any():
            means[empty] = centers[empty]
            spread = torch.diag(xc.var(0) + self.reg_covar)
            covs[empty] = spread
        self._set_cholesky(weights, means + shift, self._cholesky(covs))

    # ------------------------------------------------------------------ densities
    def log_prob(self, X: Tensor | np.ndarray) -> Tensor:
        """log P(x | M) (eq. 4), differentiable in X and in the parameters.

        Rows are evaluated in chunks; under ``torch.no_grad()`` memory stays at one chunk's buffers
        (with autograd on, every chunk's intermediates are kept for the backward pass).

        Args:
            X: ``(..., D)`` numpy array or tensor, finite.

        Returns:
            ``(...)`` in the module's dtype.
        """
        params = self.to_params()
        x = self._points(X)
        flat = x.reshape(-1, x.shape[-1])
        rows = self._chunk_rows(self.n_components * self._dim())
        if flat.shape[0] <= rows:
            out = params.log_prob(flat)
        else:
            out = torch.cat([params.log_prob(c) for c in flat.split(rows)])
        return out.reshape(x.shape[:-1])

    def forward(self, X: Tensor | np.ndarray) -> Tensor:
        """Same as :meth:`log_prob`."""
        return self.log_prob(X)

    def score(self, X: Tensor | np.ndarray) -> float:
        """Mean log-likelihood of ``X: (N, D)``."""
        with torch.no_grad():
            return float(self.log_prob(X).mean())

    def log_responsibilities(self, X: Tensor | np.ndarray) -> Tensor:
        """log p(k | x): ``(..., K)``, differentiable, computed in chunks of rows."""
        params = self.to_params()
        x = self._points(X)
        flat = x.reshape(-1, x.shape[-1])
        rows = self._chunk_rows(self.n_components * self._dim())
        out = torch.cat([params.log_responsibilities(c) for c in flat.split(rows)])
        return out.reshape((*x.shape[:-1], self.n_components))

    def predict_proba(self, X: Tensor | np.ndarray) -> Tensor:
        """Responsibilities p(k | x): ``(..., K)``, rows summing to 1."""
        return self.log_responsibilities(X).exp()

    def predict(self, X: Tensor | np.ndarray) -> Tensor:
        """Most responsible component: ``(...)`` int64."""
        with torch.no_grad():
            return self.log_responsibilities(X).argmax(-1)

    def sample(self, n: int, generator: torch.Generator | None = None) -> Tensor:
        """``n`` samples ``(n, D)``; ``generator=None`` uses torch's global generator."""
        with torch.no_grad():
            return self.to_params().sample(n, generator)

    def bic(self, X: Tensor | np.ndarray) -> float:
        """Bayesian information criterion on ``X: (N, D)``: -2 N score(X) + n_free_parameters log N (lower is better)."""
        x = self._points(X)
        if x.ndim != 2:
            raise ShapeError(f"X must be (N, D), got shape {tuple(x.shape)}")
        n = x.shape[0]
        return -2.0 * n * self.score(x) + self.n_free_parameters * math.log(n)

    # ------------------------------------------------------------------ likelihood threshold
    def threshold(self, X: Tensor | np.ndarray, quantile: float = 0.01) -> float:
        """The log-likelihood below which a fraction ``quantile`` of ``X`` lies (the paper's rho, in log).

        The sample at rank ``floor(quantile (N - 1))`` (0-based, ascending) is taken, so at least
        ``1 - quantile`` of X has a log-likelihood at or above the threshold (99% for the default).
        """
        if isinstance(quantile, bool) or not isinstance(quantile, (int, float)) or not 0 <= quantile < 1:
            raise ConfigError(f"quantile must be in [0, 1), got {quantile!r}")
        with torch.no_grad():
            ll = self.log_prob(X).reshape(-1)
        if ll.numel() == 0:
            raise DataError("X is empty; the threshold needs at least one sample")
        k = int(math.floor(quantile * (ll.numel() - 1))) + 1
        return float(torch.kthvalue(ll, k).values)

    def fit_threshold(self, X: Tensor | np.ndarray, quantile: float = 0.01) -> float:
        """Compute :meth:`threshold` on the training data and keep it (a buffer, saved with the model)."""
        value = self.threshold(X, quantile)
        self.log_threshold.fill_(value)
        self.threshold_quantile.fill_(quantile)
        return value

    def accepts(self, X: Tensor | np.ndarray) -> Tensor:
        """Whether each pose is in the modelled space: ``log_prob(X) >= log_threshold``, ``(...)`` bool."""
        if torch.isnan(self.log_threshold):
            raise NotFittedError("no likelihood threshold yet; call fit_threshold(X, quantile) first")
        with torch.no_grad():
            return self.log_prob(X) >= self.log_threshold

    # ------------------------------------------------------------------ derived mixtures
    def _like(self, params: MixtureParams) -> GaussianMixture:
        return GaussianMixture.from_params(
            params.detach(),
            reg_covar=self.reg_covar,
            tol=self.tol,
            max_iter=self.max_iter,
            seed=self.seed,
            kmeans_iter=self.kmeans_iter,
            chunk_size=self.chunk_size,
        )

    def marginal(self, dims: Sequence[int] | Tensor) -> GaussianMixture:
        """The mixture of the dimensions ``dims`` (e.g. ``[0, 1, 2]`` for positions)."""
        return self._like(self.to_params().marginal(dims))

    def condition(
        self,
        dims_in: Sequence[int] | Tensor,
        x_in: Tensor | np.ndarray,
        dims_out: Sequence[int] | Tensor | None = None,
    ) -> MixtureParams:
        """Conditional mixtures p(x_out | x_in), batched over ``x_in: (..., |dims_in|)``.

        E.g. ``gmm.condition([0, 1, 2], positions)`` gives, per position, the mixture over the six
        orientation coordinates. See :meth:`MixtureParams.condition`.
        """
        x = torch.as_tensor(x_in, device=self.device)
        x = x if x.dtype == self.dtype else x.to(self.dtype)
        if not torch.isfinite(x.detach()).all():
            raise DataError("x_in has NaN or infinite values")
        return self.to_params().condition(dims_in, x, dims_out)

    def regress(
        self,
        x_in: Tensor | np.ndarray,
        dims_in: Sequence[int] | Tensor,
        dims_out: Sequence[int] | Tensor | None = None,
    ) -> Regression:
        """Gaussian mixture regression: ``Regression(mean, covariance, mixture)`` of x_out given x_in.

        See :meth:`MixtureParams.regress`; ``x_in: (..., |dims_in|)``.
        """
        x = torch.as_tensor(x_in, device=self.device)
        x = x if x.dtype == self.dtype else x.to(self.dtype)
        if not torch.isfinite(x.detach()).all():
            raise DataError("x_in has NaN or infinite values")
        return self.to_params().regress(x, dims_in, dims_out)

    def transformed(self, R: Tensor | np.ndarray, p: Tensor | np.ndarray) -> GaussianMixture:
        """This 9-D pose mixture expressed in another frame, eq. 5-7 (see :meth:`MixtureParams.transformed`).

        A rigid transform preserves densities (det Omega = 1), so the likelihood threshold carries over.

        Args:
            R: ``(3, 3)`` rotation, p: ``(3,)`` translation of this mixture's frame in the new frame.
                For many poses at once use ``gmm.to_params().transformed(R (T, 3, 3), p (T, 3))``.
        """
        R_t, p_t = torch.as_tensor(R), torch.as_tensor(p)
        if R_t.shape != (3, 3) or p_t.shape != (3,):
            raise ShapeError(
                f"transformed takes one pose, R (3, 3) and p (3,), got {tuple(R_t.shape)} and {tuple(p_t.shape)}; "
                "for a batch use gmm.to_params().transformed(R, p)"
            )
        out = self._like(self.to_params().transformed(R_t, p_t))
        out.log_threshold.copy_(self.log_threshold)
        out.threshold_quantile.copy_(self.threshold_quantile)
        return out

    def product(self, other: GaussianMixture) -> tuple[GaussianMixture, Tensor]:
        """The K x L product mixture of eq. 8-10 and its log normalizer.

        Returns:
            ``(mixture, log_normalizer)`` with ``log p_self(x) + log p_other(x) = log_normalizer +
            mixture.log_prob(x)``. For batches use ``MixtureParams.product``.
        """
        if not isinstance(other, GaussianMixture):
            raise TypeError(f"product needs a GaussianMixture, got {type(other).__name__}")
        prod = self.to_params().product(other.to_params())
        return self._like(prod.mixture), prod.log_normalizer.detach()

    # ------------------------------------------------------------------ files
    def config_dict(self) -> dict[str, Any]:
        """The constructor arguments, JSON-friendly (saved with the model)."""
        return {
            "n_components": self.n_components,
            "dim": self.dim,
            "reg_covar": self.reg_covar,
            "tol": self.tol,
            "max_iter": self.max_iter,
            "seed": self.seed,
            "dtype": str(self.dtype).removeprefix("torch."),
            "kmeans_iter": self.kmeans_iter,
            "chunk_size": self.chunk_size,
        }

    def save(self, path: str | Path, meta: Mapping[str, Any] | None = None) -> Path:
        """Write the model as safetensors (kind ``"gmm"``) with its config and ``meta``."""
        self._require_fitted()
        return save_model(path, self.state_dict(), kind="gmm", config=self.config_dict(), meta=meta)

    @classmethod
    def load(
        cls,
        path: str | Path,
        expect: Mapping[str, Any] | None = None,
        device: torch.device | str | None = None,
    ) -> GaussianMixture:
        """Read a model written by :meth:`save`; ``expect`` entries must match its ``meta``.

        Raises:
            ModelFileError: missing file, wrong kind or format version, or a mismatching ``meta``.
        """
        tensors, header = load_model(path, kind="gmm", expect=expect)
        cfg = dict(header["config"])
        dtype_name = cfg.pop("dtype", "float64")
        if dtype_name not in _DTYPES:
            raise unknown("dtype", dtype_name, _DTYPES)
        gmm = cls(**cfg, dtype=_DTYPES[dtype_name], device=device)
        gmm.load_state_dict(tensors)
        return gmm

    def extra_repr(self) -> str:
        return f"n_components={self.n_components}, dim={self.dim}, reg_covar={self.reg_covar:g}, dtype={self.dtype}"


def _features(xc: Tensor, out: Tensor) -> Tensor:
    """Quadratic features ``[1, x, vec(x x^T)]`` of centred rows ``xc: (n, D)`` written into ``out: (n, 1+D+D^2)``."""
    n, D = xc.shape
    out[:, 0] = 1.0
    out[:, 1 : 1 + D] = xc
    torch.mul(xc.unsqueeze(2), xc.unsqueeze(1), out=out[:, 1 + D :].view(n, D, D))
    return out


def _check_int(name: str, value: Any, minimum: int | None) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{name} must be an int, got {value!r}")
    if minimum is not None and value < minimum:
        raise ConfigError(f"{name} must be >= {minimum}, got {value}")
