"""SEDS: a stable estimator of dynamical systems (Khansari-Zadeh and Billard, IEEE T-RO 2011).

A GMM over ``[x; x_dot]`` read through GMR gives a velocity field. SEDS keeps only fields that are
globally asymptotically stable at the attractor: every component's regression passes through the
attractor (``b_k = 0``) and has a negative definite symmetric part (``A_k + A_k^T < 0``), so
``V(x) = |x - x*|^2`` decreases along every trajectory. Here the zero offsets hold by construction
(:class:`~torchcatch.ds.gmr.ZeroBiasGMR`) and the definiteness constraints are enforced by an
augmented Lagrangian over all mixture parameters, with L-BFGS as the inner optimizer.
"""

from __future__ import annotations

import dataclasses
import enum
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.optim  # imported up front: the first import takes seconds and would count against a fit

from torchcatch.ds._em import fit_gmm, log_joint
from torchcatch.ds.gmr import ZeroBiasGMR
from torchcatch.exceptions import ConvergenceError, DataError, ShapeError, unknown
from torchcatch.io import load_model, save_model

__all__ = ["SEDS", "Objective", "ALStepInfo", "FitInfo", "SEDSSolver", "prepare_demonstrations"]

ArrayLike = torch.Tensor | np.ndarray


class Objective(str, enum.Enum):
    """What the augmented Lagrangian minimizes."""

    LIKELIHOOD = "likelihood"  # negative mean joint log-likelihood of [x; x_dot]
    MSE = "mse"  # mean squared velocity error of the GMR, in normalized units

    @classmethod
    def resolve(cls, value: str | Objective) -> Objective:
        try:
            return cls(value)
        except ValueError:
            raise unknown("objective", value, [m.value for m in cls]) from None


@dataclasses.dataclass
class ALStepInfo:
    """What one outer iteration of the augmented Lagrangian reports.

    Attributes:
        iteration: outer iterations done so far.
        objective: the objective (negative log-likelihood or MSE, normalized units).
        lagrangian: objective plus multiplier and penalty terms after the inner solve.
        violation: worst constraint violation ``max_k max(0, c_k)``, ``c_k = lambda_max + margin``.
        max_eigenvalue: the largest eigenvalue of ``(A_k + A_k^T) / 2`` over components (must be < 0).
        multipliers: (K,) Lagrange multipliers after the update.
        penalty: penalty weight after the update.
        inner_iterations: L-BFGS iterations of this outer iteration.
        converged: feasible and the objective stopped changing.
    """

    iteration: int
    objective: float
    lagrangian: float
    violation: float
    max_eigenvalue: float
    multipliers: torch.Tensor
    penalty: float
    inner_iterations: int
    converged: bool


@dataclasses.dataclass
class FitInfo:
    """Result of :meth:`SEDS.fit`.

    Attributes:
        status: ``"converged"`` or ``"max_iterations"`` (then the model may violate its constraints).
        iterations: outer iterations.
        objective: final objective (normalized units).
        violation: worst constraint violation (0 when every ``c_k <= 0``).
        max_eigenvalue: the largest eigenvalue of ``(A_k + A_k^T) / 2`` (stable when < 0).
        seconds: wall-clock time of the fit, initialization included.
    """

    status: str
    iterations: int
    objective: float
    violation: float
    max_eigenvalue: float
    seconds: float

    @property
    def converged(self) -> bool:
        return self.status == "converged"


def _as_tensor(value: ArrayLike, name: str) -> torch.Tensor:
    try:
        t = torch.as_tensor(value)
    except (TypeError, ValueError, RuntimeError) as err:
        raise DataError(f"{name}: expected an array or tensor, got {type(value).__name__}") from err
    if not (t.is_floating_point() or t.dtype in (torch.int32, torch.int64)):
        raise DataError(f"{name}: expected real numbers, got dtype {t.dtype}")
    return t.detach().to(torch.float64)


