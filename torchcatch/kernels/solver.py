"""Working-set solver for the epsilon-SVR dual, batched over outputs that share one kernel matrix.

The dual is libsvm's (Chang and Lin 2011, sec. 4.1; Fan, Chen and Lin 2005): with 2N variables
``alpha, alpha*`` in ``[0, C]``,

    min_{alpha, alpha*}  1/2 (alpha - alpha*)^T K (alpha - alpha*) + eps 1^T (alpha + alpha*) - y^T (alpha - alpha*)
    s.t.                 1^T (alpha - alpha*) = 0.

At an optimum ``alpha_i alpha*_i = 0``, so the solver keeps one coefficient per sample,
``beta = alpha - alpha*`` in ``[-C, C]``, and the smooth gradient ``g = K beta - y``; libsvm's gradient of the
2N problem is ``g + eps`` for ``alpha`` and ``eps - g`` for ``alpha*``.

Stopping rule and intercept are libsvm's: with ``v_t = -y_t G_t``, stop when
``max_{I_up} v - min_{I_low} v < tol``, and ``b = -rho`` with ``rho`` the mean of ``y_t G_t`` over free variables
(the midpoint of the feasible interval when none is free).

Each iteration is one SMO step per output (second-order working-set selection, WSS 2 of Fan, Chen and
Lin 2005, then the exact two-variable minimization), done for all D outputs at once with vectorized ops
on a precomputed kernel matrix; an output that meets the tolerance is masked and stops moving. In the
coefficient form every pair step is a transfer ``beta_i += t, beta_j -= t`` clipped to the boxes of the two
chosen variables, which is exactly libsvm's update.
"""

from __future__ import annotations

import dataclasses

import torch

# libsvm's TAU: the curvature used when a pair's kernel curvature is not positive.
TAU = 1e-12


@dataclasses.dataclass
class SolverInfo:
    """What one call to :meth:`SVRSolver.step` reports; tensors are per output, shape ``(D,)``.

    Attributes:
        iterations: total working-set iterations done so far (the slowest output's count).
        objective: libsvm's dual objective (the minimized form) per output.
        kkt_violation: ``max_{I_up} v - min_{I_low} v`` per output; converged where it is below ``tol``.
        n_support: number of samples with ``beta != 0`` per output.
        converged: every output met the tolerance.
        status: ``"converged"``, ``"running"`` or ``"max_iter"``.
    """

    iterations: int
    objective: torch.Tensor
    kkt_violation: torch.Tensor
    n_support: torch.Tensor
    converged: bool
    status: str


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


