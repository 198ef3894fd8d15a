"""Working-set solver for the epsilon-SVR dual, batched over problems that share one kernel matrix.

The dual is libsvm's (Chang and Lin 2011, sec. 4.1; Fan, Chen and Lin 2005): with 2N variables
``alpha, alpha*`` in ``[0, C]``,

    min_{alpha, alpha*}  1/2 (alpha - alpha*)^T K (alpha - alpha*) + eps 1^T (alpha + alpha*) - y^T (alpha - alpha*)
    s.t.                 1^T (alpha - alpha*) = 0.

At an optimum ``alpha_i alpha*_i = 0``, so the solver keeps one coefficient per sample,
``beta = alpha - alpha*`` in ``[-C, C]``, and the smooth gradient ``g = K beta - y``; libsvm's gradient of the
2N problem is ``g + eps`` for ``alpha`` and ``eps - g`` for ``alpha*``.

A batch holds B problems on the same N samples and kernel: each has its own targets, ``C``, ``eps`` and,
optionally, a per-sample upper bound ``U_bi <= C_b``. A sample with bound 0 is out of that problem: both of
its variables stay at 0, it is never selected and it does not enter the intercept; its gradient is still
kept, so ``f(x_i) = g_i + y_i + b`` predicts it for free (cross-validation folds use this).

Stopping rule and intercept are libsvm's: with ``v_t = -y_t G_t``, stop when
``max_{I_up} v - min_{I_low} v < tol``, and ``b = -rho`` with ``rho`` the mean of ``y_t G_t`` over free variables
(the midpoint of the feasible interval when none is free).

Each iteration is one SMO step per problem (second-order working-set selection, WSS 2 of Fan, Chen and
Lin 2005, then the exact two-variable minimization), done for all B problems at once with vectorized ops on
a precomputed kernel matrix. A problem that meets the tolerance is masked (it stops moving, as libsvm would
have stopped) and, at the next host synchronization, dropped from the working arrays, so late iterations
only cost what the problems still running need. In the coefficient form every pair step is a transfer
``beta_i += t, beta_j -= t`` clipped to the boxes of the two chosen variables, which is exactly libsvm's
update. The inner loop is compiled with TorchScript: a step is ~35 small ops, and at libsvm's 10^4-10^5
steps per problem their Python dispatch, not their arithmetic, is what costs. With numba (``backend``
"auto" or "numba") the same steps run in one compiled kernel instead, each problem looping on its own
(:mod:`torchcatch.kernels._smo_numba`): seven machines on 2000 samples fit in ~0.6 s against ~5.6 s for the
TorchScript loop and ~0.8 s for libsvm, all in one run on one thread (``python -m eval.bench_dynamics``).
"""

from __future__ import annotations

import dataclasses

import torch

from torchcatch.exceptions import ShapeError

# libsvm's TAU: the curvature used when a pair's kernel curvature is not positive.
TAU = 1e-12
_BACKENDS = ("auto", "numba", "torch")


def _numba_kernel():
    """The compiled SMO loop, or None without numba (imported on first use: ~0.3 s)."""
    try:
        from torchcatch.kernels._smo_numba import smo_steps
    except ImportError:  # pragma: no cover - numba is a dependency
        return None
    return smo_steps


@dataclasses.dataclass
class SolverInfo:
    """What one call to :meth:`SVRSolver.step` reports; tensors are per problem, shape ``(B,)``.

    Attributes:
        iterations: total working-set iterations done so far (the slowest problem's count).
        objective: libsvm's dual objective (the minimized form) per problem.
        kkt_violation: ``max_{I_up} v - min_{I_low} v`` per problem; converged where it is below ``tol``.
        n_support: number of samples with ``beta != 0`` per problem.
        converged: every problem met the tolerance.
        status: ``"converged"``, ``"running"`` or ``"max_iter"``.
        n_running: problems that have not met the tolerance yet.
    """

    iterations: int
    objective: torch.Tensor
    kkt_violation: torch.Tensor
    n_support: torch.Tensor
    converged: bool
    status: str
    n_running: int = 0


def rbf_kernel(
    X: torch.Tensor, Z: torch.Tensor, gamma: float, z_sq: torch.Tensor | None = None
) -> torch.Tensor:
    """RBF kernel ``exp(-gamma |x - z|^2)`` with the squared distance expanded as libsvm does.

    Args:
        X: (M, d).
        Z: (S, d).
        gamma: positive width.
        z_sq: optional precomputed ``|z|^2``, (S,).

    Returns:
        (M, S) kernel values.
    """
    x_sq = (X * X).sum(-1, keepdim=True)
    z_sq = (Z * Z).sum(-1) if z_sq is None else z_sq
    d2 = (x_sq + z_sq - 2.0 * (X @ Z.T)).clamp_min_(0.0)
    return torch.exp(d2.mul_(-gamma))


