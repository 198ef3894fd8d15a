"""Epsilon-SVR with an RBF kernel, D outputs fitted together, as a torch module (paper sec. II-A)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from torchcatch.exceptions import (
    ConfigError,
    ConvergenceError,
    DataError,
    ModelFileError,
    NotFittedError,
    ShapeError,
)
from torchcatch.io import load_model, save_model
from torchcatch.kernels.solver import SolverInfo, SVRSolver, rbf_kernel

KIND = "kernel_svr"

__all__ = ["KernelSVR", "SolverInfo", "SVRSolver"]


def _as_tensor(x: Any, name: str, dtype: torch.dtype | None = None) -> torch.Tensor:
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(np.asarray(x, dtype=np.float64))
    elif not isinstance(x, torch.Tensor):
        try:
            x = torch.as_tensor(x, dtype=torch.float64)
        except (TypeError, ValueError) as err:
            raise DataError(
                f"{name}: expected an array or tensor of numbers, got {type(x).__name__}"
            ) from err
    if not x.is_floating_point():
        x = x.to(torch.float64)
    return x if dtype is None else x.to(dtype)


def _check_finite(x: torch.Tensor, name: str) -> None:
    if not bool(torch.isfinite(x).all()):
        bad = int((~torch.isfinite(x)).sum())
        raise DataError(f"{name} holds {bad} NaN or infinite value(s); training data must be finite")


class KernelSVR(nn.Module):
    """D independent epsilon-SVR machines with an RBF kernel, sharing one training set (paper eq. 2-3).

    Each output ``d`` is ``f_d(x) = sum_m a_dm K(x, s_m) + b_d`` with ``K(x, z) = exp(-gamma |x - z|^2)``
    (eq. 3). ``fit`` solves libsvm's dual exactly up to the KKT tolerance ``tol`` (the same stopping rule and
    intercept rule as libsvm, so results agree with ``sklearn.svm.SVR``) and keeps only the support vectors,
    ``a_dm != 0``: the support-vector selection that makes prediction cheap. The support vectors of all
    outputs are stored as their union ``support_vectors: (M, d)`` with ``dual_coef: (D, M)`` holding zeros
    where a vector is not a support vector of an output, so one kernel evaluation serves all outputs.

    Inputs are not scaled here; standardize them beforehand (``gamma`` is relative to the input scale).

    Args:
        C: box bound on the dual coefficients (> 0).
        gamma: RBF width (> 0).
        epsilon: half-width of the insensitive tube (>= 0).
        tol: KKT tolerance, libsvm's ``eps``.
        max_iter: iteration budget of ``fit`` (SMO steps per output); ``None`` gives libsvm's
            ``max(10_000_000, 100 N)``.
        max_kernel_mb: largest kernel matrix (float64, N x N) ``fit`` may precompute.
    """

    support_vectors: torch.Tensor
    dual_coef: torch.Tensor
    intercept: torch.Tensor
    n_support_: torch.Tensor

    def __init__(
        self,
        C: float = 1.0,
        gamma: float = 1.0,
        epsilon: float = 0.1,
        tol: float = 1e-3,
        max_iter: int | None = None,
        max_kernel_mb: float = 2048.0,
    ) -> None:
        super().__init__()
        for name, value in (("C", C), ("gamma", gamma), ("tol", tol)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a positive finite number, got {value!r}")
        if not (isinstance(epsilon, (int, float)) and math.isfinite(epsilon) and epsilon >= 0):
            raise ConfigError(f"epsilon must be a non-negative finite number, got {epsilon!r}")
        if max_iter is not None and (not isinstance(max_iter, int) or max_iter <= 0):
            raise ConfigError(f"max_iter must be a positive int or None, got {max_iter!r}")
        self.max_iter = max_iter
        self.max_kernel_mb = float(max_kernel_mb)
        f64 = torch.float64
        self.register_buffer("C", torch.tensor(float(C), dtype=f64))
        self.register_buffer("gamma", torch.tensor(float(gamma), dtype=f64))
        self.register_buffer("epsilon", torch.tensor(float(epsilon), dtype=f64))
        self.register_buffer("tol", torch.tensor(float(tol), dtype=f64))
        self.register_buffer("support_vectors", torch.zeros(0, 0, dtype=f64))
        self.register_buffer("dual_coef", torch.zeros(0, 0, dtype=f64))
        self.register_buffer("intercept", torch.zeros(0, dtype=f64))
        self.register_buffer("n_support_", torch.zeros(0, dtype=torch.int64))
        # 1 when fitted on Y of shape (N,): predict then returns (M,)
        self.register_buffer("vector_output", torch.tensor(0, dtype=torch.int64))
        self.fit_info: SolverInfo | None = None
        self._cache: dict[tuple, tuple[torch.Tensor, ...]] = {}

    # ----------------------------------------------------------------------------------------------
    @property
    def fitted(self) -> bool:
        return self.intercept.numel() > 0

    @property
    def n_outputs(self) -> int:
        return int(self.intercept.numel())

    def extra_repr(self) -> str:
        out = f"C={float(self.C):g}, gamma={float(self.gamma):g}, epsilon={float(self.epsilon):g}"
        if self.fitted:
            out += f", n_support={self.n_support_.tolist()}"
        return out

    def _apply(self, fn, recurse=True):  # .to() / .double() etc.: cached casts are stale
        self._cache = {}
        return super()._apply(fn, recurse)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # fitted buffers take the shapes of the file; an unfitted module has empty ones
        for name in ("support_vectors", "dual_coef", "intercept", "n_support_"):
            key = prefix + name
            if key in state_dict:
                setattr(self, name, torch.empty_like(state_dict[key], device=getattr(self, name).device))
        self._cache = {}
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @classmethod
    def from_state_dict(cls, state: dict[str, torch.Tensor]) -> KernelSVR:
        """A fitted model from ``state_dict()`` output (hyperparameters included)."""
        missing = [
            k for k in ("C", "gamma", "epsilon", "tol", "support_vectors", "dual_coef") if k not in state
        ]
        if missing:
            raise ModelFileError(f"state dict lacks {', '.join(missing)}; not a KernelSVR state")
        model = cls(
            C=float(state["C"]),
            gamma=float(state["gamma"]),
            epsilon=float(state["epsilon"]),
            tol=float(state["tol"]),
        )
        model.load_state_dict(state)
        return model

    # ----------------------------------------------------------------------------------------------
    def _check_xy(self, X: Any, Y: Any) -> tuple[torch.Tensor, torch.Tensor, bool]:
        X = _as_tensor(X, "X", torch.float64)
        Y = _as_tensor(Y, "Y", torch.float64)
        if X.ndim != 2:
            raise ShapeError(f"X must be (N, d), got shape {tuple(X.shape)}")
        if Y.ndim not in (1, 2):
            raise ShapeError(f"Y must be (N,) or (N, D), got shape {tuple(Y.shape)}")
        if Y.shape[0] != X.shape[0]:
            raise ShapeError(f"Y has {Y.shape[0]} rows but X has {X.shape[0]}; they must match")
        if X.shape[0] < 2 or X.shape[1] < 1 or (Y.ndim == 2 and Y.shape[1] < 1):
            raise ShapeError(f"need at least 2 samples, 1 feature and 1 output; got X {tuple(X.shape)}")
        _check_finite(X, "X")
        _check_finite(Y, "Y")
        vector = Y.ndim == 1
        return X, (Y[:, None] if vector else Y), vector

    def make_solver(self, X: Any, Y: Any) -> SVRSolver:
        """Validate the data, precompute the kernel matrix and return a resumable dual solver.

        Args:
            X: (N, d) inputs.
            Y: (N,) or (N, D) targets.

        Returns:
            An :class:`SVRSolver`; call ``solver.step(n)`` until ``info.converged``, then :meth:`finish`.
        """
        X, Y, vector = self._check_xy(X, Y)
        N = X.shape[0]
        mb = N * N * 8 / 2**20
        if mb > self.max_kernel_mb:
            raise ConfigError(
                f"kernel matrix for N={N} needs {mb:.0f} MB, more than max_kernel_mb={self.max_kernel_mb:g}; "
                "subsample the data or raise max_kernel_mb"
            )
        K = rbf_kernel(X, X, float(self.gamma))
        max_iter = self.max_iter if self.max_iter is not None else max(10_000_000, 100 * N)
        solver = SVRSolver(K, Y.T.contiguous(), float(self.C), float(self.epsilon), float(self.tol), max_iter)
        solver.X = X
        solver.vector_output = vector
        return solver

    def finish(self, solver: SVRSolver) -> SolverInfo:
        """Keep the support vectors of a solver's current point and take its intercepts.

        Returns:
            The solver's final :class:`SolverInfo` (also kept as ``fit_info``).
        """
        info = solver.info()
        beta = solver.beta
        keep = (beta != 0).any(0)
        self.support_vectors = solver.X[keep].clone()
        self.dual_coef = beta[:, keep].clone()
        self.intercept = solver.intercept().clone()
        self.n_support_ = (beta != 0).sum(1)
        self.vector_output = torch.tensor(int(solver.vector_output))
        self._cache = {}
        self.fit_info = info
        return info

    def fit(self, X: Any, Y: Any, check: bool = True) -> KernelSVR:
        """Solve the dual of every output and keep the support vectors.

        Args:
            X: (N, d) inputs, numpy array or tensor; not scaled here.
            Y: (N,) or (N, D) targets.
            check: raise :class:`ConvergenceError` if ``max_iter`` ran out before the tolerance was met
                (otherwise the result is kept and ``fit_info.status`` says ``"max_iter"``).

        Returns:
            ``self``.
        """
        solver = self.make_solver(X, Y)
        info = solver.step(solver.max_iter)
        info = self.finish(solver)
        if check and not info.converged:
            raise ConvergenceError(
                f"KernelSVR did not reach tol={float(self.tol):g} in max_iter={solver.max_iter} iterations; "
                f"KKT violation per output {info.kkt_violation.tolist()}"
            )
        return self

    # ----------------------------------------------------------------------------------------------
    def _prepared(self, X: Any) -> tuple[torch.Tensor, tuple[int, ...], tuple[torch.Tensor, ...]]:
        if not self.fitted:
            raise NotFittedError("KernelSVR is not fitted; call fit() or load() first")
        X = _as_tensor(X, "X")
        d = self.support_vectors.shape[1]
        if X.ndim < 1 or X.shape[-1] != d:
            raise ShapeError(f"X must be (..., {d}), got shape {tuple(X.shape)}")
        if X.dtype not in (torch.float32, torch.float64):
            X = X.to(torch.float64)
        key = (X.dtype, X.device)
        if key not in self._cache:
            S = self.support_vectors.to(dtype=X.dtype, device=X.device)
            self._cache[key] = (
                S,
                (S * S).sum(-1),
                self.dual_coef.to(dtype=X.dtype, device=X.device).T.contiguous(),
                self.intercept.to(dtype=X.dtype, device=X.device),
            )
        lead = tuple(X.shape[:-1])
        return X.reshape(-1, d), lead, self._cache[key]

    def _shape_out(
        self, out: torch.Tensor, lead: tuple[int, ...], extra: tuple[int, ...] = ()
    ) -> torch.Tensor:
        outputs = () if int(self.vector_output) else (self.n_outputs,)
        return out.reshape(lead + outputs + extra)

    def forward(self, X: Any) -> torch.Tensor:
        """Predict, batched and differentiable in ``X``.

        Args:
            X: (M, d) or any (..., d); float32 or float64 (the computation follows its dtype).

        Returns:
            (M,) when fitted on 1-D targets, else (M, D) (leading dims follow ``X``).
        """
        Xf, lead, (S, s_sq, A, b) = self._prepared(X)
        k = rbf_kernel(Xf, S, float(self.gamma), s_sq)
        return self._shape_out(torch.addmm(b, k, A), lead)

    predict = forward

    def jacobian(self, X: Any) -> torch.Tensor:
        """Closed-form Jacobian of the prediction with respect to the input.

        ``d f_d / d x = sum_m a_dm (-2 gamma) (x - s_m) K(x, s_m)``.

        Args:
            X: (M, d) or (..., d).

        Returns:
            (M, D, d), or (M, d) when fitted on 1-D targets.
        """
        Xf, lead, (S, s_sq, A, _) = self._prepared(X)
        k = rbf_kernel(Xf, S, float(self.gamma), s_sq)  # (M, S)
        P = k @ A  # (M, D): sum_m a_dm k_m
        KA = k[:, None, :] * A.T[None]  # (M, D, S)
        J = (-2.0 * float(self.gamma)) * (P[..., None] * Xf[:, None, :] - KA @ S)
        return self._shape_out(J, lead, (Xf.shape[1],))

    # ----------------------------------------------------------------------------------------------
    def hyperparameters(self) -> dict[str, float]:
        return {k: float(getattr(self, k)) for k in ("C", "gamma", "epsilon", "tol")}

    def save(self, path: str | Path, meta: dict[str, Any] | None = None) -> Path:
        """Write the fitted model as safetensors with JSON metadata (kind ``"kernel_svr"``)."""
        if not self.fitted:
            raise NotFittedError("KernelSVR is not fitted; nothing to save")
        return save_model(path, self.state_dict(), KIND, config=self.hyperparameters(), meta=meta)

    @classmethod
    def load(cls, path: str | Path, expect: dict[str, Any] | None = None) -> KernelSVR:
        """Read a model written by :meth:`save`; ``expect`` entries must match the file's meta."""
        tensors, _ = load_model(path, KIND, expect)
        return cls.from_state_dict(tensors)
