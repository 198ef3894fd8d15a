"""Grid search with cross-validation grouped by throw for :class:`~torchcatch.kernels.KernelSVR`.

The paper picks C and gamma (and epsilon) of its SVR models by grid search with cross-validation (sec. II-A);
samples of one throw are strongly correlated, so a throw is never split across folds.

For each gamma one kernel matrix on all N samples and ONE batched :class:`SVRSolver` cover every
(C, epsilon, fold, output) problem: a problem's held-out samples get the upper bound 0, which takes them out
of it, and their predictions come for free from the solver's gradient, ``f(x_i) = g_i + y_i + b``. Each
problem is exactly the SMO run that ``KernelSVR(C, gamma, epsilon).fit`` would do on that fold's training
samples; batching only shares the per-step overhead among them.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from typing import Any

import torch

from torchcatch.exceptions import ConfigError, ShapeError
from torchcatch.kernels.solver import SVRSolver, rbf_kernel
from torchcatch.kernels.svr import _as_tensor, _check_finite

__all__ = ["GridProgress", "GridResult", "GridSearch", "grid_search_cv", "group_folds"]


def group_folds(groups: Any, n_folds: int, seed: int) -> torch.Tensor:
    """Assign whole groups (throws) to folds, balancing the number of samples per fold.

    Groups are shuffled with ``seed`` and then given, largest first, to the fold with the fewest samples.

    Args:
        groups: (N,) group id of each sample (any integers).
        n_folds: number of folds, at least 2 and at most the number of groups.
        seed: seed of the shuffle.

    Returns:
        (N,) fold index of each sample, int64 in ``[0, n_folds)``.
    """
    groups = torch.as_tensor(groups)
    if groups.ndim != 1 or groups.is_floating_point():
        raise ShapeError(
            f"groups must be (N,) integer ids, got {groups.dtype} of shape {tuple(groups.shape)}"
        )
    ids, inverse, counts = torch.unique(groups, return_inverse=True, return_counts=True)
    if not isinstance(n_folds, int) or not 2 <= n_folds <= len(ids):
        raise ConfigError(
            f"n_folds must be an int in [2, {len(ids)}] (the number of groups), got {n_folds!r}"
        )
    gen = torch.Generator().manual_seed(int(seed))
    order = torch.randperm(len(ids), generator=gen)
    order = order[torch.argsort(counts[order], descending=True, stable=True)]
    load = [0] * n_folds
    fold_of_group = torch.empty(len(ids), dtype=torch.int64)
    for gi in order.tolist():
        f = min(range(n_folds), key=load.__getitem__)
        fold_of_group[gi] = f
        load[f] += int(counts[gi])
    return fold_of_group[inverse]


@dataclasses.dataclass
class GridProgress:
    """What one :meth:`GridSearch.step` reports.

    Attributes:
        gamma_index: index of the gamma being solved (``len(gammas)`` when all are done).
        iterations: SMO iterations of the current gamma's batch so far (its slowest problem).
        kkt_violation: largest KKT violation over the problems of the current batch.
        n_running: problems of the current batch that have not met the tolerance yet.
        n_problems: problems in the current batch.
        done: every gamma is solved.
    """

    gamma_index: int
    iterations: int
    kkt_violation: float
    n_running: int
    n_problems: int
    done: bool


@dataclasses.dataclass
class GridResult:
    """Cross-validated errors of every candidate of a grid.

    Attributes:
        candidates: one dict ``{"C", "gamma", "epsilon"}`` per candidate, in the order of the error rows.
        val_mse: (n_candidates, D) validation MSE per output: the squared errors of every sample predicted
            by the model of the fold that held it out, averaged over all N samples.
        val_mse_mean: (n_candidates,) ``val_mse`` averaged over outputs; the selection criterion.
        best: the candidate with the smallest ``val_mse_mean``.
        best_index: its row.
        folds: (N,) fold of each sample.
        iterations: SMO iterations per gamma (the slowest problem of its batch).
        converged: every problem met the tolerance.
        seconds: wall time of the whole search, kernels included.
        seconds_per_gamma: wall time per gamma.
    """

    candidates: list[dict[str, float]]
    val_mse: torch.Tensor
    val_mse_mean: torch.Tensor
    best: dict[str, float]
    best_index: int
    folds: torch.Tensor
    iterations: list[int]
    converged: bool
    seconds: float
    seconds_per_gamma: list[float]


def _positive_list(values: Sequence[float], name: str, allow_zero: bool = False) -> list[float]:
    out = [float(v) for v in values] if isinstance(values, (list, tuple)) else None
    if not out:
        raise ConfigError(f"{name} must be a non-empty list of numbers, got {values!r}")
    for v in out:
        if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
            kind = "non-negative" if allow_zero else "positive"
            raise ConfigError(f"{name} must hold {kind} finite numbers, got {v!r}")
    return out


class GridSearch:
    """A step-able grid search: ``step(n)`` advances the batched solve of the current gamma.

    Problems of one gamma are ordered (C, epsilon, fold, output), one row each of the batch.

    Args:
        X: (N, d) standardized inputs.
        Y: (N,) or (N, D) targets.
        groups: (N,) throw id of each sample; a throw is never split across folds.
        Cs, gammas, epsilons: the grid.
        n_folds: number of folds.
        tol: libsvm's KKT tolerance.
        seed: seed of the fold assignment.
        max_iter: SMO iterations per problem at most; ``None`` gives libsvm's ``max(10_000_000, 100 N)``.
        max_kernel_mb: largest kernel matrix (float64, N x N) to precompute.
    """

    def __init__(
        self,
        X: Any,
        Y: Any,
        groups: Any,
        Cs: Sequence[float],
        gammas: Sequence[float],
        epsilons: Sequence[float],
        n_folds: int = 5,
        tol: float = 1e-3,
        seed: int = 0,
        max_iter: int | None = None,
        max_kernel_mb: float = 2048.0,
    ) -> None:
        X = _as_tensor(X, "X", torch.float64)
        Y = _as_tensor(Y, "Y", torch.float64)
        if X.ndim != 2:
            raise ShapeError(f"X must be (N, d), got shape {tuple(X.shape)}")
        if Y.ndim not in (1, 2) or Y.shape[0] != X.shape[0]:
            raise ShapeError(f"Y must be (N,) or (N, D) with N = {X.shape[0]}, got shape {tuple(Y.shape)}")
        groups = torch.as_tensor(groups)
        if groups.shape != (X.shape[0],):
            raise ShapeError(
                f"groups must be ({X.shape[0]},), one throw id per sample, got {tuple(groups.shape)}"
            )
        _check_finite(X, "X")
        _check_finite(Y, "Y")
        if not (isinstance(tol, (int, float)) and math.isfinite(tol) and tol > 0):
            raise ConfigError(f"tol must be a positive finite number, got {tol!r}")
        N = X.shape[0]
        mb = N * N * 8 / 2**20
        if mb > max_kernel_mb:
            raise ConfigError(
                f"kernel matrix for N={N} needs {mb:.0f} MB, more than max_kernel_mb={max_kernel_mb:g}"
            )
        self.X, self.Y = X, (Y[:, None] if Y.ndim == 1 else Y)
        self.Cs = _positive_list(Cs, "Cs")
        self.gammas = _positive_list(gammas, "gammas")
        self.epsilons = _positive_list(epsilons, "epsilons", allow_zero=True)
        self.folds = group_folds(groups, n_folds, seed)
        self.n_folds, self.tol = n_folds, float(tol)
        self.max_iter = max_iter if max_iter is not None else max(10_000_000, 100 * N)
        D, nC, nE, F = self.Y.shape[1], len(self.Cs), len(self.epsilons), n_folds
        self.n_outputs = D
        # row b = ((c * nE + e) * F + f) * D + d
        grid = torch.cartesian_prod(
            torch.arange(nC), torch.arange(nE), torch.arange(F), torch.arange(D)
        ).reshape(-1, 4)
        self._c, self._e, self._f, self._d = grid.unbind(1)
        self.candidates = [
            {"C": C, "gamma": gm, "epsilon": ep}
            for gm in self.gammas
            for C in self.Cs
            for ep in self.epsilons
        ]
        # squared validation errors summed over samples: (n_gamma, nC, nE, D)
        self._sse = torch.zeros(len(self.gammas), nC, nE, D, dtype=torch.float64)
        self.iterations: list[int] = []
        self.seconds_per_gamma: list[float] = []
        self.converged = True
        self.gamma_index = 0
        self.solver: SVRSolver | None = None
        self._t_gamma = 0.0
        self._t_start: float | None = None

    @property
    def done(self) -> bool:
        return self.gamma_index >= len(self.gammas)

    @property
    def n_problems(self) -> int:
        return len(self._c)

    def _start_gamma(self) -> None:
        X, Y = self.X, self.Y
        K = rbf_kernel(X, X, self.gammas[self.gamma_index])
        C = torch.tensor(self.Cs, dtype=torch.float64)[self._c]
        eps = torch.tensor(self.epsilons, dtype=torch.float64)[self._e]
        # a held-out sample has bound 0: out of its problem, predicted through the gradient
        upper = (self.folds[None, :] != self._f[:, None]).to(torch.float64) * C[:, None]
        targets = Y.T[self._d].contiguous()
        self.solver = SVRSolver(K, targets, C, eps, self.tol, self.max_iter, upper=upper)

    def _finish_gamma(self) -> None:
        solver = self.solver
        info = solver.info()
        held_out = ~solver.inside
        err = torch.where(held_out, solver.predictions() - solver.Y, 0.0)
        sse = (err * err).sum(1)
        self._sse[self.gamma_index].index_put_((self._c, self._e, self._d), sse, accumulate=True)
        self.iterations.append(info.iterations)
        self.converged &= info.converged
        self.seconds_per_gamma.append(time.perf_counter() - self._t_gamma)
        self.solver = None
        self.gamma_index += 1

    def step(self, n_iter: int = 1000, check_every: int = 64) -> GridProgress:
        """Advance the current gamma's batch by up to ``n_iter`` SMO iterations; move on when it converges.

        Args:
            n_iter: iterations at most in this call.
            check_every: iterations between host synchronizations of the solver.
        """
        if self._t_start is None:
            self._t_start = time.perf_counter()
        if self.done:
            return GridProgress(self.gamma_index, 0, 0.0, 0, 0, True)
        if self.solver is None:
            self._t_gamma = time.perf_counter()
            self._start_gamma()
        info = self.solver.step(n_iter, check_every)
        progress = GridProgress(
            gamma_index=self.gamma_index,
            iterations=info.iterations,
            kkt_violation=float(info.kkt_violation.max()),
            n_running=info.n_running,
            n_problems=self.n_problems,
            done=False,
        )
        if info.converged or info.status == "max_iter":
            self._finish_gamma()
            progress.done = self.done
        return progress

    def result(self) -> GridResult:
        """The errors of every candidate; raises :class:`ConfigError` if the search has not finished."""
        if not self.done:
            raise ConfigError(f"grid search not finished: gamma {self.gamma_index} of {len(self.gammas)}")
        # candidate order: gamma, C, epsilon (as self.candidates)
        val_mse = (self._sse / self.X.shape[0]).reshape(-1, self.n_outputs)
        mean = val_mse.mean(1)
        best = int(mean.argmin())
        return GridResult(
            candidates=self.candidates,
            val_mse=val_mse,
            val_mse_mean=mean,
            best=dict(self.candidates[best]),
            best_index=best,
            folds=self.folds,
            iterations=self.iterations,
            converged=self.converged,
            seconds=time.perf_counter() - (self._t_start or time.perf_counter()),
            seconds_per_gamma=self.seconds_per_gamma,
        )


def grid_search_cv(
    X: Any,
    Y: Any,
    groups: Any,
    Cs: Sequence[float],
    gammas: Sequence[float],
    epsilons: Sequence[float],
    n_folds: int = 5,
    tol: float = 1e-3,
    seed: int = 0,
    max_iter: int | None = None,
) -> GridResult:
    """Cross-validated grid search over (C, gamma, epsilon) with folds grouped by throw.

    Args:
        X: (N, d) standardized inputs.
        Y: (N,) or (N, D) targets.
        groups: (N,) throw id per sample; a throw is never split across folds.
        Cs, gammas, epsilons: the grid (every combination is a candidate).
        n_folds: number of folds.
        tol: libsvm's KKT tolerance.
        seed: seed of the fold assignment.
        max_iter: SMO iterations per problem at most (``None``: libsvm's default).

    Returns:
        :class:`GridResult` with the validation MSE of every candidate and the best one.
    """
    search = GridSearch(X, Y, groups, Cs, gammas, epsilons, n_folds, tol, seed, max_iter)
    while not search.done:
        search.step(search.max_iter)
    return search.result()