def _per_problem(value: float | torch.Tensor, B: int, name: str, like: torch.Tensor) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=like.dtype, device=like.device)
    if t.ndim == 0:
        return t.expand(B).clone()
    if t.shape != (B,):
        raise ShapeError(f"{name} must be a number or a ({B},) tensor, got shape {tuple(t.shape)}")
    return t.clone()


class SVRSolver:
    """A resumable dual solver for B epsilon-SVR problems sharing one kernel matrix.

    Args:
        K: (N, N) kernel matrix, float64.
        Y: (B, N) targets, float64 (B = outputs, or outputs x candidates x folds).
        C: box bound, a number or (B,).
        epsilon: tube half-width, a number or (B,).
        tol: libsvm's ``eps``: KKT tolerance of the stopping rule.
        max_iter: SMO steps per problem that :meth:`step` may take in all; the status says "max_iter" after.
        upper: optional (B, N) per-sample upper bound; the bound used is ``min(upper, C)``, and a sample with
            bound 0 is out of its problem.
        backend: ``"numba"``: the iterations in one compiled kernel, each problem looping on its own
            (:mod:`torchcatch.kernels._smo_numba`; float64 CPU tensors); ``"torch"``: the TorchScript loop, all
            problems one step at a time; ``"auto"``: numba when it imports and the tensors allow it. The
            same steps either way (the iterates agree up to floating-point ties).
    """

    def __init__(
        self,
        K: torch.Tensor,
        Y: torch.Tensor,
        C: float | torch.Tensor,
        epsilon: float | torch.Tensor,
        tol: float,
        max_iter: int,
        upper: torch.Tensor | None = None,
        backend: str = "auto",
    ) -> None:
        B, N = Y.shape
        if backend not in _BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; known: {', '.join(_BACKENDS)}")
        if K.shape != (N, N):
            raise ShapeError(f"K must be ({N}, {N}) for Y of shape {tuple(Y.shape)}, got {tuple(K.shape)}")
        self.K = K.contiguous()
        self.Y = Y.contiguous()
        self.N, self.D = N, B
        self.C = _per_problem(C, B, "C", Y)
        self.epsilon = _per_problem(epsilon, B, "epsilon", Y)
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        U = self.C[:, None].expand(B, N)
        if upper is not None:
            if upper.shape != (B, N):
                raise ShapeError(f"upper must be ({B}, {N}), got shape {tuple(upper.shape)}")
            U = torch.minimum(upper.to(Y.dtype), U)
        self.U = U.contiguous()
        self.inside = self.U > 0
        self.QD = torch.diagonal(self.K).clone()
        self.beta = torch.zeros(B, N, dtype=K.dtype, device=K.device)
        self.g = -self.Y.clone()  # K beta - y at beta = 0
        self.iterations = 0
        # SMO steps taken per problem; a converged problem is masked and stops counting, as libsvm stops
        self.steps = torch.zeros(B, dtype=torch.int64, device=K.device)
        # derived from beta at the first step, so a caller may set beta and g (a warm start) before it
        self._up: torch.Tensor | None = None
        self._low: torch.Tensor | None = None
        cpu64 = K.device.type == "cpu" and K.dtype == torch.float64 and Y.dtype == torch.float64
        self._nb = _numba_kernel() if backend != "torch" and cpu64 else None
        if backend == "numba" and self._nb is None:
            raise ValueError(
                "backend 'numba' needs the numba package and float64 CPU tensors; use 'torch' or 'auto'"
            )
        self.backend = "torch" if self._nb is None else "numba"

    # ----------------------------------------------------------------------------------------------
    # libsvm's optimality quantities
    # ----------------------------------------------------------------------------------------------
    def _shift_tables(
        self, beta: torch.Tensor, U: torch.Tensor, e: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``v + g`` of each sample's extreme I_up and I_low variable, so that ``v_up = up - g``.

        I_up: ``alpha*`` if ``beta < 0`` (v = -g + eps), else ``alpha`` if ``beta < U`` (v = -g - eps), else none.
        I_low: ``alpha`` if ``beta > 0`` (v = -g - eps), else ``alpha*`` if ``beta > -U`` (v = -g + eps), else none.
        ``e`` broadcasts against ``beta``.
        """
        inf = float("inf")
        up = torch.where(beta < 0, e, torch.where(beta < U, -e, -inf))
        low = torch.where(beta > 0, -e, torch.where(beta > -U, e, inf))
        return up, low

    def _sync_shifts(self) -> None:
        if self._up is None:
            self._up, self._low = self._shift_tables(self.beta, self.U, self.epsilon[:, None])

    def kkt_violation(self) -> torch.Tensor:
        """``max_{I_up} v - min_{I_low} v`` per problem, (B,)."""
        self._sync_shifts()
        return (self._up - self.g).amax(1) + (self.g - self._low).amax(1)

    def objective(self) -> torch.Tensor:
        """libsvm's dual objective ``1/2 beta^T K beta - y^T beta + eps |beta|_1`` per problem, (B,)."""
        return 0.5 * (self.beta * (self.g - self.Y)).sum(1) + self.epsilon * self.beta.abs().sum(1)

    def intercept(self) -> torch.Tensor:
        """libsvm's intercept ``b = -rho`` per problem (``calculate_rho``), (B,)."""
        b, U, e, inside = self.beta, self.U, self.epsilon[:, None], self.inside
        yG_a = self.g + e  # y_t G_t of alpha_i
        yG_s = self.g - e  # y_t G_t of alpha*_i
        a_up, a_low = (b >= U) & inside, (b <= 0) & inside
        s_up, s_low = (b <= -U) & inside, (b >= 0) & inside
        a_free, s_free = inside & ~(a_up | a_low), inside & ~(s_up | s_low)
        inf = float("inf")
        # ub: alpha (y=+1) at lower bound, alpha* (y=-1) at upper bound; lb: the other two.
        ub = torch.minimum(torch.where(a_low, yG_a, inf).amin(1), torch.where(s_up, yG_s, inf).amin(1))
        lb = torch.maximum(torch.where(a_up, yG_a, -inf).amax(1), torch.where(s_low, yG_s, -inf).amax(1))
        n_free = a_free.sum(1) + s_free.sum(1)
        sum_free = torch.where(a_free, yG_a, 0.0).sum(1) + torch.where(s_free, yG_s, 0.0).sum(1)
        rho = torch.where(n_free > 0, sum_free / n_free.clamp_min(1), 0.5 * (ub + lb))
        return -rho

    def predictions(self) -> torch.Tensor:
        """``f(x_i) = g_i + y_i + b`` for every sample and problem, (B, N); valid for out-of-problem samples too."""
        return self.g + self.Y + self.intercept()[:, None]

    # ----------------------------------------------------------------------------------------------
    # iteration: SMO with WSS 2 and libsvm's two-variable update, for all problems at once
    # ----------------------------------------------------------------------------------------------
    def step(self, n_iter: int = 1, check_every: int = 64) -> SolverInfo:
        """Run up to ``n_iter`` iterations on the problems not yet converged.

        One iteration is one libsvm SMO step per problem: second-order working-set selection of a pair
        ``(i, j)`` (Fan, Chen and Lin 2005, WSS 2) and the exact minimization over it. A problem whose
        violation is below ``tol`` is masked and no longer moves, as libsvm would have stopped there.

        Args:
            n_iter: iterations to run at most.
            check_every: iterations between host synchronizations; converged problems leave the working
                arrays at each one.
        """
        self._sync_shifts()
        n_iter = min(int(n_iter), self.max_iter - self.iterations)
        rows = (self.kkt_violation() >= self.tol).nonzero().squeeze(1)
        done = 0
        while done < n_iter and rows.numel():
            # numba: each problem loops on its own until it converges, so one call does all the iterations
            n = n_iter - done if self._nb is not None else min(int(check_every), n_iter - done)
            full = rows.numel() == self.D
            if full:
                parts = (self.beta, self.g, self._up, self._low, self.U, self.epsilon)
            else:
                parts = tuple(t[rows] for t in (self.beta, self.g, self._up, self._low, self.U, self.epsilon))
            beta, g, up, low = parts[:4]
            if self._nb is not None:
                moved = torch.zeros(beta.shape[0], dtype=torch.int64)
                arrays = [t.numpy() for t in (self.K, self.QD, *parts)]
                self._nb(*arrays, self.tol, n, moved.numpy())
            else:
                moved = _smo_steps(self.K, self.QD, *parts, self.tol, n)
            if not full:
                self.beta[rows], self.g[rows], self._up[rows], self._low[rows] = beta, g, up, low
            self.steps[rows] += moved
            done += n
            gap = (up - g).amax(1) + (g - low).amax(1)
            rows = rows[gap >= self.tol]
        self.iterations = int(self.steps.max())
        return self.info()

    def info(self) -> SolverInfo:
        viol = self.kkt_violation()
        running = int((viol >= self.tol).sum())
        converged = running == 0
        status = "converged" if converged else ("max_iter" if self.iterations >= self.max_iter else "running")
        return SolverInfo(
            iterations=self.iterations,
            objective=self.objective(),
            kkt_violation=viol,
            n_support=(self.beta != 0).sum(1),
            converged=converged,
            status=status,
            n_running=running,
        )


@torch.jit.script
def _smo_steps(
    K: torch.Tensor,
    QD: torch.Tensor,
    beta: torch.Tensor,
    g: torch.Tensor,
    up_s: torch.Tensor,
    low_s: torch.Tensor,
    U: torch.Tensor,
    eps: torch.Tensor,
    tol: float,
    n_iter: int,
) -> torch.Tensor:
    """``n_iter`` SMO iterations in place on (R, N) working arrays; returns the steps taken per row.

    ``up_s, low_s`` are :meth:`SVRSolver._shift_tables` of ``beta``; ``U`` the bounds, ``eps`` (R,).
    """
    R, N = beta.shape[0], beta.shape[1]
    base = torch.arange(R, device=K.device) * N
    e2 = torch.cat([eps, eps])
    moved = torch.zeros(R, dtype=torch.int64, device=K.device)
    minus_inf = torch.full_like(e2, -float("inf"))
    plus_inf = torch.full_like(e2, float("inf"))
    for _ in range(n_iter):
        Gmax, i = (up_s - g).max(1)
        h = g - low_s
        gap = h.amax(1).add_(Gmax)
        Ki = K.index_select(0, i)
        QDi = QD.index_select(0, i)
        # grad_diff = Gmax - v_j for I_low candidates; 0 (never chosen) where it is not positive
        gd = h.add_(Gmax[:, None]).clamp_min_(0.0)
        quad = (QD + QDi[:, None]).sub_(Ki, alpha=2.0).clamp_min_(1e-12)  # libsvm's TAU
        score, j = gd.square_().div_(quad).max(1)  # = -obj_diff of libsvm; max score = min obj_diff
        active = (gap >= tol) & (score > 0)
        fij = torch.cat([base + i, base + j])  # flat positions of i (first R) and j (last R)
        b_ij, g_ij, U_ij = beta.take(fij), g.take(fij), U.take(fij)
        b_i, b_j = b_ij[:R], b_ij[R:]
        # variable i is alpha (s = +1) unless beta_i < 0; variable j is alpha if beta_j > 0, else alpha*
        s_ij = torch.cat([1.0 - 2.0 * (b_i < 0).to(beta.dtype), 2.0 * (b_j > 0).to(beta.dtype) - 1.0])
        lo_ij = (s_ij - 1.0).mul_(0.5).mul_(U_ij)  # each variable stays on its side of zero, in [-U, U]
        hi_ij = (s_ij + 1.0).mul_(0.5).mul_(U_ij)
        lo_i, lo_j, hi_i, hi_j = lo_ij[:R], lo_ij[R:], hi_ij[:R], hi_ij[R:]
        Kij = Ki.take(base + j)
        curv = (QDi + QD.index_select(0, j)).sub_(Kij, alpha=2.0).clamp_min_(1e-12)
        v = g_ij.addcmul(s_ij, e2)  # g + s eps of the two variables
        # both variables move along beta_i += t, beta_j -= t (the equality constraint)
        t = (v[R:] - v[:R]).div_(curv)
        t_lo = torch.maximum(lo_i - b_i, b_j - hi_j)
        t_hi = torch.minimum(hi_i - b_i, b_j - lo_j)
        t = torch.minimum(torch.maximum(t, t_lo), t_hi).mul_(active)
        # a clipped variable lands exactly on its bound, as libsvm assigns it (alpha_status depends on it)
        tt = torch.cat([t, -t])
        new = b_ij + tt
        new = torch.where(tt == hi_ij - b_ij, hi_ij, torch.where(tt == lo_ij - b_ij, lo_ij, new))
        beta.put_(fij, new)
        g.addcmul_(Ki - K.index_select(0, j), t[:, None])
        up_s.put_(fij, torch.where(new < 0, e2, torch.where(new < U_ij, -e2, minus_inf)))
        low_s.put_(fij, torch.where(new > 0, -e2, torch.where(new > -U_ij, e2, plus_inf)))
        moved += active.to(torch.int64)
    return moved