def prepare_demonstrations(
    x: ArrayLike | Sequence[ArrayLike],
    x_dot: ArrayLike | Sequence[ArrayLike],
    attractor: ArrayLike | None = None,
    end_tolerance: float = 0.02,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Check demonstrations and stack them.

    Args:
        x: (N, d) positions, or a list of (T_i, d) demonstrations.
        x_dot: velocities, same layout as ``x``.
        attractor: (d,) target; default: the mean of the demonstrations' last points.
        end_tolerance: a demonstration must end within this distance of the attractor, relative to the
            largest distance of any sample from it.

    Returns:
        ``(x (N, d), x_dot (N, d), attractor (d,))`` in float64.

    Raises:
        ShapeError: mismatched shapes or a wrong number of dimensions.
        DataError: NaN or infinite values, or a demonstration that does not end at the attractor.
    """
    as_list = isinstance(x, (list, tuple))
    if as_list != isinstance(x_dot, (list, tuple)):
        raise ShapeError("x and x_dot must both be arrays or both be lists of demonstrations")
    xs = [_as_tensor(v, f"x[{i}]") for i, v in enumerate(x)] if as_list else [_as_tensor(x, "x")]
    vs = (
        [_as_tensor(v, f"x_dot[{i}]") for i, v in enumerate(x_dot)]
        if as_list
        else [_as_tensor(x_dot, "x_dot")]
    )
    if len(xs) != len(vs):
        raise ShapeError(f"got {len(xs)} position demonstrations but {len(vs)} velocity demonstrations")
    if not xs:
        raise DataError("no demonstrations given")
    dim = xs[0].shape[-1] if xs[0].ndim == 2 else None
    for i, (xi, vi) in enumerate(zip(xs, vs, strict=True)):
        tag = f" (demonstration {i})" if as_list else ""
        if xi.ndim != 2 or vi.ndim != 2:
            raise ShapeError(f"x and x_dot must be (N, d){tag}, got {tuple(xi.shape)} and {tuple(vi.shape)}")
        if xi.shape != vi.shape:
            raise ShapeError(f"x and x_dot shapes differ{tag}: {tuple(xi.shape)} vs {tuple(vi.shape)}")
        if xi.shape[-1] != dim:
            raise ShapeError(f"every demonstration must have d={dim} columns{tag}, got {xi.shape[-1]}")
        if xi.shape[0] < 2:
            raise DataError(f"a demonstration needs at least 2 samples{tag}, got {xi.shape[0]}")
        if not (torch.isfinite(xi).all() and torch.isfinite(vi).all()):
            raise DataError(f"x and x_dot must be finite{tag}; found NaN or inf")
    ends = torch.stack([xi[-1] for xi in xs])
    if attractor is None:
        target = ends.mean(dim=0)
    else:
        target = _as_tensor(attractor, "attractor").reshape(-1)
        if target.shape != (dim,):
            raise ShapeError(f"attractor: expected shape ({dim},), got {tuple(target.shape)}")
        if not torch.isfinite(target).all():
            raise DataError("attractor must be finite; found NaN or inf")
    x_all, v_all = torch.cat(xs), torch.cat(vs)
    extent = (x_all - target).norm(dim=-1).max().clamp_min(1e-12)
    gaps = (ends - target).norm(dim=-1) / extent
    worst = int(gaps.argmax())
    if gaps[worst] > end_tolerance:
        which = f"demonstration {worst}" if as_list else "the last sample"
        raise DataError(
            f"{which} ends {gaps[worst].item():.3g} (relative to the data extent) from the attractor "
            f"{target.tolist()}; demonstrations must end within end_tolerance={end_tolerance}"
        )
    return x_all, v_all, target


class SEDS(ZeroBiasGMR):
    """Stable estimator of dynamical systems (Khansari-Zadeh and Billard 2011; paper section II-C).

    ``x_dot = sum_k h_k(x) A_k (x - x*)`` with ``A_k = Sigma_k^{x_dot x} (Sigma_k^{x x})^{-1}``,
    ``b_k = 0`` and ``A_k + A_k^T`` negative definite for every k, hence globally asymptotically
    stable at the attractor ``x*``. The paper uses it for the hand position, the hand orientation
    (scaled axis-angle) and, inside CDS, the fingers (Algorithm 1).

    Fitting: EM on ``[x; x_dot]``, a feasible start (each ``A_k`` refitted by responsibility-weighted
    least squares projected onto the constraints), then an augmented Lagrangian over all parameters
    (priors as logits, input means, Cholesky factors) for the inequality constraints
    ``c_k = lambda_max((A_k + A_k^T) / 2) + margin <= 0``.

    Args:
        n_components: number of Gaussians K.
        objective: ``"likelihood"`` or ``"mse"``.
        margin: required distance of every ``lambda_max`` below zero, normalized units (velocities and
            positions each divided by their RMS).
        max_outer: outer (multiplier) iterations at most.
        max_inner: L-BFGS iterations per outer iteration.
        penalty: initial penalty weight mu.
        penalty_growth: factor on mu when the violation did not shrink enough.
        penalty_max: mu is not grown beyond this.
        feasibility_tol: largest violation accepted as feasible (must be below ``margin``).
        objective_tol: relative change of the objective below which the fit has converged.
        direction_weight: weight of the directional error ``mean(1 - cos angle(f(x), x_dot))`` added to
            the objective (0: the plain objective). The directional error is scale-free, so it weighs the
            slow samples near the attractor as much as the fast ones, which the MSE neglects.
        em_iters: EM iterations of the initialization.
        end_tolerance: see :func:`prepare_demonstrations`.
        seed: seeds the EM initialization.
    """

    def __init__(
        self,
        n_components: int,
        objective: str | Objective = "likelihood",
        margin: float = 1e-3,
        max_outer: int = 30,
        max_inner: int = 100,
        penalty: float = 10.0,
        penalty_growth: float = 10.0,
        penalty_max: float = 1e8,
        feasibility_tol: float = 1e-4,
        objective_tol: float = 1e-6,
        direction_weight: float = 0.0,
        em_iters: int = 200,
        end_tolerance: float = 0.02,
        seed: int = 0,
    ) -> None:
        super().__init__(n_components)
        self.objective = Objective.resolve(objective)
        for name, value in (("margin", margin), ("penalty", penalty), ("feasibility_tol", feasibility_tol)):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        if feasibility_tol >= margin:
            raise ValueError(f"feasibility_tol={feasibility_tol} must be below margin={margin}")
        if penalty_growth <= 1:
            raise ValueError(f"penalty_growth must be > 1, got {penalty_growth!r}")
        if not direction_weight >= 0:
            raise ValueError(f"direction_weight must be >= 0, got {direction_weight!r}")
        if max_outer < 1 or max_inner < 1:
            raise ValueError(f"max_outer and max_inner must be >= 1, got {max_outer} and {max_inner}")
        self.margin = float(margin)
        self.max_outer, self.max_inner = int(max_outer), int(max_inner)
        self.penalty, self.penalty_growth, self.penalty_max = (
            float(penalty),
            float(penalty_growth),
            penalty_max,
        )
        self.feasibility_tol, self.objective_tol = float(feasibility_tol), float(objective_tol)
        self.direction_weight = float(direction_weight)
        self.em_iters, self.end_tolerance, self.seed = int(em_iters), float(end_tolerance), int(seed)
        self.fit_info: FitInfo | None = None

    def options(self) -> dict[str, Any]:
        """The constructor arguments (stored in model files)."""
        return {
            "n_components": self.n_components,
            "objective": self.objective.value,
            "margin": self.margin,
            "max_outer": self.max_outer,
            "max_inner": self.max_inner,
            "penalty": self.penalty,
            "penalty_growth": self.penalty_growth,
            "penalty_max": self.penalty_max,
            "feasibility_tol": self.feasibility_tol,
            "objective_tol": self.objective_tol,
            "direction_weight": self.direction_weight,
            "em_iters": self.em_iters,
            "end_tolerance": self.end_tolerance,
            "seed": self.seed,
        }

    @property
    def dim(self) -> int:
        return self.d_in

    @property
    def attractor(self) -> torch.Tensor:
        """x*, (d,)."""
        return self.origin

    # ------------------------------------------------------------------ constraints
    def max_eigenvalues(self) -> torch.Tensor:
        """``lambda_max((A_k + A_k^T) / 2)`` in normalized units, (K,); differentiable."""
        a = self.gains_normalized()
        return torch.linalg.eigvalsh(0.5 * (a + a.transpose(-1, -2)))[:, -1]

    def check_constraints(self) -> torch.Tensor:
        """Raise unless every ``A_k + A_k^T`` is negative definite.

        Returns:
            (K,) the largest eigenvalue of each ``(A_k + A_k^T) / 2``, physical units.

        Raises:
            NotFittedError: the model has not been fitted or loaded.
            ConvergenceError: a component has an eigenvalue >= 0 (the DS may not be stable).
        """
        self._check_input(torch.zeros(self.d_in, dtype=torch.float64))
        with torch.no_grad():
            lam = self.max_eigenvalues()
        bad = torch.nonzero(~(lam < 0)).flatten().tolist()  # also catches NaN
        if bad:
            worst = lam[bad].max().item()
            raise ConvergenceError(
                f"SEDS stability constraint violated: component(s) {bad} have lambda_max((A_k + A_k^T)/2) "
                f"up to {worst:.3g} (normalized units); every eigenvalue must be < 0"
            )
        return lam * (self.out_scale / self.in_scale)

    # ------------------------------------------------------------------ fitting
    def make_solver(
        self,
        x: ArrayLike | Sequence[ArrayLike],
        x_dot: ArrayLike | Sequence[ArrayLike],
        attractor: ArrayLike | None = None,
    ) -> SEDSSolver:
        """Check the data, initialize from EM and return the augmented-Lagrangian solver.

        Args:
            x: (N, d) positions or a list of (T_i, d) demonstrations.
            x_dot: velocities in the same layout.
            attractor: (d,) target; default: the mean of the demonstrations' last points.

        Returns:
            A :class:`SEDSSolver`; each ``step()`` is one outer iteration.
        """
        x_all, v_all, target = prepare_demonstrations(x, x_dot, attractor, self.end_tolerance)
        if x_all.shape[0] < 2 * self.n_components:
            raise DataError(
                f"need at least {2 * self.n_components} samples for {self.n_components} components"
            )
        dim = x_all.shape[1]
        dev = self.in_scale.device
        self._allocate(dim, dim)
        rel = x_all - target
        self.origin = target.to(dev)
        self.in_scale = rel.pow(2).sum(-1).mean().sqrt().clamp_min(1e-12).to(dev)
        self.out_scale = v_all.pow(2).sum(-1).mean().sqrt().clamp_min(1e-12).to(dev)
        z, w = (rel / self.in_scale).to(dev), (v_all / self.out_scale).to(dev)
        data = torch.cat([z, w], -1)
        priors, means, covs = fit_gmm(data, self.n_components, self.seed, self.em_iters)
        joint = log_joint(data, priors, means, covs)
        resp = torch.softmax(joint, dim=-1)
        self._init_from_responsibilities(z, w, priors, resp, lambda a: self._project_gain(a, 2 * self.margin))
        self.fitted = torch.ones((), dtype=torch.bool, device=dev)
        return SEDSSolver(self, z, w)

    def _project_gain(self, a: torch.Tensor, margin: float) -> torch.Tensor:
        """Nearest (Frobenius) gains with ``lambda_max((A + A^T)/2) <= -margin``: clip the symmetric part."""
        sym, skew = 0.5 * (a + a.transpose(-1, -2)), 0.5 * (a - a.transpose(-1, -2))
        lam, vec = torch.linalg.eigh(sym)
        return vec @ torch.diag_embed(lam.clamp_max(-margin)) @ vec.transpose(-1, -2) + skew

    def fit(
        self,
        x: ArrayLike | Sequence[ArrayLike],
        x_dot: ArrayLike | Sequence[ArrayLike],
        attractor: ArrayLike | None = None,
    ) -> FitInfo:
        """Fit on demonstrations of any dimension.

        Args:
            x: (N, d) positions or a list of (T_i, d) demonstrations ending at the attractor.
            x_dot: velocities in the same layout.
            attractor: (d,) target; default: the mean of the demonstrations' last points.

        Returns:
            :class:`FitInfo` with the status and the worst constraint violation. A fit that stops
            at ``max_outer`` returns status ``"max_iterations"`` and keeps the best feasible iterate
            if one was better than the last; if none was feasible the model may violate its
            constraints and :meth:`save` refuses it.
        """
        t0 = time.perf_counter()
        solver = self.make_solver(x, x_dot, attractor)
        info = None
        for _ in range(self.max_outer):
            info = solver.step()
            if info.converged:
                break
        return self.finish_fit(solver, info, t0)

    def finish_fit(self, solver: Any, info: Any, t0: float) -> FitInfo:
        """End a fit run through ``make_solver``/``step``: keep the best iterate if the last one is worse
        and unconverged, and record :attr:`fit_info` (worst constraint violation included).

        Args:
            solver: the solver from :meth:`make_solver`.
            info: its last step's info.
            t0: ``time.perf_counter()`` at the start of the fit.
        """
        objective = info.objective
        if not info.converged and info.objective > solver.best_objective and solver.restore_best():
            objective = solver.best_objective
        with torch.no_grad():
            lam = float(self.max_eigenvalues().max())
        self.fit_info = FitInfo(
            status="converged" if info.converged else "max_iterations",
            iterations=info.iteration,
            objective=objective,
            violation=max(0.0, lam + self.margin),
            max_eigenvalue=lam,
            seconds=time.perf_counter() - t0,
        )
        return self.fit_info

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path, meta: dict[str, Any] | None = None) -> Path:
        """Check the constraints, then write a ``"seds"`` model file.

        Raises:
            ConvergenceError: the constraints are violated; nothing is written.
        """
        self.check_constraints()
        info = dataclasses.asdict(self.fit_info) if self.fit_info is not None else None
        tensors = {k: v for k, v in self.state_dict().items() if k != "fitted"}
        return save_model(
            path, tensors, "seds", self.options(), {"dim": self.d_in, "fit": info, **(meta or {})}
        )

    @classmethod
    def load(cls, path: str | Path) -> SEDS:
        """Read a model written by :meth:`save` (and check its constraints again)."""
        tensors, header = load_model(path, "seds")
        model = cls(**header["config"])
        dim = int(header["meta"]["dim"])
        model._allocate(dim, dim)
        model.load_state_dict({**tensors, "fitted": torch.ones((), dtype=torch.bool)})
        model.check_constraints()
        return model


def direction_error(
    pred: torch.Tensor, target: torch.Tensor, dim: int = -1, eps: float = 1e-6
) -> torch.Tensor:
    """``mean_n (1 - cos angle(pred_n, target_n))``, smooth where a vector vanishes.

    Args:
        pred: (N, d) predicted velocities (or (d, N) with ``dim=0``).
        target: demonstrated velocities, same shape.
        dim: the coordinate dimension.
        eps: added under the square root of the norms (keeps the gradient finite at 0).

    Returns:
        Scalar in [0, 2].
    """
    dot = (pred * target).sum(dim)
    norms = (pred.pow(2).sum(dim) + eps * eps).sqrt() * (target.pow(2).sum(dim) + eps * eps).sqrt()
    return (1 - dot / norms).mean()


class SEDSSolver:
    """Augmented Lagrangian for the SEDS inequality constraints; one :meth:`step` = one outer iteration.

    Each step minimizes ``J(theta) + sum_k ((max(0, lambda_k + mu c_k))^2 - lambda_k^2) / (2 mu)`` with
    L-BFGS (strong Wolfe line search, at most ``max_inner`` iterations), then updates
    ``lambda_k <- max(0, lambda_k + mu c_k)`` and multiplies ``mu`` by ``penalty_growth`` when two
    infeasible iterates in a row did not cut the worst violation by 4.
    ``J`` is the MSE or the negative log-likelihood, plus ``direction_weight`` times
    :func:`direction_error`; the GMR velocity is computed here in a (K, N) layout that is faster on CPU
    than the model's own (N, K) one (same values and gradients).

    Args:
        model: the SEDS being fitted (initialized by :meth:`SEDS.make_solver`).
        z: (N, d) normalized positions relative to the attractor.
        w: (N, d) normalized velocities.
    """

    def __init__(self, model: SEDS, z: torch.Tensor, w: torch.Tensor) -> None:
        self.model, self.z, self.w = model, z, w
        self._zt, self._wt = z.T.contiguous(), w.T.contiguous()  # (d, N): see _predict
        self.multipliers = torch.zeros(model.n_components, dtype=z.dtype, device=z.device)
        self.penalty = model.penalty
        self.iteration = 0
        self._ref_violation = float("inf")
        self._prev_objective = float("inf")
        self.best_objective = float("inf")
        self.best_state: dict[str, torch.Tensor] | None = None  # best feasible iterate so far
        self._params = [model.logits, model.mu_in, model.chol_raw]
        # One L-BFGS for the whole solve: its curvature pairs mostly describe the objective, which does
        # not change between outer iterations, so keeping them saves the inner solver a restart.
        self._optimizer = torch.optim.LBFGS(
            self._params,
            lr=1.0,
            max_iter=model.max_inner,
            tolerance_grad=1e-9,
            tolerance_change=1e-12,
            history_size=20,
            line_search_fn="strong_wolfe",
        )

    def _predict(self) -> torch.Tensor:
        """The GMR velocity at the training inputs, (d, N), normalized units.

        The same function as ``ZeroBiasGMR._predict_normalized``, computed in a (K, N) layout: a
        softmax (and its backward) over a contiguous K axis of length ~6 is about 10x slower on CPU
        than over the leading axis, and it dominated the inner iterations.
        """
        m = self.model
        d = m.d_in
        chol = m.cholesky()
        l11 = chol[:, :d, :d]
        diff = self._zt[None] - m.mu_in[:, :, None]  # (K, d, N)
        sol = torch.linalg.solve_triangular(l11, diff, upper=False)
        log_det = torch.log(torch.diagonal(l11, dim1=-2, dim2=-1)).sum(-1)
        log_w = -0.5 * sol.pow(2).sum(1) - log_det[:, None] + torch.log_softmax(m.logits, dim=0)[:, None]
        h = torch.softmax(log_w, dim=0)  # (K, N); the constant of the Gaussians cancels here
        return (h[:, None, :] * (m._gains(chol) @ self._zt)).sum(0)

    def objective(self) -> torch.Tensor:
        """The fit objective (MSE or negative log-likelihood, plus the weighted directional error)."""
        m = self.model
        pred = None
        if m.objective is Objective.MSE:
            pred = self._predict()
            value = (pred - self._wt).pow(2).sum(0).mean()
        else:
            value = -m._mean_log_likelihood(self.z, self.w)
        if m.direction_weight > 0:
            pred = self._predict() if pred is None else pred
            value = value + m.direction_weight * direction_error(pred, self._wt, dim=0)
        return value

    def constraints(self) -> torch.Tensor:
        """``c_k = lambda_max((A_k + A_k^T)/2) + margin``, (K,); feasible when all <= 0."""
        return self.model.max_eigenvalues() + self.model.margin

    def lagrangian(self) -> torch.Tensor:
        c = self.constraints()
        lam, mu = self.multipliers, self.penalty
        return self.objective() + ((lam + mu * c).clamp_min(0).pow(2) - lam.pow(2)).sum() / (2 * mu)

    def step(self) -> ALStepInfo:
        opt = self._optimizer
        before = int(opt.state[self._params[0]].get("n_iter", 0))

        def closure() -> torch.Tensor:
            opt.zero_grad()
            value = self.lagrangian()
            value.backward()
            return value

        opt.step(closure)
        inner = int(opt.state[self._params[0]].get("n_iter", 0)) - before
        with torch.no_grad():
            lagrangian = float(self.lagrangian())
            objective = float(self.objective())
            c = self.constraints()
            violation = float(c.clamp_min(0).max())
            self.multipliers = (self.multipliers + self.penalty * c).clamp_min(0)
        feasible = violation <= self.model.feasibility_tol
        # mu grows when an infeasible iterate has not cut the violation of the last infeasible one by 4;
        # feasible iterates in between do not reset that reference, or the iterates could alternate
        # between slightly infeasible and feasible forever with mu stuck.
        if not feasible:
            if violation > 0.25 * self._ref_violation:
                self.penalty = min(self.penalty * self.model.penalty_growth, self.model.penalty_max)
            self._ref_violation = violation
        change = abs(objective - self._prev_objective) / max(abs(objective), 1e-12)
        converged = feasible and change <= self.model.objective_tol
        if feasible and objective < self.best_objective:
            self.best_objective = objective
            self.best_state = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
        self._prev_objective = objective
        self.iteration += 1
        return ALStepInfo(
            iteration=self.iteration,
            objective=objective,
            lagrangian=lagrangian,
            violation=violation,
            max_eigenvalue=float(c.max()) - self.model.margin,
            multipliers=self.multipliers.clone(),
            penalty=self.penalty,
            inner_iterations=inner,
            converged=converged,
        )

    def restore_best(self) -> bool:
        """Load the best feasible iterate into the model; False if there was none."""
        if self.best_state is None:
            return False
        self.model.load_state_dict(self.best_state)
        return True