class SVRSolver:
    """A resumable dual solver: ``step(n)`` runs ``n`` working-set iterations for all outputs at once.

    Args:
        K: (N, N) kernel matrix, float64.
        Y: (D, N) targets, float64.
        C: box bound.
        epsilon: tube half-width.
        tol: libsvm's ``eps``: KKT tolerance of the stopping rule.
        max_iter: SMO steps per output that :meth:`step` may take in all; the status says "max_iter" after.
    """

    def __init__(
        self,
        K: torch.Tensor,
        Y: torch.Tensor,
        C: float,
        epsilon: float,
        tol: float,
        max_iter: int,
    ) -> None:
        self.K = K
        self.Y = Y
        self.C = float(C)
        self.epsilon = float(epsilon)
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        D, N = Y.shape
        self.N, self.D = N, D
        self.QD = torch.diagonal(K).clone()
        self.beta = torch.zeros(D, N, dtype=K.dtype, device=K.device)
        self.g = -Y.clone()  # K beta - y at beta = 0
        self.iterations = 0
        self._up, self._low = self._shifts(self.beta)
        # SMO steps taken per output; a converged output is masked and stops counting, as libsvm stops
        self.steps = torch.zeros(D, dtype=torch.int64, device=K.device)

    # ----------------------------------------------------------------------------------------------
    # libsvm's optimality quantities
    # ----------------------------------------------------------------------------------------------
    def _up_low(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Per sample, the largest ``v`` among its I_up variables and the smallest among its I_low ones.

        Returns ``(up, low, up_is_star, low_is_star)``, each (D, N); ``*_is_star`` tells whether the extreme
        variable is ``alpha*`` (sign y = -1) rather than ``alpha`` (y = +1).
        """
        b, C, e = self.beta, self.C, self.epsilon
        v_a = -self.g - e  # v of alpha_i
        v_s = -self.g + e  # v of alpha*_i
        inf = torch.full_like(b, float("inf"))
        # alpha* in I_up iff alpha* > 0 (beta < 0), alpha in I_up iff alpha < C (beta < C); v_s > v_a.
        up_is_star = b < 0
        up = torch.where(up_is_star, v_s, torch.where(b < C, v_a, -inf))
        # alpha in I_low iff alpha > 0 (beta > 0), alpha* in I_low iff alpha* < C (beta > -C); v_a < v_s.
        low_is_star = b <= 0
        low = torch.where(b > 0, v_a, torch.where(b > -C, v_s, inf))
        return up, low, up_is_star, low_is_star

    def kkt_violation(self) -> torch.Tensor:
        """``max_{I_up} v - min_{I_low} v`` per output, (D,)."""
        up, low, _, _ = self._up_low()
        return up.amax(1) - low.amin(1)

    def objective(self) -> torch.Tensor:
        """libsvm's dual objective ``1/2 beta^T K beta - y^T beta + eps |beta|_1`` per output, (D,)."""
        return 0.5 * (self.beta * (self.g - self.Y)).sum(1) + self.epsilon * self.beta.abs().sum(1)

    def intercept(self) -> torch.Tensor:
        """libsvm's intercept ``b = -rho`` per output (``calculate_rho``), (D,)."""
        b, C, e = self.beta, self.C, self.epsilon
        yG_a = self.g + e  # y_t G_t of alpha_i
        yG_s = self.g - e  # y_t G_t of alpha*_i
        a_up, a_low = b >= C, b <= 0
        s_up, s_low = b <= -C, b >= 0
        a_free, s_free = ~(a_up | a_low), ~(s_up | s_low)
        inf = float("inf")
        # ub: alpha (y=+1) at lower bound, alpha* (y=-1) at upper bound; lb: the other two.
        ub = torch.minimum(torch.where(a_low, yG_a, inf).amin(1), torch.where(s_up, yG_s, inf).amin(1))
        lb = torch.maximum(torch.where(a_up, yG_a, -inf).amax(1), torch.where(s_low, yG_s, -inf).amax(1))
        n_free = a_free.sum(1) + s_free.sum(1)
        sum_free = torch.where(a_free, yG_a, 0.0).sum(1) + torch.where(s_free, yG_s, 0.0).sum(1)
        rho = torch.where(n_free > 0, sum_free / n_free.clamp_min(1), 0.5 * (ub + lb))
        return -rho

    # ----------------------------------------------------------------------------------------------
    # iteration: WSS 2 and libsvm's two-variable update, for all outputs at once
    # ----------------------------------------------------------------------------------------------
    def _shifts(self, beta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``v + g`` of each sample's extreme I_up and I_low variable, so that ``up = up_shift - g``.

        I_up: ``alpha*`` if ``beta < 0`` (v = -g + eps), else ``alpha`` if ``beta < C`` (v = -g - eps), else none.
        I_low: ``alpha`` if ``beta > 0`` (v = -g - eps), else ``alpha*`` if ``beta > -C`` (v = -g + eps), else none.
        """
        e, C, inf = self.epsilon, self.C, float("inf")
        up = torch.full_like(beta, -e)
        up[beta < 0] = e
        up[beta >= C] = -inf
        low = torch.full_like(beta, e)
        low[beta > 0] = -e
        low[beta <= -C] = inf
        return up, low

    def step(self, n_iter: int = 1, check_every: int = 64) -> SolverInfo:
        """Run up to ``n_iter`` iterations on the outputs not yet converged.

        One iteration is one libsvm SMO step per output: second-order working-set selection of a pair
        ``(i, j)`` (Fan, Chen and Lin 2005, WSS 2) and the exact minimization over it. An output whose
        violation is below ``tol`` is masked and no longer moves, as libsvm would have stopped there.

        Args:
            n_iter: iterations to run at most.
            check_every: iterations between host synchronizations that test whether all outputs are done.
        """
        C, e = self.C, self.epsilon
        beta, g, K, QD = self.beta, self.g, self.K, self.QD
        up_s, low_s = self._up, self._low
        n_iter = min(int(n_iter), self.max_iter - self.iterations)
        for it in range(n_iter):
            Gmax, i = (up_s - g).max(1)
            Ki = K.index_select(0, i)
            # grad_diff = Gmax - v_j for I_low candidates; 0 (never chosen) where it is not positive
            gd = (g - low_s).add_(Gmax[:, None]).clamp_min_(0.0)
            quad = (QD + QD[i][:, None]).sub_(Ki, alpha=2.0).clamp_min_(TAU)
            score, j = (gd * gd).div_(quad).max(1)  # = -obj_diff of libsvm; max score = min obj_diff
            gap = Gmax + (g - low_s).amax(1)
            active = (gap >= self.tol) & (score > 0)
            ij = torch.stack([i, j], 1)
            b_ij = beta.gather(1, ij)
            g_ij = g.gather(1, ij)
            # variable i is alpha (s = +1) unless beta_i < 0; variable j is alpha if beta_j > 0, else alpha*
            s_i = 1.0 - 2.0 * (b_ij[:, 0] < 0)
            s_j = 2.0 * (b_ij[:, 1] > 0) - 1.0
            Kij = Ki.gather(1, j[:, None]).squeeze(1)
            # both variables move along beta_i += t, beta_j -= t (the equality constraint)
            curv = (QD[i] + QD[j] - 2.0 * Kij).clamp_min(TAU)
            t = ((g_ij[:, 1] + s_j * e) - (g_ij[:, 0] + s_i * e)) / curv
            # each variable stays on its own side of zero and inside [-C, C]: its box in libsvm
            lo_i, hi_i = (s_i - 1.0) * (0.5 * C), (s_i + 1.0) * (0.5 * C)
            lo_j, hi_j = (s_j - 1.0) * (0.5 * C), (s_j + 1.0) * (0.5 * C)
            t_lo = torch.maximum(lo_i - b_ij[:, 0], b_ij[:, 1] - hi_j)
            t_hi = torch.minimum(hi_i - b_ij[:, 0], b_ij[:, 1] - lo_j)
            t = torch.minimum(torch.maximum(t, t_lo), t_hi) * active
            # a clipped variable lands exactly on its bound, as libsvm assigns it (alpha_status depends on it)
            new_i = b_ij[:, 0] + t
            new_i = torch.where(
                t == hi_i - b_ij[:, 0], hi_i, torch.where(t == lo_i - b_ij[:, 0], lo_i, new_i)
            )
            new_j = b_ij[:, 1] - t
            new_j = torch.where(
                t == b_ij[:, 1] - lo_j, lo_j, torch.where(t == b_ij[:, 1] - hi_j, hi_j, new_j)
            )
            new_ij = torch.stack([new_i, new_j], 1)
            new_ij = torch.where(active[:, None], new_ij, b_ij)
            beta.scatter_(1, ij, new_ij)
            g.addcmul_(Ki - K.index_select(0, j), t[:, None])
            u, l = self._shifts(new_ij)
            up_s.scatter_(1, ij, u)
            low_s.scatter_(1, ij, l)
            self.steps += active
            if (it + 1) % check_every == 0 and not bool(active.any()):
                break
        self.iterations = int(self.steps.max())
        return self.info()

    def info(self) -> SolverInfo:
        viol = self.kkt_violation()
        converged = bool((viol < self.tol).all())
        status = "converged" if converged else ("max_iter" if self.iterations >= self.max_iter else "running")
        return SolverInfo(
            iterations=self.iterations,
            objective=self.objective(),
            kkt_violation=viol,
            n_support=(self.beta != 0).sum(1),
            converged=converged,
            status=status,
        )
