"""The catch planner: the best catching pose eta* and time t* along a forecast flight (paper, II-B3).

At every time slice t of the forecast, the graspable-space mixture (object frame) is moved to the
predicted object pose (eq. 5-7), multiplied with the reachable-space mixture (eq. 8-10), and the
joint density is climbed from the product component closest to the current hand pose (eq. 11),
with the two orientation columns re-orthonormalized at every step and the palm constraint of
eq. 12 enforced by projection. All T slices are solved at once; the only Python loop is over the
ascent steps.

How the work is kept small (the planner runs at every new measurement):

- The joint density is ``f_t(eta) = p_grasp(Omega_t^T (eta - P_t)) * p_reach(eta)``; it equals the
  sum of the J = K x L product components of eq. 8-10 (up to the constant normalizer), so the
  ascent evaluates K + L Gaussians per step instead of K x L. The responsibilities of a product
  component factor, ``w_kl = r_k r_l``, and the precisions add, ``Lambda_kl = Lambda'_k + Lambda_l``,
  so the mean-shift quadratic of eq. 11 (the gradient with the responsibilities frozen) has
  ``A = sum_k r_k Lambda'_k + sum_l r_l Lambda_l`` and ``b = sum_k r_k Lambda'_k mu'_k +
  sum_l r_l Lambda_l mu_l``. Each step maximizes it in the tangent space of the pose manifold (a
  6 x 6 Gauss-Newton solve, :func:`tangent_step`) and retracts with Gram-Schmidt: projecting the
  unconstrained maximizer A^-1 b, the paper's "suboptimal but feasible" step, lands far from the
  constrained optimum with the anisotropic precisions of 9-D pose data.
  The grasp Gaussians are evaluated in the object frame (``Lambda'_k = Omega Lambda_k Omega^T``), so
  their precisions and Cholesky factors are computed once, never per slice.
- Per call the cost is the number of small torch ops, not flops (T x (K + L) x 9 is tiny), so the
  search (:func:`_search`) is written as few large ones: each step is one GEMM to build the
  tangent basis J (its entries are linear in [eta; 1]), one batched 10 x 10 product into the object
  frame (the augmented map ``M = [[Omega^T, -Omega^T P], [0, 1]]``, built once per call), four
  GEMMs for the K + L log-densities, two for the mean-shift sums (kept as augmented quadratics
  ``[[Lambda, -Lambda mu], [., 0]]``, so ``M^T Q M`` moves them to the robot frame), four batched
  products giving ``J^T A J`` and ``J^T (A eta - b)`` together, one 6 x 6 solve, and Gram-Schmidt
  plus the palm projection in plain arithmetic (:func:`_retract`, no trigonometry). Input checks
  and the final choice run in NumPy on views of the tensors. The ascent stops early when no slice
  moves by more than ``tol``.
- Product components are formed explicitly (eq. 8-10, one 9 x 9 Cholesky each) only to choose the
  start of the ascent. Pruning keeps, per slice, the ``keep_top`` heaviest product components
  (exact eq. 10 weights), minus any lighter than ``prune_ratio`` times the heaviest; the start is
  the mean of the kept component closest to the current hand pose (Euclidean distance in the 9-D
  pose space by default, or in position only; the paper's "6-D" is ambiguous). To avoid forming all
  K x L products, ``candidates`` pairs per slice are first short-listed by a cheap score, the reach
  density at the moved grasp mean, ``log pi_k pi_l N(mu'_k | mu_l, Sigma_l)`` (eq. 10 uses
  ``Sigma'_k + Sigma_l``; grasp covariances are much smaller than reach ones), and the exact
  weights are computed for the short list only.

The compiled search (``backend="numba"``, the default when numba imports; :func:`_nb_search`) does
the same work slice by slice in scalar code, since at this size torch's per-op cost dominates
(about 2000 dispatched ops per plan). It also skips work that provably cannot matter:

- Slices: an upper bound of each slice's joint log-density (the sum of its K x L product components'
  maxima, first with the position part of their eq. 10 distances, then with all of it for the
  pairs short-listed) skips slices that can neither be feasible nor beat the best slice found so
  far; skipped slices report the hand pose and ``slice_kept`` = 0 (``prune_slices``).
- The start: upper bounds of the eq. 10 weights (``Sigma'_k + Sigma_l`` replaced by ``Sigma_l`` plus
  the extreme eigenvalues of ``Sigma_k``, rotation-invariant, so precomputed) order the pairs, and
  exact weights are computed down that order until no bound can beat the ``keep_top``-th: the kept
  components are the exact ``keep_top`` heaviest of all K x L (``candidates`` only sizes the first
  short list).
- Components: a Gaussian whose orientation part already puts it 40 nats below the best is not
  evaluated further (share < 4e-18); the factors are kept in orientation-first order for this, since
  the position ruled out none of the reach components at the benchmark's poses and the orientation
  89%, and the last best component is evaluated first.
- Each step forms one 6 x 6 tangent system in the robot frame (the grasp sums rotated once), by cross
  products with the pose's columns instead of dense 9 x 6 products.
- Steps (``ascent="newton"``): off the palm cone, Newton steps with the exact Hessian of the
  log-density (minus the curvature term of the rotation), converging quadratically to the same
  stationary point; on the cone (where a projected iteration's fixed point depends on the step's
  matrix) and for long Newton steps, the mean-shift step above.

The palm constraint (eq. 12, read with the paper's text): the palm normal ``n`` must make an angle
of at most ``arccos(d)`` with the object's incoming direction ``-v / |v|``, i.e.
``dot(n, -v / |v|) >= d`` (d = 0.5 allows 60 degrees). After every Gram-Schmidt step a violating
pose is rotated, about ``n x (-v)``, by the smallest angle that puts ``n`` on the cone boundary
(the nearest rotation, in geodesic distance, whose palm satisfies the constraint), so the ascent
is a projected fixed-point iteration and every returned pose satisfies the constraint.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np
import torch
from torch import Tensor

from torchcatch.exceptions import ConfigError, DataError, ShapeError, unknown
from torchcatch.geometry import gram_schmidt

__all__ = [
    "PlannerConfig",
    "PlanResult",
    "OrientationResult",
    "Reachability",
    "CatchPlanner",
    "RawMixture",
    "as_raw_mixture",
    "transform_pose_mixture",
    "product_mixture",
    "joint_log_prob",
    "joint_gradient",
    "project_palm",
    "tangent_step",
]

_LOG_2PI = math.log(2.0 * math.pi)
_PALM_AXES = ("+x", "-x", "+y", "-y", "+z", "-z")
_DTYPES = {"float32": torch.float32, "float64": torch.float64}
_BACKENDS = ("auto", "numba", "torch")
# Poses are projected slightly inside the palm cone, so rounding never puts a returned pose outside.
_PALM_MARGIN = 1e-4
_TINY_SPEED = 1e-9  # m/s; below it the object has no direction and the palm constraint is void


@dataclass
class PlannerConfig:
    """Options of :class:`CatchPlanner`."""

    seed: int = 0  # seeds the samples that set the position-reachability threshold
    steps: int = 12  # ascent steps per slice (12: agreement with the 20-step NumPy search)
    step_size: float = 1.0  # relaxation of each step: eta += step_size * (eta_fixed_point - eta)
    # torch: product components formed explicitly per slice (short-listed by a cheap score); numba: the
    # size of the first short list only (the kept components are exact either way)
    candidates: int = 24
    keep_top: int = 6  # of those, the heaviest kept per slice (exact eq. 10 weights) ...
    prune_ratio: float = 1e-3  # ... unless lighter than this times the heaviest
    palm_d: float = 0.5  # eq. 12: cos of the largest angle between palm normal and -v (0.5: 60 deg)
    palm_axis: Literal["+x", "-x", "+y", "-y", "+z", "-z"] = "-x"  # palm normal = sign * R[:, axis]
    # eq. 12's axis turned this many degrees from the palm normal toward the fingers (+z of a palm frame
    # whose normal is +-x): the object must come from the finger tips' side, moving toward the wrist.
    # 0: the paper's palm normal. Only with palm_axis +-x.
    palm_lean_deg: float = 0.0
    selection: Literal["max_likelihood", "earliest_feasible"] = "max_likelihood"
    init_distance: Literal["pose9", "position"] = "pose9"  # metric to pick the start component
    # torch: the compute dtype; numba: float64 inside, results in this dtype
    dtype: Literal["float32", "float64"] = "float32"
    grasp_log_threshold: float | None = None  # None: the grasp model's own threshold
    reach_log_threshold: float | None = None  # None: the reach model's own threshold
    position_log_threshold: float | None = None  # None: 1% quantile of reach-mixture samples
    threshold_samples: int = 4096  # samples for the default position threshold
    tol: float = 1e-8  # stop the ascent when no slice moves more (m, rad); floored at 50 eps of dtype
    # "numba": the compiled slice-by-slice search (float64 inside, results in ``dtype``); "torch": the
    # batched torch search; "auto": numba when it imports.
    backend: Literal["auto", "numba", "torch"] = "auto"
    # numba backend: skip slices whose upper bound shows they cannot be chosen (they report the hand pose).
    prune_slices: bool = True
    # numba backend: coarse to fine over the slices. The search runs on every stride-th slice (and the
    # last), then on the neighbours of its choice within stride - 1; the other slices are skipped like
    # pruned ones. 1: every slice (exact). The online loop uses 2 (about half the slices computed).
    slice_stride: int = 1
    # numba backend: "newton" steps with the exact Hessian of the log-density where it is negative
    # definite (else the mean-shift step), "mean_shift" always the Gauss-Newton mean-shift step (the torch one).
    ascent: Literal["newton", "mean_shift"] = "newton"
    # A step that leaves the palm cone (eq. 12): "project" takes it, then turns the palm back onto the cone (the
    # paper's ascent; where it stops on the cone depends on the step's metric); "kkt" holds it to the cone's
    # linearization in that metric, so the ascent ends at the density's maximum on the cone (a KKT point).
    cone_step: Literal["project", "kkt"] = "kkt"
    # a reach model that carries a wrist shell (ReachableSpace with shell): a slice is feasible only if
    # its pose's wrist centre lies in the shell (~half the density-feasible plans are unreachable without it)
    use_shell: bool = True

    def __post_init__(self) -> None:
        for key in ("steps", "candidates", "keep_top", "threshold_samples", "slice_stride"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"key '{key}': expected an int >= 1, got {value!r}")
        if self.keep_top > self.candidates:
            raise ConfigError(
                f"key 'keep_top': must be <= candidates ({self.candidates}), got {self.keep_top}"
            )
        if not 0.0 < self.step_size <= 1.0:
            raise ConfigError(f"key 'step_size': expected a value in (0, 1], got {self.step_size!r}")
        if not self.tol >= 0.0:
            raise ConfigError(f"key 'tol': expected a value >= 0, got {self.tol!r}")
        if not 0.0 < self.prune_ratio < 1.0:
            raise ConfigError(f"key 'prune_ratio': expected a value in (0, 1), got {self.prune_ratio!r}")
        if not -1.0 < self.palm_d < 1.0:
            raise ConfigError(f"key 'palm_d': expected a cosine in (-1, 1), got {self.palm_d!r}")
        if self.palm_axis not in _PALM_AXES:
            raise ConfigError(str(unknown("palm axis", self.palm_axis, _PALM_AXES)))
        if not -90.0 < self.palm_lean_deg < 90.0:
            raise ConfigError(
                f"key 'palm_lean_deg': expected an angle in (-90, 90) degrees, got {self.palm_lean_deg!r}"
            )
        if self.palm_lean_deg != 0.0 and self.palm_axis not in ("+x", "-x"):
            raise ConfigError(
                f"key 'palm_lean_deg': leans the palm normal toward +z, so it needs palm_axis '+x' or '-x', "
                f"got {self.palm_axis!r}"
            )
        if self.dtype not in _DTYPES:
            raise ConfigError(str(unknown("dtype", self.dtype, _DTYPES)))
        if self.cone_step not in ("project", "kkt"):
            raise ConfigError(str(unknown("cone_step", self.cone_step, ("project", "kkt"))))
        if self.ascent not in ("newton", "mean_shift"):
            raise ConfigError(str(unknown("ascent", self.ascent, ("newton", "mean_shift"))))
        if self.backend not in _BACKENDS:
            raise ConfigError(str(unknown("backend", self.backend, _BACKENDS)))
        if self.backend == "numba" and _jit is None:
            raise ConfigError(
                "key 'backend': 'numba' needs the numba package (pip install numba); use 'torch'"
            )


@dataclass
class PlanResult:
    """The best catching configuration of one forecast, with the per-slice figures behind it.

    Attributes:
        eta: (9,) catching pose [p; R[:, 0]; R[:, 1]], orthonormal columns, robot base frame.
        t: catching time, the forecast time of the chosen slice (s).
        log_likelihood: log p_grasp(eta) + log p_reach(eta) at the chosen slice.
        index: the chosen slice.
        feasible: both thresholds met, the palm constraint held and (with a shell) the wrist in the
            reach model's shell at the chosen slice; when no
            slice is feasible this is False and the other fields describe the best infeasible one.
        slice_eta: (T, 9) the ascent's result at every slice.
        slice_start: (T, 9) its starting point (the kept product component closest to the hand).
        slice_log_likelihood: (T,) joint log-likelihood at ``slice_eta``.
        slice_grasp_log_prob: (T,) log-density of the moved grasp mixture at ``slice_eta``.
        slice_reach_log_prob: (T,) log-density of the reach mixture at ``slice_eta``.
        slice_palm_cos: (T,) dot(palm normal, -v / |v|) at ``slice_eta`` (1 where v = 0).
        slice_feasible: (T,) bool.
        slice_kept: (T,) number of product components kept after pruning.
    """

    eta: Tensor
    t: float
    log_likelihood: float
    index: int
    feasible: bool
    slice_eta: Tensor
    slice_start: Tensor
    slice_log_likelihood: Tensor
    slice_grasp_log_prob: Tensor
    slice_reach_log_prob: Tensor
    slice_palm_cos: Tensor
    slice_feasible: Tensor
    slice_kept: Tensor


class _TablePlanResult(PlanResult):
    """A :class:`PlanResult` of the compiled search: the per-slice tensors are views of its (T, 23) table
    (columns as :func:`_nb_search` writes them), made on first use. Most callers read the choice
    only; ten tensors made at every plan took ~25 us of a ~0.6 ms call. The densities, palm cosines and
    feasibility of the slices the search skipped by their bounds are evaluated (``fill``) when one of those
    fields is first read: ~5% of a plan, for figures the choice does not depend on."""

    def __init__(
        self,
        out: np.ndarray,
        dtype: torch.dtype,
        fill: Callable[[], None],
        t: float,
        index: int,
        feasible: bool,
    ) -> None:
        self._out, self._dtype, self._fill = out, dtype, fill  # out: the float64 table, filled in place
        self._table = out if dtype == torch.float64 else out.astype(np.float32)
        self.eta = torch.from_numpy(self._table[index, :9])
        self.t, self.index, self.feasible = t, index, feasible
        self.log_likelihood = float(self._table[index, 18] + self._table[index, 19])

    @functools.cached_property
    def _filled(self) -> np.ndarray:
        """The table with every slice's densities (the skipped ones evaluated now)."""
        self._fill()
        return self._out if self._dtype == torch.float64 else self._out.astype(np.float32)

    def __getstate__(self) -> dict[str, Any]:
        self._filled  # noqa: B018  (a pickled plan carries every figure, not the search's arrays)
        return {**self.__dict__, "_fill": None}

    @functools.cached_property
    def slice_eta(self) -> Tensor:  # type: ignore[override]
        return torch.from_numpy(self._table[:, :9])

    @functools.cached_property
    def slice_start(self) -> Tensor:  # type: ignore[override]
        return torch.from_numpy(self._table[:, 9:18])

    @functools.cached_property
    def slice_log_likelihood(self) -> Tensor:  # type: ignore[override]
        return torch.from_numpy(self._filled[:, 18] + self._filled[:, 19])

    @functools.cached_property
    def slice_grasp_log_prob(self) -> Tensor:  # type: ignore[override]
        return torch.from_numpy(self._filled[:, 18])

    @functools.cached_property
    def slice_reach_log_prob(self) -> Tensor:  # type: ignore[override]
        return torch.from_numpy(self._filled[:, 19])

    @functools.cached_property
    def slice_palm_cos(self) -> Tensor:  # type: ignore[override]
        return torch.from_numpy(self._filled[:, 20])

    @functools.cached_property
    def slice_feasible(self) -> Tensor:  # type: ignore[override]
        self._filled  # noqa: B018  (the skipped slices' verdicts)
        return torch.from_numpy(self._out[:, 22] > 0.5)

    @functools.cached_property
    def slice_kept(self) -> Tensor:  # type: ignore[override]
        return torch.from_numpy(self._out[:, 21].astype(np.int64))


class OrientationResult(NamedTuple):
    """Best orientation at given positions: ``eta (N, 9)`` (positions unchanged) and its log-density."""

    eta: Tensor
    log_likelihood: Tensor


# The search's feasibility rules, as PoseFigures.failed names them: the grasp and reach thresholds, the palm cone
# of eq. 12, the reach model's wrist shell.
POSE_RULES = ("grasp", "reach", "palm", "shell")


class PoseFigures(NamedTuple):
    """One catching pose at one slice by the search's rules (:meth:`CatchPlanner.pose_figures`): its grasp and
    reach log-densities, its palm cosine (eq. 12), whether it lies in the wrist shell (True without one) and the
    verdict. ``failed`` names the rules it breaks, of :data:`POSE_RULES`: ``grasp``, ``reach`` (the thresholds),
    ``palm`` (the cone), ``shell``."""

    log_grasp: float
    log_reach: float
    palm_cos: float
    in_shell: bool
    feasible: bool
    failed: tuple[str, ...]


class Reachability(NamedTuple):
    """Marginal log-density of positions in the reachable space and whether it clears the threshold."""

    log_density: Tensor
    reachable: Tensor


# ---------------------------------------------------------------------- raw mixtures (eq. 4-10)
class RawMixture(NamedTuple):
    """A Gaussian mixture as plain tensors: weights (..., K), means (..., K, D), covariances (..., K, D, D)."""

    weights: Tensor
    means: Tensor
    covariances: Tensor


def as_raw_mixture(model: Any, name: str) -> tuple[RawMixture, float | None]:
    """Read a mixture and its log-likelihood threshold from a GaussianMixture-like object or a tuple.

    Args:
        model: anything with ``weights``, ``means``, ``covariances`` (``GaussianMixture``,
            ``MixtureParams``, :class:`RawMixture`) or a ``(weights, means, covariances)`` tuple.
        name: used in error messages ("grasp", "reach").

    Returns:
        The mixture in float64 and the model's log threshold (``log_threshold`` buffer) or None.
    """
    if isinstance(model, (tuple, list)) and not isinstance(model, RawMixture):
        if len(model) != 3:
            raise ShapeError(
                f"{name} mixture tuple must be (weights, means, covariances), got {len(model)} items"
            )
        w, m, c = model
        thr = None
    elif all(hasattr(model, a) for a in ("weights", "means", "covariances")):
        w, m, c = model.weights, model.means, model.covariances
        thr = getattr(model, "log_threshold", None)
        thr = None if thr is None or not math.isfinite(float(thr)) else float(thr)
    else:
        raise ShapeError(
            f"{name} mixture must be a GaussianMixture, MixtureParams or (weights, means, covariances); "
            f"got {type(model).__name__}"
        )
    w, m, c = (torch.as_tensor(x).detach().to(torch.float64, copy=True) for x in (w, m, c))
    if w.ndim != 1 or m.shape != (w.shape[0], 9) or c.shape != (w.shape[0], 9, 9):
        raise ShapeError(
            f"{name} mixture must have weights (K,), means (K, 9), covariances (K, 9, 9); got "
            f"{tuple(w.shape)}, {tuple(m.shape)}, {tuple(c.shape)}"
        )
    for part, x in (("weights", w), ("means", m), ("covariances", c)):
        if not torch.isfinite(x).all():
            raise DataError(f"{name} mixture {part} contain NaN or infinite values")
    if (w <= 0).any():
        raise DataError(f"{name} mixture weights must be positive, got min {float(w.min()):.3g}")
    if torch.linalg.cholesky_ex(c).info.any():
        raise DataError(f"{name} mixture covariances must be symmetric positive definite")
    return RawMixture(w / w.sum(), m, 0.5 * (c + c.mT)), thr


def _omega(R: Tensor) -> Tensor:
    """blockdiag(R, R, R): (..., 9, 9) from R (..., 3, 3)."""
    out = R.new_zeros(R.shape[:-2] + (9, 9))
    for i in range(3):
        out[..., 3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = R
    return out


def _move_means(means: Tensor, R: Tensor, p: Tensor) -> Tensor:
    """Omega mu + [p; 0; 0] for means (K, 9) and poses R (T, 3, 3), p (T, 3): (T, K, 9)."""
    blocks = means.unflatten(-1, (3, 3))  # rows are the 3-blocks
    moved = (blocks.unsqueeze(0) @ R.mT.unsqueeze(1)).flatten(-2)
    return torch.cat([moved[..., :3] + p.unsqueeze(1), moved[..., 3:]], dim=-1)


def transform_pose_mixture(mix: RawMixture, R: Tensor, p: Tensor) -> RawMixture:
    """A 9-D pose mixture moved to the object poses (eq. 5-7): mu' = Omega mu + P, Sigma' = Omega Sigma Omega^T.

    Args:
        mix: weights (K,), means (K, 9), covariances (K, 9, 9) in the object frame.
        R: (T, 3, 3) object orientations, p: (T, 3) object positions, in the robot frame.

    Returns:
        Mixtures with weights (T, K), means (T, K, 9), covariances (T, K, 9, 9).
    """
    W = _omega(R).unsqueeze(1)
    cov = W @ mix.covariances.unsqueeze(0) @ W.mT
    return RawMixture(mix.weights.expand(R.shape[0], -1), _move_means(mix.means, R, p), cov)


def product_mixture(a: RawMixture, b: RawMixture) -> tuple[RawMixture, Tensor]:
    """Explicit product of two mixtures, eq. 8-10, component j = k * L + l.

    Sigma_j = (Sigma_k^-1 + Sigma_l^-1)^-1, mu_j = Sigma_j (Sigma_k^-1 mu_k + Sigma_l^-1 mu_l),
    pi_j ∝ pi_k pi_l N(mu_k | mu_l, Sigma_k + Sigma_l), computed through S = Sigma_k + Sigma_l.

    Args:
        a: weights (..., K), means (..., K, D), covariances (..., K, D, D).
        b: weights (L,) or (..., L), means (..., L, D), covariances (..., L, D, D).

    Returns:
        The product with normalized weights (..., K*L) and ``log_z`` (...,) such that
        ``log p_a(x) + log p_b(x) = log_z + log p_product(x)``.
    """
    ck, cl = a.covariances.unsqueeze(-3), b.covariances.unsqueeze(-4)
    mk, ml = a.means.unsqueeze(-2), b.means.unsqueeze(-3)
    S = ck + cl
    chol = torch.linalg.cholesky(S)
    delta = (mk - ml).unsqueeze(-1)
    x = torch.cholesky_solve(delta, chol)
    y = torch.cholesky_solve(cl.expand_as(S), chol)  # S^-1 Sigma_l
    cov = ck @ y  # Sigma_k S^-1 Sigma_l
    cov = 0.5 * (cov + cov.mT)
    mean = ml + (cl @ x).squeeze(-1)  # mu_l + Sigma_l S^-1 (mu_k - mu_l)
    D = a.means.shape[-1]
    log_det = 2.0 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    log_n = -0.5 * (D * _LOG_2PI + log_det + (delta * x).sum((-2, -1)))
    log_w = torch.log(a.weights).unsqueeze(-1) + torch.log(b.weights).unsqueeze(-2) + log_n
    log_w = log_w.flatten(-2)
    log_z = torch.logsumexp(log_w, dim=-1)
    lead = mean.shape[:-3]
    return RawMixture(
        (log_w - log_z.unsqueeze(-1)).exp(), mean.reshape(lead + (-1, D)), cov.reshape(lead + (-1, D, D))
    ), log_z


def _mixture_log_prob(mix: RawMixture, x: Tensor) -> tuple[Tensor, Tensor]:
    """log pi_j N(x | mu_j, Sigma_j) per component (..., J) and their logsumexp (...,); x (..., D)."""
    chol = torch.linalg.cholesky(mix.covariances)
    diff = (x.unsqueeze(-2) - mix.means).unsqueeze(-1)
    z = torch.linalg.solve_triangular(chol, diff, upper=False).squeeze(-1)
    log_det = 2.0 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    comp = torch.log(mix.weights) - 0.5 * (x.shape[-1] * _LOG_2PI + log_det + z.square().sum(-1))
    return comp, torch.logsumexp(comp, dim=-1)


def joint_log_prob(mix: RawMixture, eta: Tensor) -> Tensor:
    """log P(eta | M_joint) of a (product) mixture: eta (..., D) -> (...)."""
    return _mixture_log_prob(mix, eta)[1]


def joint_gradient(mix: RawMixture, eta: Tensor) -> Tensor:
    """Eq. 11: dP/deta = -sum_j pi_j Sigma_j^-1 (eta - mu_j) N(eta | mu_j, Sigma_j).

    Args:
        mix: the joint mixture, weights (..., J), means (..., J, D), covariances (..., J, D, D).
        eta: (..., D).

    Returns:
        (..., D) the gradient of the density (not of its logarithm).
    """
    comp, _ = _mixture_log_prob(mix, eta)
    diff = (eta.unsqueeze(-2) - mix.means).unsqueeze(-1)
    lam_diff = torch.linalg.solve(mix.covariances, diff).squeeze(-1)
    return -(comp.exp().unsqueeze(-1) * lam_diff).sum(-2)


# ---------------------------------------------------------------------- palm constraint (eq. 12)
def _palm_spec(axis: str) -> tuple[int, float]:
    return "xyz".index(axis[1]), (-1.0 if axis[0] == "-" else 1.0)


def project_palm(R: Tensor, incoming: Tensor, d: float, axis: str = "-x", lean_deg: float = 0.0) -> Tensor:
    """Rotate each R by the smallest angle that makes its palm normal satisfy eq. 12.

    The palm normal is ``n = sign * R[:, axis]``; the constraint is ``dot(n, u) >= d`` with u the
    unit incoming direction ``-v / |v|``. A violating R is rotated about ``n x u`` until the angle
    between n and u is ``arccos(d)`` (minus a tiny margin); where u = 0 nothing changes.

    Args:
        R: (..., 3, 3) rotations.
        incoming: (..., 3) unit vectors -v / |v|, or zero where the object has no velocity.
        d: cosine threshold in (-1, 1).
        axis: one of "+x", "-x", "+y", "-y", "+z", "-z".
        lean_deg: the constraint's axis turned this far from the palm normal toward ``R[:, 2]``
            (:attr:`PlannerConfig.palm_lean_deg`; an x axis only).

    Returns:
        (..., 3, 3) rotations satisfying the constraint.
    """
    col, sign = _palm_spec(axis)
    if lean_deg == 0.0:
        n = sign * R[..., :, col]
    elif col == 0:
        lean = math.radians(lean_deg)
        n = _palm_normal(R[..., :, 0], R[..., :, 1], col, sign, (math.cos(lean), math.sin(lean)))
    else:
        raise ConfigError(
            f"lean_deg leans the palm normal toward +z, so it needs axis '+x' or '-x', got {axis!r}"
        )
    c = (n * incoming).sum(-1)
    target = math.acos(min(d + _PALM_MARGIN, 1.0))
    phi = (torch.acos(c.clamp(-1.0, 1.0)) - target).clamp_min(0.0)
    a = torch.linalg.cross(n, incoming, dim=-1)
    a_norm = torch.linalg.vector_norm(a, dim=-1, keepdim=True)
    # n antiparallel to u: any axis perpendicular to n works; the next column of R is one.
    other = R[..., :, (col + 1) % 3]
    a = torch.where(a_norm > 1e-6, a / a_norm.clamp_min(1e-12), other)
    phi = torch.where(incoming.abs().sum(-1) > 0, phi, torch.zeros_like(phi))
    cos, sin = torch.cos(phi)[..., None, None], torch.sin(phi)[..., None, None]
    cols = R.mT  # (..., 3 columns, 3)
    a_ = a.unsqueeze(-2)
    rotated = cols * cos + torch.linalg.cross(a_.expand_as(cols), cols, dim=-1) * sin
    rotated = rotated + a_ * (cols * a_).sum(-1, keepdim=True) * (1.0 - cos)
    return rotated.mT


def _palm_normal(
    e1: Tensor, e2: Tensor, palm_col: int, palm_sign: float, lean: tuple[float, float]
) -> Tensor:
    """The axis of eq. 12 for orientation columns ``e1, e2 (N, 3)``: ``sign * R[:, col]``, turned toward the
    frame's z by the lean ``(cos, sin)`` (``(1, 0)``: the palm normal itself; only for col 0)."""
    if lean[1] != 0.0:
        return palm_sign * (lean[0] * e1 + lean[1] * torch.linalg.cross(e1, e2, dim=-1))
    return (e1, e2, torch.linalg.cross(e1, e2, dim=-1) if palm_col == 2 else e1)[palm_col] * palm_sign


def _palm_cos(
    eta: Tensor,
    u: Tensor,
    moving: Tensor,
    palm_col: int,
    palm_sign: float,
    lean: tuple[float, float] = (1.0, 0.0),
) -> Tensor:
    """``(N,)`` dot(palm normal, u) of the poses ``eta (N, 9)`` for incoming directions ``u (N, 3)``; 1 where
    ``moving (N, 1)`` is False (no direction: eq. 12 is void). ``lean``: see :func:`_palm_normal`."""
    n = _palm_normal(eta[:, 3:6], eta[:, 6:9], palm_col, palm_sign, lean)
    return torch.where(moving.squeeze(-1), (n * u).sum(-1), 1.0)


def _incoming(v: Tensor) -> Tensor:
    speed = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    return torch.where(speed > _TINY_SPEED, -v / speed.clamp_min(_TINY_SPEED), torch.zeros_like(v))


# ---------------------------------------------------------------------- the ascent step
# vec([r]x) = r @ _EPS: the skew matrix of r, row-major, as one matmul.
_EPS = torch.zeros(3, 9, dtype=torch.float64)
for _i, _j, _k, _s in ((0, 2, 1, 1), (0, 1, 2, -1), (1, 0, 2, 1), (1, 2, 0, -1), (2, 1, 0, 1), (2, 0, 1, -1)):
    _EPS[_i, 3 * _j + _k] = _s


def tangent_step(eta: Tensor, A: Tensor, b: Tensor, orientation_only: bool = False) -> Tensor:
    """Maximize the mean-shift quadratic -1/2 (e - m)^T A (e - m), m = A^-1 b, on the pose manifold.

    ``A = sum_j w_j Lambda_j`` and ``b = sum_j w_j Lambda_j mu_j`` (responsibilities w_j frozen at eta)
    make ``b - A eta`` the gradient of log P(eta | M_joint) (eq. 11 divided by P). Projecting the
    unconstrained maximizer m onto valid poses is badly off when A is anisotropic (9-D pose
    precisions are), so the quadratic is maximized in the tangent space instead (Gauss-Newton):
    with eta(d) = eta + J d, d = [dp; omega] and r_i -> r_i + omega x r_i,
    ``d = (J^T A J)^-1 J^T (b - A eta)``. At a fixed point J^T grad log P = 0: a true constrained
    stationary point. The caller retracts ``eta + J d`` with Gram-Schmidt.

    Args:
        eta: (B, 9) current poses (orthonormal columns), A: (B, 9, 9), b: (B, 9).
        orientation_only: keep the position fixed (d = omega only).

    Returns:
        (B, 9) ``eta + J d`` (columns not yet re-orthonormalized).
    """
    B = eta.shape[0]
    eps = _EPS.to(eta.dtype)
    S = -(eta[:, 3:9].reshape(B * 2, 3) @ eps).view(B, 6, 3)  # d r_i / d omega = -[r_i]x
    g = b - (A @ eta.unsqueeze(-1)).squeeze(-1)
    if orientation_only:
        J = torch.cat([eta.new_zeros(B, 3, 3), S], dim=1)  # (B, 9, 3)
    else:
        eye = torch.eye(3, dtype=eta.dtype).expand(B, 3, 3)
        J = torch.cat(
            [torch.cat([eye, eta.new_zeros(B, 3, 3)], 2), torch.cat([eta.new_zeros(B, 6, 3), S], 2)], 1
        )
    JA = J.mT @ A
    d = torch.linalg.solve(JA @ J, (J.mT @ g.unsqueeze(-1)))
    return eta + (J @ d).squeeze(-1)


# ---------------------------------------------------------------------- the fast search (plan)
class _FastTerms(NamedTuple):
    """Everything slice-independent that :func:`_search` needs, computed once per planner.

    Gaussians are evaluated as ``log pi_k - 1/2 |x P_k - mu_k P_k|^2 + log det P_k - 9/2 log 2 pi``
    with ``P_k P_k^T = Lambda_k``: one GEMM for the K (or L) ``z`` blocks and one GEMM with the
    0/-1/2 group matrix for the sums of squares. The mean-shift terms are kept as the augmented
    quadratic ``Q_k = [[Lambda_k, -Lambda_k mu_k], [-(Lambda_k mu_k)^T, 0]]`` (10 x 10), so that
    ``sum_k r_k Q_k`` is one GEMM and the grasp terms move to the robot frame as ``M^T Q M``.
    """

    Pg: Tensor  # (9, K*9)
    mg: Tensor  # (K*9,) -mu_k^T P_k
    Gg: Tensor  # (K*9, K) -1/2 on each component's 9 rows
    bg: Tensor  # (K,) log pi_k + log det P_k - 9/2 log 2 pi
    Pr: Tensor  # (9, L*9), and the same for the reach mixture
    mr: Tensor
    Gr: Tensor
    br: Tensor
    Qg: Tensor  # (K, 100) augmented quadratics, object frame
    Qr: Tensor  # (L, 100) robot frame
    EJ: Tensor  # (10, 70): [J | eta~] = (eta~ @ EJ).view(10, 7), see _jacobian_map
    F: Tensor  # (12, 100), f0 (100,): M = [vec R, R^T p] @ F + f0, see _frame_map
    f0: Tensor
    mu_g: Tensor  # (K, 9) grasp means, object frame
    cov_g: Tensor  # (K, 3, 3, 3, 3) grasp covariances as 3 x 3 blocks [i, c, j, d]
    mu_r: Tensor  # (L, 9)
    cov_r: Tensor  # (L, 9, 9)
    log_wk: Tensor  # (K,) log pi_k
    log_wkl: Tensor  # (K*L,) log pi_k + log pi_l, index k * L + l


def _jacobian_map() -> Tensor:
    """E (10, 70) with (eta~ @ E).view(10, 7) = [J | eta~] for eta~ = [eta; 1].

    J (9 x 6) maps d = [dp; omega] to d eta: the identity on the position (through the trailing 1)
    and ``d r_i = omega x r_i = -[r_i]x omega`` on the two orientation columns; its entries are
    linear in eta~, so building it is one GEMM.
    """
    E = torch.zeros(10, 10, 7, dtype=torch.float64)
    for a in range(3):
        E[9, a, a] = 1.0
    minus_skew = (
        (0, 1, 2, 1.0),
        (0, 2, 1, -1.0),
        (1, 0, 2, -1.0),
        (1, 2, 0, 1.0),
        (2, 0, 1, 1.0),
        (2, 1, 0, -1.0),
    )
    for base in (3, 6):
        for a, b, src, s in minus_skew:
            E[base + src, base + a, 3 + b] = s
    for r in range(10):
        E[r, r, 6] = 1.0
    return E.reshape(10, 70)


def _frame_map() -> tuple[Tensor, Tensor]:
    """F (12, 100), f0 (100,): M = [vec(R) (row-major), R^T p] @ F + f0, the augmented object-frame map.

    ``M = [[Omega^T, -Omega^T P], [0, 1]]`` (10 x 10) sends [eta; 1] to [Omega^T (eta - P); 1].
    """
    F = torch.zeros(12, 10, 10, dtype=torch.float64)
    for i in range(3):
        for a in range(3):
            for c in range(3):
                F[3 * c + a, 3 * i + a, 3 * i + c] = 1.0  # Omega^T[3i+a, 3i+c] = R[c, a]
    for a in range(3):
        F[9 + a, a, 9] = -1.0
    f0 = torch.zeros(10, 10, dtype=torch.float64)
    f0[9, 9] = 1.0
    return F.reshape(12, 100), f0.reshape(100)


def _fast_terms(grasp: RawMixture, reach: RawMixture, dtype: torch.dtype) -> _FastTerms:
    def parts(mix: RawMixture) -> tuple[Tensor, ...]:
        g = _gaussians(mix, torch.float64)
        C = mix.weights.shape[0]
        group = torch.zeros(C, 9, C, dtype=torch.float64)
        group[torch.arange(C), :, torch.arange(C)] = -0.5
        lam, h = g.info[:, :81].view(C, 9, 9), g.info[:, 81:]
        Q = torch.zeros(C, 10, 10, dtype=torch.float64)
        Q[:, :9, :9] = lam
        Q[:, :9, 9] = -h
        Q[:, 9, :9] = -h
        return g.P_cat, -g.muP, group.view(C * 9, C), g.log_const, Q.view(C, 100)

    Pg, mg, Gg, bg, Qg = parts(grasp)
    Pr, mr, Gr, br, Qr = parts(reach)
    F, f0 = _frame_map()
    K, L = grasp.weights.shape[0], reach.weights.shape[0]
    log_wk, log_wl = torch.log(grasp.weights), torch.log(reach.weights)
    out = _FastTerms(
        Pg, mg, Gg, bg, Pr, mr, Gr, br, Qg, Qr, _jacobian_map(), F, f0,
        grasp.means, grasp.covariances.view(K, 3, 3, 3, 3), reach.means, reach.covariances,
        log_wk, (log_wk.unsqueeze(-1) + log_wl).reshape(K * L),
    )  # fmt: skip
    return _FastTerms(*(x.to(dtype).contiguous() for x in out))


def _log_terms(x_obj: Tensor, eta: Tensor, f: _FastTerms) -> tuple[Tensor, Tensor]:
    """log pi_k N(x_obj | mu_k, Sigma_k) (T, K) and log pi_l N(eta | mu_l, Sigma_l) (T, L): four GEMMs."""
    zg = torch.addmm(f.mg, x_obj, f.Pg)
    zr = torch.addmm(f.mr, eta, f.Pr)
    return torch.addmm(f.bg, zg * zg, f.Gg), torch.addmm(f.br, zr * zr, f.Gr)


def _retract(
    eta: Tensor,
    u: Tensor,
    palm_thr: Tensor,
    palm_col: int,
    palm_sign: float,
    cos_t: float,
    sin_t: float,
    lean: tuple[float, float] = (1.0, 0.0),
) -> Tensor:
    """Gram-Schmidt on the orientation columns, then the palm-cone projection, in plain arithmetic.

    eta: (T, 10) augmented poses; u: (T, 3) incoming directions; palm_thr: (T, 1) the cone's cosine
    where the object moves and -2 (never violated) where it does not. A violating palm normal n is
    sent to the cone boundary ``n' = cos_t u + sin_t (n - (n.u) u) / |...|`` and the frame turned by
    the rotation taking n to n' in their plane, ``v -> v - (m.v) / (1 + n.n') m + 2 (n.v) n'`` with
    ``m = n + n'`` (the composition of two reflections): the same smallest rotation as
    :func:`project_palm`, without trigonometric calls. With a ``lean`` (:func:`_palm_normal`) the leaned
    axis is n.
    """
    x, y = eta[:, 3:6], eta[:, 6:9]
    e1 = x * torch.rsqrt((x * x).sum(-1, keepdim=True).clamp_min(1e-24))
    y = y - (e1 * y).sum(-1, keepdim=True) * e1
    e2 = y * torch.rsqrt((y * y).sum(-1, keepdim=True).clamp_min(1e-24))
    n = _palm_normal(e1, e2, palm_col, palm_sign, lean)
    c = (n * u).sum(-1, keepdim=True)
    perp = n - c * u
    s2 = (perp * perp).sum(-1, keepdim=True)
    # n antiparallel to u: every direction perpendicular to n leads to the cone; another column is one.
    other = e2 if palm_col == 0 else e1
    perp = torch.where(s2 > 1e-12, perp * torch.rsqrt(s2.clamp_min(1e-30)), other)
    n_new = torch.where(c < palm_thr, cos_t * u + sin_t * perp, n)
    m = n + n_new
    k = m / (1.0 + (n * n_new).sum(-1, keepdim=True))
    if lean[1] != 0.0:  # n is no column: the whole rotation on both
        e1 = e1 - (k * e1).sum(-1, keepdim=True) * m + 2.0 * (n * e1).sum(-1, keepdim=True) * n_new
        e2 = e2 - (k * e2).sum(-1, keepdim=True) * m + 2.0 * (n * e2).sum(-1, keepdim=True) * n_new
    elif palm_col == 0:
        e1, e2 = palm_sign * n_new, e2 - (k * e2).sum(-1, keepdim=True) * m
    elif palm_col == 1:
        e1, e2 = e1 - (k * e1).sum(-1, keepdim=True) * m, palm_sign * n_new
    else:
        e1, e2 = e1 - (k * e1).sum(-1, keepdim=True) * m, e2 - (k * e2).sum(-1, keepdim=True) * m
    return torch.cat([eta[:, :3], e1, e2, eta[:, 9:]], dim=-1)


def _search(
    p: Tensor,
    R: Tensor,
    v: Tensor,
    hand: Tensor,
    *terms: Tensor,
    n_cand: int,
    n_keep: int,
    steps: int,
    step_size: float,
    log_ratio: float,
    position_only: bool,
    palm_col: int,
    palm_sign: float,
    palm_d: float,
    tol: float,
    palm_lean: tuple[float, float] = (1.0, 0.0),
    kkt: bool = False,
) -> tuple[Tensor, ...]:
    """The search of :meth:`CatchPlanner.plan` over all T slices: start, ascent, final densities.

    p (T, 3), R (T, 3, 3), v (T, 3), hand (9,); ``terms`` are the fields of :class:`_FastTerms`.
    Returns eta (T, 9), start (T, 9), log_g (T,), log_r (T,), palm_cos (T,), kept (T,). ``tol`` > 0
    stops the ascent once no slice moves by more than it (m or rad); 0 runs all ``steps``. ``kkt``: a step
    leaving the palm cone is held to its linearization (``cone_step: kkt``, :func:`_nb_cone_tangent`).
    """
    f = _FastTerms(*terms)
    T, K, L = p.shape[0], f.mu_g.shape[0], f.mu_r.shape[0]
    speed2 = (v * v).sum(-1, keepdim=True)
    moving = speed2 > _TINY_SPEED**2
    u = torch.where(moving, v * -torch.rsqrt(speed2.clamp_min(_TINY_SPEED**2)), 0.0)
    cos_t = min(palm_d + _PALM_MARGIN, 1.0)
    sin_t = math.sqrt(1.0 - cos_t * cos_t)
    palm_thr = torch.where(moving, cos_t, -2.0)
    Rtp = (R * p.unsqueeze(-1)).sum(-2)
    M = torch.addmm(f.f0, torch.cat([R.reshape(T, 9), Rtp], dim=-1), f.F).view(T, 10, 10)

    # Start (eq. 8-10): short-list pairs by log pi_k pi_l N(mu'_k | mu_l, Sigma_l), exact weights for those.
    Rc = R.permute(2, 0, 1).reshape(3, T * 3)  # [c, (t, a)] = R[t, a, c]
    mu_m = (f.mu_g.view(K * 3, 3) @ Rc).view(K, 3, T, 3).permute(2, 0, 1, 3).reshape(T, K, 9)
    mu_m[..., :3] += p.unsqueeze(1)  # eq. 5: Omega mu_k + P
    z = torch.addmm(f.mr, mu_m.view(T * K, 9), f.Pr)
    score = torch.addmm(f.br, z * z, f.Gr).view(T, K, L) + f.log_wk.unsqueeze(-1)
    idx = torch.topk(score.view(T, K * L), n_cand, dim=-1).indices
    k_idx = torch.div(idx, L, rounding_mode="floor")
    l_idx = idx - k_idx * L
    cov_m = torch.einsum("tac,kicjd,tbd->tkiajb", R, f.cov_g, R).reshape(T * K, 9, 9)  # eq. 6
    flat = torch.arange(T).unsqueeze(-1) * K + k_idx
    delta = mu_m.view(T * K, 9)[flat] - f.mu_r[l_idx]
    chol = torch.linalg.cholesky_ex(cov_m[flat] + f.cov_r[l_idx]).L
    x = torch.cholesky_solve(delta.unsqueeze(-1), chol).squeeze(-1)
    log_det = 2.0 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    log_w = f.log_wkl[idx] - 0.5 * (9 * _LOG_2PI + log_det + (delta * x).sum(-1))  # eq. 10
    top = torch.topk(log_w, n_keep, dim=-1)
    l_sel = l_idx.gather(1, top.indices)
    x_sel = x.gather(1, top.indices.unsqueeze(-1).expand(T, n_keep, 9))
    means = f.mu_r[l_sel] + (f.cov_r[l_sel] @ x_sel.unsqueeze(-1)).squeeze(-1)  # eq. 9
    kept = top.values >= top.values[:, :1] + log_ratio
    diff = means - hand
    if position_only:
        diff = diff[..., :3]
    dist = torch.where(kept, (diff * diff).sum(-1), math.inf)
    start = means.gather(1, dist.argmin(-1).view(T, 1, 1).expand(T, 1, 9)).squeeze(1)
    eta = _retract(
        torch.cat([start, torch.ones_like(start[:, :1])], dim=-1),
        u,
        palm_thr,
        palm_col,
        palm_sign,
        cos_t,
        sin_t,
        palm_lean,
    )
    start = eta

    # Ascent (eq. 11): Gauss-Newton on the mean-shift quadratic in the tangent space, 6 x 6 per slice.
    for _ in range(steps):
        JX = (eta @ f.EJ).view(T, 10, 7)
        KX = torch.bmm(M, JX)  # object frame: [M J | x_obj~]
        lg, lr = _log_terms(KX[:, :9, 6], eta[:, :9], f)
        Sg = (torch.softmax(lg, dim=-1) @ f.Qg).view(T, 10, 10)
        Sr = (torch.softmax(lr, dim=-1) @ f.Qr).view(T, 10, 10)
        # [J eta~]^T Q [J eta~]: the 6 x 6 J^T A J and, in its last column, J^T (A eta - b)
        Y = torch.baddbmm(torch.bmm(KX.mT, torch.bmm(Sg, KX)), JX.mT, torch.bmm(Sr, JX))
        d = torch.linalg.solve(Y[:, :6, :6], Y[:, :6, 6:])  # minus the step
        if kkt:  # a step leaving the palm cone to first order held to its linearization (_nb_cone_tangent)
            n = _palm_normal(eta[:, 3:6], eta[:, 6:9], palm_col, palm_sign, palm_lean)
            a = torch.cat([torch.zeros_like(n), torch.linalg.cross(n, u, dim=-1)], dim=-1).unsqueeze(-1)
            y = torch.linalg.solve(Y[:, :6, :6], a)
            s, den = -(a * d).sum((-2, -1)), (a * y).sum((-2, -1))
            room = cos_t - (n * u).sum(-1)
            hold = moving.squeeze(-1) & (s < room) & (den > 1e-300)
            d = d - torch.where(hold, (room - s) / torch.where(hold, den, 1.0), 0.0)[:, None, None] * y
        prev = eta
        eta = torch.baddbmm(eta.unsqueeze(-1), JX[:, :, :6], d, alpha=-step_size).squeeze(-1)
        eta = _retract(eta, u, palm_thr, palm_col, palm_sign, cos_t, sin_t, palm_lean)
        # The palm projection can undo most of a step (d stays large on the cone): watch eta itself.
        if tol > 0.0 and float((eta - prev).abs().amax()) < tol:
            break

    x_obj = torch.bmm(M, eta.unsqueeze(-1))[:, :9, 0]
    lg, lr = _log_terms(x_obj, eta[:, :9], f)
    palm_cos = _palm_cos(eta, u, moving, palm_col, palm_sign, palm_lean)
    return (
        eta[:, :9],
        start[:, :9],
        torch.logsumexp(lg, dim=-1),
        torch.logsumexp(lr, dim=-1),
        palm_cos,
        kept.sum(-1),
    )


# ---------------------------------------------------------------------- the compiled search (numba)
# The same search as :func:`_search`, one slice at a time in compiled scalar code: at this size
# (T x (K + L) 9-D Gaussians) torch spends its time dispatching ops, not computing. Work a slice
# provably cannot use is skipped (exactly, through upper bounds; see _nb_search).
try:  # numba comes with robosuite; without it the torch search is used
    import numba as _numba

    # fused multiply-adds (``contract``): 0.95 of the time, the same plans on the benchmark's 200 problems and
    # every catching record of a 250-throw run the same; with ``reassoc`` as well it took 1.09 of the time
    _jit = _numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})
except ImportError:  # pragma: no cover - numba is a dependency of robosuite
    _numba = None
    _jit = None

# A component whose log-density bound is this far below the best one is skipped: its share of the
# mixture is below exp(-_SKIP_GAP) = 4e-18, under float64 rounding.
_SKIP_GAP = 40.0
# Newton steps longer than this (m, rad, per coordinate) are replaced by the mean-shift step.
_NEWTON_RADIUS = 0.02
_LN2 = math.log(2.0)
# The first slice bound counts the pairs within this many nats of its top as 1, the others as exp(-it).
_BOUND_BAND = 12.0
# A slice whose bound is within this many nats of being skipped has it refined by the palm cone (eq. 12)
# after its exact eq. 10 weights; further above, the refinement rarely skips it and costs ~5% of the search.
_REFINE_BAND = 3.0


def _nb_retract(e, u, moving, col, sign, cos_t, sin_t, lc, ls):
    """In place on e (9,): Gram-Schmidt on e[3:6], e[6:9], then the palm cone (as :func:`_retract`; ``lc, ls``
    the lean's cosine and sine, :func:`_palm_normal`).

    Returns whether the palm was projected onto the cone.
    """
    projected = False
    a0, a1, a2 = e[3], e[4], e[5]
    s = 1.0 / math.sqrt(max(a0 * a0 + a1 * a1 + a2 * a2, 1e-24))
    a0, a1, a2 = a0 * s, a1 * s, a2 * s
    b0, b1, b2 = e[6], e[7], e[8]
    dot = a0 * b0 + a1 * b1 + a2 * b2
    b0, b1, b2 = b0 - dot * a0, b1 - dot * a1, b2 - dot * a2
    s = 1.0 / math.sqrt(max(b0 * b0 + b1 * b1 + b2 * b2, 1e-24))
    b0, b1, b2 = b0 * s, b1 * s, b2 * s
    if moving:
        # with a lean the axis is no column, so the rotation below turns both columns whole
        n0, n1, n2 = _nb_palm_vector(a0, a1, a2, b0, b1, b2, col, sign, lc, ls)
        c = n0 * u[0] + n1 * u[1] + n2 * u[2]
        if c < cos_t:
            projected = True
            q0, q1, q2 = n0 - c * u[0], n1 - c * u[1], n2 - c * u[2]
            s2 = q0 * q0 + q1 * q1 + q2 * q2
            if s2 > 1e-12:
                s = 1.0 / math.sqrt(s2)
                q0, q1, q2 = q0 * s, q1 * s, q2 * s
            elif col == 0 or ls != 0.0:
                q0, q1, q2 = b0, b1, b2
            else:
                q0, q1, q2 = a0, a1, a2
            m0 = cos_t * u[0] + sin_t * q0
            m1 = cos_t * u[1] + sin_t * q1
            m2 = cos_t * u[2] + sin_t * q2
            den = 1.0 + n0 * m0 + n1 * m1 + n2 * m2
            k0, k1, k2 = n0 + m0, n1 + m1, n2 + m2  # m = n + n'; the new palm normal is (m0, m1, m2)
            if ls != 0.0:  # v -> v - (k.v) / den k + 2 (n.v) n' on both columns
                fa = (k0 * a0 + k1 * a1 + k2 * a2) / den
                ga = 2.0 * (n0 * a0 + n1 * a1 + n2 * a2)
                fb = (k0 * b0 + k1 * b1 + k2 * b2) / den
                gb = 2.0 * (n0 * b0 + n1 * b1 + n2 * b2)
                a0, a1, a2 = a0 - fa * k0 + ga * m0, a1 - fa * k1 + ga * m1, a2 - fa * k2 + ga * m2
                b0, b1, b2 = b0 - fb * k0 + gb * m0, b1 - fb * k1 + gb * m1, b2 - fb * k2 + gb * m2
            else:
                if col != 0:
                    f = (k0 * a0 + k1 * a1 + k2 * a2) / den
                    a0, a1, a2 = a0 - f * k0, a1 - f * k1, a2 - f * k2
                else:
                    a0, a1, a2 = sign * m0, sign * m1, sign * m2
                if col != 1:
                    f = (k0 * b0 + k1 * b1 + k2 * b2) / den
                    b0, b1, b2 = b0 - f * k0, b1 - f * k1, b2 - f * k2
                else:
                    b0, b1, b2 = sign * m0, sign * m1, sign * m2
    e[3], e[4], e[5] = a0, a1, a2
    e[6], e[7], e[8] = b0, b1, b2
    return projected


def _nb_tri_squares(d, P, c, j0, j1):
    """sum over j in [j0, j1) of z_j^2, z = d^T P[c] with P[c] upper triangular."""
    q = 0.0
    for j in range(j0, j1):
        z = 0.0
        for i in range(j + 1):
            z += d[i] * P[c, i, j]
        q += z * z
    return q


def _nb_log_dens(x, mu, P, cst, out, d):
    """out[c] = log pi_c N(x | mu_c, Sigma_c) (-inf when negligible); returns the largest value.

    As :func:`_nb_log_dens_lead` from component 0.
    """
    return _nb_log_dens_lead(x, mu, P, cst, out, d, 0)[0]


def _nb_log_dens_lead(x, mu, P, cst, out, d, lead):
    """out[c] = log pi_c N(x | mu_c, Sigma_c) (-inf when negligible); returns (largest value, its index).

    z = d^T P_c with d = (x - mu_c) in orientation-first order (x[3:9], then x[0:3]) and P_c upper
    triangular (P_c P_c^T the precision in that order): its first j entries depend on the first j
    coordinates only, and the sum of their squares grows with j. So after three and after six
    entries (the first column's part, then the orientation marginal's) the partial sum bounds the
    density from above, and a component whose bound is _SKIP_GAP below the best value found is not
    evaluated further. Component ``lead`` (the best of the last call, along an ascent) is evaluated
    first, so the best is known early. ``d`` (9,) is scratch.
    """
    best = -np.inf
    arg = lead
    C = mu.shape[0]
    for cc in range(C + 1):
        c = lead if cc == 0 else cc - 1
        if cc > 0 and c == lead:
            continue
        for i in range(6):
            d[i] = x[i + 3] - mu[c, i + 3]
        for i in range(3):
            d[6 + i] = x[i] - mu[c, i]
        floor = 2.0 * (cst[c] - best + _SKIP_GAP)  # q above it: negligible
        q = _nb_tri_squares(d, P, c, 0, 3)
        if q > floor:
            out[c] = -np.inf
            continue
        q += _nb_tri_squares(d, P, c, 3, 6)
        if q > floor:
            out[c] = -np.inf
            continue
        q += _nb_tri_squares(d, P, c, 6, 9)
        val = cst[c] - 0.5 * q
        out[c] = val
        if val > best:
            best = val
            arg = c
    return best, arg


def _nb_logsumexp(x, top):
    s = 0.0
    for i in range(x.shape[0]):
        if x[i] > top - _SKIP_GAP:
            s += math.exp(x[i] - top)
    return top + math.log(s)


def _nb_accumulate(logp, top, lam, h, x, newton, A, b, N, r, g):
    """Mean-shift sums at x: A = sum_c r_c Lambda_c, b = sum_c r_c Lambda_c mu_c (r = softmax(logp)).

    With ``newton``, N = A - Cov_r(g_c) is minus the Hessian of the log-density at x, where
    g_c = Lambda_c (mu_c - x) are the components' gradients (their r-weighted mean is b - A x, the
    gradient of the log-density). Negligible r are skipped. ``r`` (C,) and ``g`` (9,) are scratch.
    """
    C = logp.shape[0]
    total = 0.0
    for c in range(C):
        if logp[c] > top - _SKIP_GAP:
            r[c] = math.exp(logp[c] - top)
            total += r[c]
        else:
            r[c] = 0.0
    inv = 1.0 / total
    for i in range(9):
        b[i] = 0.0
        for j in range(i + 1):
            A[i, j] = 0.0
            N[i, j] = 0.0
    for c in range(C):  # the lower triangles, mirrored at the end
        w = r[c] * inv
        if w == 0.0:
            continue
        for i in range(9):
            b[i] += w * h[c, i]
            for j in range(i + 1):
                A[i, j] += w * lam[c, i, j]
        if newton:
            for i in range(9):
                s = h[c, i]
                for j in range(9):
                    s -= lam[c, i, j] * x[j]
                g[i] = s
            for i in range(9):
                wg = w * g[i]
                for j in range(i + 1):
                    N[i, j] -= wg * g[j]
    for i in range(9):
        for j in range(i):
            A[j, i] = A[i, j]
    if newton:
        for i in range(9):
            s = b[i]
            for j in range(9):
                s -= A[i, j] * x[j]
            g[i] = s
        for i in range(9):
            for j in range(i + 1):
                N[i, j] += A[i, j] + g[i] * g[j]
                N[j, i] = N[i, j]


def _nb_rotate_add(Ao, Rt, A):
    """A += Omega Ao Omega^T for Ao (9, 9) symmetric in the object frame, Omega = diag(Rt, Rt, Rt).

    Block by block, Rt Ao_ij Rt^T, the lower blocks only (the upper ones mirror them).
    """
    for bi in range(3):
        for bj in range(bi + 1):
            for a in range(3):
                t0 = (
                    Rt[a, 0] * Ao[3 * bi, 3 * bj]
                    + Rt[a, 1] * Ao[3 * bi + 1, 3 * bj]
                    + Rt[a, 2] * Ao[3 * bi + 2, 3 * bj]
                )
                t1 = (
                    Rt[a, 0] * Ao[3 * bi, 3 * bj + 1]
                    + Rt[a, 1] * Ao[3 * bi + 1, 3 * bj + 1]
                    + Rt[a, 2] * Ao[3 * bi + 2, 3 * bj + 1]
                )
                t2 = (
                    Rt[a, 0] * Ao[3 * bi, 3 * bj + 2]
                    + Rt[a, 1] * Ao[3 * bi + 1, 3 * bj + 2]
                    + Rt[a, 2] * Ao[3 * bi + 2, 3 * bj + 2]
                )
                for c in range(3):
                    val = t0 * Rt[c, 0] + t1 * Rt[c, 1] + t2 * Rt[c, 2]
                    A[3 * bi + a, 3 * bj + c] += val
                    if bi != bj:
                        A[3 * bj + c, 3 * bi + a] += val


def _nb_cross_sum(e, v3, v4, v5, v6, v7, v8):
    """The orientation rows of J^T v for a 9-vector v (its entries 3-8 given), J the tangent basis of the
    pose e (see :func:`_nb_tangent_sandwich`): r_1 x v[3:6] + r_2 x v[6:9], r_b = e[3b:3b+3]."""
    s0 = e[4] * v5 - e[5] * v4
    s1 = e[5] * v3 - e[3] * v5
    s2 = e[3] * v4 - e[4] * v3
    s0 += e[7] * v8 - e[8] * v7
    s1 += e[8] * v6 - e[6] * v8
    s2 += e[6] * v7 - e[7] * v6
    return s0, s1, s2


def _nb_tangent_sandwich(A, e, AJ, H):
    """H (6, 6, lower triangle) = J^T A J for A (9, 9) symmetric and the tangent basis J of the pose e.

    J maps d = [dp; omega] to d eta = [dp; omega x r_1; omega x r_2] (r_b = e[3b:3b+3]); its
    orientation blocks are -[r_b]x, so for any 3-vector v, (-[r_b]x)^T v = r_b x v: A J and J^T (A J)
    take two cross products per column instead of dense 9 x 6 products. ``AJ`` (9, 6) is scratch.
    """
    for i in range(9):
        for c in range(3):
            AJ[i, c] = A[i, c]
        AJ[i, 3], AJ[i, 4], AJ[i, 5] = _nb_cross_sum(e, A[i, 3], A[i, 4], A[i, 5], A[i, 6], A[i, 7], A[i, 8])
    for a in range(3):
        for c in range(a + 1):
            H[a, c] = AJ[a, c]
    for c in range(6):
        H[3, c], H[4, c], H[5, c] = _nb_cross_sum(
            e, AJ[3, c], AJ[4, c], AJ[5, c], AJ[6, c], AJ[7, c], AJ[8, c]
        )


def _nb_cholesky(S, n):
    """In place: the lower Cholesky factor of S[:n, :n], its diagonal stored as reciprocals (the
    solves multiply); returns log det, or nan if not positive definite.

    The determinant is accumulated as a product (brought back to [1, 2) when it leaves [2^-64, 2^64]):
    one logarithm instead of n.
    """
    det = 1.0
    scale = 0.0
    for j in range(n):
        s = S[j, j]
        for k in range(j):
            s -= S[j, k] * S[j, k]
        if not s > 0.0:
            return np.nan
        det *= s
        if det > 1.8446744073709552e19 or det < 5.421010862427522e-20:
            e = math.floor(math.log2(det))
            det = math.ldexp(det, -e)
            scale += e
        inv = 1.0 / math.sqrt(s)
        S[j, j] = inv
        for i in range(j + 1, n):
            t = S[i, j]
            for k in range(j):
                t -= S[i, k] * S[j, k]
            S[i, j] = t * inv
    return math.log(det) + scale * _LN2


def _nb_forward(Lf, b, y, n):
    """y = L^-1 b for the factor of :func:`_nb_cholesky`; returns |y|^2 (= b^T (L L^T)^-1 b)."""
    sq = 0.0
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= Lf[i, k] * y[k]
        s *= Lf[i, i]
        y[i] = s
        sq += s * s
    return sq


def _nb_backward(Lf, x, n):
    """In place: x = L^-T x for the factor of :func:`_nb_cholesky`."""
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= Lf[k, i] * x[k]
        x[i] = s * Lf[i, i]


def _nb_cho_solve(Lf, b, x, n):
    """x = (L L^T)^-1 b for the factor of :func:`_nb_cholesky`."""
    _nb_forward(Lf, b, x, n)
    _nb_backward(Lf, x, n)


def _nb_insert(vals, idx, count, val, item):
    """Keep vals[:count] sorted descending (at most len(vals) entries); returns the new count."""
    n = vals.shape[0]
    if count == n and not val > vals[n - 1]:
        return count
    pos = count if count < n else n - 1
    while pos > 0 and vals[pos - 1] < val:
        if pos < n:
            vals[pos] = vals[pos - 1]
            idx[pos] = idx[pos - 1]
        pos -= 1
    vals[pos] = val
    idx[pos] = item
    return count + 1 if count < n else n


def _nb_insert_row(vals, idx, X, count, val, item, x):
    """:func:`_nb_insert` that also keeps the row x (9,) of each entry in X."""
    n = vals.shape[0]
    if count == n and not val > vals[n - 1]:
        return count
    pos = count if count < n else n - 1
    while pos > 0 and vals[pos - 1] < val:
        if pos < n:
            vals[pos] = vals[pos - 1]
            idx[pos] = idx[pos - 1]
            for i in range(9):
                X[pos, i] = X[pos - 1, i]
        pos -= 1
    vals[pos] = val
    idx[pos] = item
    for i in range(9):
        X[pos, i] = x[i]
    return count + 1 if count < n else n


def _nb_product_weight(
    k, l_, Rt, have_cov, cov_m, cov_g, mu_m, mu_r, cov_r, log_wk, log_wl, S, tmp3, delta, xs
):
    """Exact log eq. 10 weight of the pair (k, l) at a slice (NaN if S is singular).

    Leaves S's factor in S and L^-1 (mu'_k - mu_l) in xs: ``_nb_backward(S, xs, 9)`` makes it
    S^-1 (mu'_k - mu_l), for the product's mean (eq. 9), when the pair is kept.

    The moved grasp covariance (eq. 6, blocks R Sigma_ij R^T) is formed on first use (``have_cov``).
    """
    if not have_cov[k]:
        have_cov[k] = True
        for bi in range(3):
            for bj in range(3):
                for a in range(3):
                    for y_ in range(3):
                        s = 0.0
                        for x_ in range(3):
                            s += Rt[a, x_] * cov_g[k, 3 * bi + x_, 3 * bj + y_]
                        tmp3[a, y_] = s
                for a in range(3):
                    for c in range(3):
                        cov_m[k, 3 * bi + a, 3 * bj + c] = (
                            tmp3[a, 0] * Rt[c, 0] + tmp3[a, 1] * Rt[c, 1] + tmp3[a, 2] * Rt[c, 2]
                        )
    for i in range(9):
        delta[i] = mu_m[k, i] - mu_r[l_, i]
        for j in range(i + 1):
            S[i, j] = cov_m[k, i, j] + cov_r[l_, i, j]
    log_det = _nb_cholesky(S, 9)
    quad = _nb_forward(S, delta, xs, 9)
    return log_wk[k] + log_wl[l_] - 0.5 * (9.0 * math.log(2.0 * math.pi) + log_det + quad)


def _nb_cone_quad(S, y, mu_r, cov_r, l_, a, o, cos_b, w, z):
    """A lower bound of the Mahalanobis distance of eq. 10's product component (k, l) to the palm cone.

    The product N(mu_kl, Sigma_kl) of the pair whose exact weight :func:`_nb_product_weight` just
    formed (S's factor in S, y = L^-1 (mu'_k - mu_l)) peaks at its mean, where the quadratic of its
    maximum is q = |y|^2. Every ascent pose keeps its palm column n (entries o..o+2) on the cone's
    side a . n >= cos_b (a = the palm sign times the incoming direction), so its maximum there is at
    most that of the half-space: q + max(0, cos_b - a . mu_kl,n)^2 / (a^T Sigma_kl,nn a), with
    Sigma_kl = Sigma_l - Sigma_l S^-1 Sigma_l and mu_kl = mu_l + Sigma_l S^-1 (mu'_k - mu_l).
    ``w``, ``z`` (9,) are scratch.
    """
    quad = 0.0
    for i in range(9):
        quad += y[i] * y[i]
    a0, a1, a2 = a[0], a[1], a[2]
    for i in range(9):  # w = Sigma_l a, a in the palm block
        w[i] = cov_r[l_, i, o] * a0 + cov_r[l_, i, o + 1] * a1 + cov_r[l_, i, o + 2] * a2
    zz = _nb_forward(S, w, z, 9)
    zy = 0.0
    for i in range(9):
        zy += z[i] * y[i]
    var = w[o] * a0 + w[o + 1] * a1 + w[o + 2] * a2 - zz
    gap = cos_b - (mu_r[l_, o] * a0 + mu_r[l_, o + 1] * a1 + mu_r[l_, o + 2] * a2 + zy)
    if gap > 0.0 and var > 1e-300:
        quad += gap * gap / var
    return quad


def _nb_lower_pair(pair_b, i, value, top):
    """pair_b[i] = min(pair_b[i], value); returns the change of the bound's sum (terms exp(b - top))."""
    old = pair_b[i]
    if not value < old:
        return 0.0
    pair_b[i] = value
    if old <= top - _SKIP_GAP:  # not in the sum
        return 0.0
    return math.exp(value - top) - math.exp(old - top)


def _nb_to_object(e, Rt, pt, x):
    """x = Omega^T (e - P): the pose e (9,) in the object frame of rotation Rt, position pt."""
    for a in range(3):
        x[a] = Rt[0, a] * (e[0] - pt[0]) + Rt[1, a] * (e[1] - pt[1]) + Rt[2, a] * (e[2] - pt[2])
        x[3 + a] = Rt[0, a] * e[3] + Rt[1, a] * e[4] + Rt[2, a] * e[5]
        x[6 + a] = Rt[0, a] * e[6] + Rt[1, a] * e[7] + Rt[2, a] * e[8]


def _nb_valid(ts, p, R, v, hand):
    """Whether the inputs are finite and obj_R holds rotations (the checks of ``CatchPlanner._inputs``)."""
    for x in (ts.ravel(), p.ravel(), R.ravel(), v.ravel(), hand):
        for i in range(x.shape[0]):
            if not math.isfinite(x[i]):
                return False
    for t in range(R.shape[0]):
        for a in range(3):
            for b in range(3):
                s = R[t, 0, a] * R[t, 0, b] + R[t, 1, a] * R[t, 1, b] + R[t, 2, a] * R[t, 2, b]
                if abs(s - (1.0 if a == b else 0.0)) > 1e-3:
                    return False
        for a in range(3):
            b, c = (a + 1) % 3, (a + 2) % 3
            cross = R[t, b, 0] * R[t, c, 1] - R[t, c, 0] * R[t, b, 1]
            if abs(R[t, a, 2] - cross) > 1.0:
                return False
    return True


def _nb_search(
    ts, p, R, v, hand,
    mu_g, P_g, c_g, lam_g, h_g, cov_g,
    mu_r, P_r, c_r, lam_r, h_r, cov_r,
    log_wk, log_wl, P_kl, c_kl, e_kl,
    n_cand, n_keep, steps, step_size, log_ratio, position_only, col, sign, palm_d, tol,
    thr_g, thr_r, prune_slices, best_only, newton, shell, stride, out, lean_c, lean_s, kkt,
):  # fmt: skip
    """The search of :meth:`CatchPlanner.plan` (same steps as :func:`_search`), slice by slice.

    Slices are visited from the highest upper bound on their joint log-density down. With
    ``prune_slices`` a slice is skipped when its bound shows it cannot be chosen: below the best
    feasible joint found (``best_only``: the highest-likelihood selection), or below both the sum
    of the thresholds (never feasible) and the best joint found (never the infeasible fallback).
    A skipped slice reports the hand pose (retracted) with its densities and ``kept`` = 0. With
    ``stride`` > 1 only every stride-th slice (and the last) is searched first, then the neighbours of
    their choice within stride - 1; the others are skipped.

    With ``kkt`` (``cone_step: kkt``) a step leaving the palm cone is held to the cone's linearization in the
    step's own metric (:func:`_nb_cone_tangent`), so the ascent ends at the constrained maximum.

    Writes ``out`` (T, 23): eta, start, log_g, log_r, palm_cos, kept, feasible per slice; for a slice skipped
    by its bound, log_g, log_r and palm_cos are NaN and feasible 0 until :func:`_nb_fill_skipped` evaluates the
    hand pose there. Such a slice cannot change the choice: its bound, and so the joint density of any pose
    there, is below the best joint found (it is not the infeasible fallback) and below the best feasible one
    or the thresholds' sum (it is not chosen, and not feasible unless a searched slice is). Returns
    ``(valid, index, any_feasible)``: ``valid`` is False (nothing computed) when the inputs fail
    the checks of :func:`_nb_valid`; ``index`` is the chosen slice.

    The bound: the joint density is the sum of the K x L product components (eq. 8-10), so its
    maximum is at most the sum of their maxima, log w_kl - 1/2 log det(2 pi Sigma_kl) =
    log pi_k pi_l - 9 log 2 pi - 1/2 (log det Sigma_k + log det Sigma_l) - q_kl / 2, with q_kl the
    Mahalanobis distance of eq. 10 (det S cancels). A lower bound of q_kl (the block-scalar bound of
    S, see _numba_terms) bounds it from above (c_kl + e_kl - q / 2); the first visit uses the
    bound's position part (three of the nine terms of q, computed once a slice and kept for the
    slice's pair loop), the pair loop the whole quadratic of the pairs it short-lists. Every pose the
    ascent visits has its palm on the eq. 12 cone's side, so a slice near being skipped has the pairs
    whose exact weights it forms bounded by their maxima over that half-space (:func:`_nb_cone_quad`),
    and is skipped if that bound shows it cannot be chosen, before its ascent.
    """
    if not _nb_valid(ts, p, R, v, hand):
        return False, -1, False
    T, K, L = p.shape[0], mu_g.shape[0], mu_r.shape[0]
    cos_t = min(palm_d + _PALM_MARGIN, 1.0)
    sin_t = math.sqrt(1.0 - cos_t * cos_t)
    u = np.zeros((T, 3))
    moving = np.zeros(T, dtype=np.bool_)
    for t in range(T):
        s2 = v[t, 0] ** 2 + v[t, 1] ** 2 + v[t, 2] ** 2
        if s2 > _TINY_SPEED**2:
            moving[t] = True
            s = -1.0 / math.sqrt(s2)
            for a in range(3):
                u[t, a] = v[t, a] * s
    # upper bounds of the joint log-density per slice, from the pairs' position parts (see the docstring)
    bound = np.empty(T)
    mu_mt = np.empty((T, K, 9))  # the moved grasp means (eq. 5) per slice
    q_pos = np.empty((T, K * L))
    for t in range(T):
        Rt, pt = R[t], p[t]
        for k in range(K):
            for a in range(3):
                for blk in range(3):
                    mu_mt[t, k, 3 * blk + a] = (
                        Rt[a, 0] * mu_g[k, 3 * blk]
                        + Rt[a, 1] * mu_g[k, 3 * blk + 1]
                        + Rt[a, 2] * mu_g[k, 3 * blk + 2]
                    )
                mu_mt[t, k, a] += pt[a]
        top = -np.inf
        for k in range(K):
            m0, m1, m2 = mu_mt[t, k, 0], mu_mt[t, k, 1], mu_mt[t, k, 2]
            for l_ in range(L):
                d0, d1, d2 = m0 - mu_r[l_, 0], m1 - mu_r[l_, 1], m2 - mu_r[l_, 2]
                z0 = d0 * P_kl[k, l_, 0, 0]
                z1 = d0 * P_kl[k, l_, 0, 1] + d1 * P_kl[k, l_, 1, 1]
                z2 = d0 * P_kl[k, l_, 0, 2] + d1 * P_kl[k, l_, 1, 2] + d2 * P_kl[k, l_, 2, 2]
                q = z0 * z0 + z1 * z1 + z2 * z2
                q_pos[t, k * L + l_] = q
                top = max(top, c_kl[k, l_] + e_kl[k, l_] - 0.5 * q)
        # logsumexp over the pairs without exponentials: 1 for those within _BOUND_BAND of the top,
        # exp(-_BOUND_BAND) for the others
        near = 0
        for k in range(K):
            for l_ in range(L):
                if c_kl[k, l_] + e_kl[k, l_] - 0.5 * q_pos[t, k * L + l_] > top - _BOUND_BAND:
                    near += 1
        bound[t] = top + math.log(near + (K * L - near) * math.exp(-_BOUND_BAND))
    order = np.argsort(-bound)

    # scratch
    cov_m = np.empty((K, 9, 9))
    have_cov = np.zeros(K, dtype=np.bool_)
    cand_v = np.empty(n_cand)
    cand_i = np.empty(n_cand, dtype=np.int64)
    keep_v = np.empty(n_keep)
    keep_i = np.empty(n_keep, dtype=np.int64)
    keep_x = np.empty((n_keep, 9))
    listed = np.zeros(K * L, dtype=np.bool_)
    pair_b = np.empty(K * L)
    w_b = np.empty(K * L)
    full_q = np.zeros(K * L, dtype=np.bool_)
    S = np.empty((9, 9))
    tmp3 = np.empty((3, 3))
    delta = np.empty(9)
    xs = np.empty(9)
    e = np.empty(9)
    prev = np.empty(9)
    x_obj = np.empty(9)
    lg = np.empty(K)
    lr = np.empty(L)
    rg = np.empty(K)
    rr = np.empty(L)
    gsc = np.empty(9)
    Ag = np.empty((9, 9))
    bg = np.empty(9)
    Ar = np.empty((9, 9))
    br = np.empty(9)
    gv = np.empty(9)
    lead_g = 0
    lead_r = 0
    hand_lrt = np.nan  # the reach log-density of the hand pose where no palm projection moves it
    hand_moved = False
    AJ = np.empty((9, 6))
    H = np.empty((6, 6))
    Hn = np.empty((6, 6))
    Ng = np.empty((9, 9))
    Nr = np.empty((9, 9))
    rhs = np.empty(6)
    dstep = np.empty(6)
    a_palm = np.zeros(3)
    a6 = np.zeros(6)
    y6 = np.empty(6)
    o_palm = 3 + 3 * col
    w9 = np.empty(9)
    z9 = np.empty(9)
    thr_sum = thr_g + thr_r
    best_feasible = -np.inf
    best_joint = -np.inf
    # Visiting order: with stride > 1 the coarse slices first (every stride-th and the last), then the
    # neighbours of the coarse choice within stride - 1, then the rest, skipped (``forced_from`` on).
    visit = np.empty(T, dtype=np.int64)
    queued = np.zeros(T, dtype=np.bool_)
    n_visit = 0
    for oi in range(T):
        t = order[oi]
        if stride == 1 or t % stride == 0 or t == T - 1:
            visit[n_visit] = t
            queued[t] = True
            n_visit += 1
    forced_from = T
    vi = 0
    while vi < T:
        if vi == n_visit:  # the coarse pass is done (stride > 1): refine around its choice
            centre, _ = _nb_choose(out, queued, best_only)
            for off in range(1, stride):
                for n in (centre - off, centre + off):
                    if 0 <= n < T and not queued[n]:
                        visit[n_visit] = n
                        queued[n] = True
                        n_visit += 1
            forced_from = n_visit
            for n in range(T):
                if not queued[n]:
                    visit[n_visit] = n
                    queued[n] = True
                    n_visit += 1
        t = visit[vi]
        vi += 1
        Rt, pt = R[t], p[t]
        # The joint a slice's bound must reach not to be skipped: the best feasible joint found (best_only),
        # or the lower of the thresholds' sum (never feasible) and the best joint found (never the fallback).
        line = max(best_feasible if best_only else -np.inf, min(thr_sum, best_joint))
        skip = vi > forced_from or (prune_slices and bound[t] < line - 1e-6)
        count = 0
        if not skip:
            mu_m = mu_mt[t]
            for k in range(K):
                have_cov[k] = False
            # short list: the n_cand highest upper bounds of the eq. 10 weights (position part first),
            # log pi_k pi_l N-bound(mu'_k - mu_l) with Sigma'_k + Sigma_l replaced by its block-scalar
            # bounds (see _numba_terms); each pair's bound on its product's maximum (pair_b) on the way.
            pair_top = -np.inf
            for k in range(K):
                for l_ in range(L):
                    q = q_pos[t, k * L + l_]
                    base = c_kl[k, l_]
                    if count == n_cand and not base - 0.5 * q > cand_v[n_cand - 1]:
                        w_b[k * L + l_] = base - 0.5 * q  # q: its position part
                        full_q[k * L + l_] = False
                        pair_b[k * L + l_] = w_b[k * L + l_] + e_kl[k, l_]
                        pair_top = max(pair_top, pair_b[k * L + l_])
                        continue
                    for i in range(9):
                        delta[i] = mu_m[k, i] - mu_r[l_, i]
                    for j in range(3, 9):
                        z = 0.0
                        for i in range(j + 1):
                            z += delta[i] * P_kl[k, l_, i, j]
                        q += z * z
                    w_b[k * L + l_] = base - 0.5 * q
                    full_q[k * L + l_] = True
                    pair_b[k * L + l_] = w_b[k * L + l_] + e_kl[k, l_]
                    pair_top = max(pair_top, pair_b[k * L + l_])
                    count = _nb_insert(cand_v, cand_i, count, base - 0.5 * q, k * L + l_)
            # the slice's own bound (the sum over pairs of their maxima): no ascent if it cannot be chosen
            tight = _nb_logsumexp(pair_b, pair_top)
            skip = prune_slices and tight < line - 1e-6
        if not skip:
            # Near being skipped, the exact pairs' maxima are refined by the palm cone (its column linear
            # in eta): cos palm_d, the margin below the retraction's cos_t, so rounding cannot break it.
            refine = prune_slices and moving[t] and col < 2 and lean_s == 0.0 and tight - line < _REFINE_BAND
            moved_sum = 0.0
            if refine:
                for a in range(3):
                    a_palm[a] = sign * u[t, a]
            # exact eq. 10 weights down the short list, the n_keep heaviest; done when no remaining
            # bound can beat the lightest of them (then they are the n_keep heaviest of all K x L)
            n_kept = 0
            for ci in range(count):
                if n_kept == n_keep and keep_v[n_keep - 1] >= cand_v[ci]:
                    break
                k = cand_i[ci] // L
                l_ = cand_i[ci] - k * L
                lw = _nb_product_weight(
                    k, l_, Rt, have_cov, cov_m, cov_g, mu_m, mu_r, cov_r, log_wk, log_wl, S, tmp3, delta, xs
                )
                if refine and lw == lw:
                    qc = _nb_cone_quad(S, xs, mu_r, cov_r, l_, a_palm, o_palm, palm_d, w9, z9)
                    moved_sum += _nb_lower_pair(
                        pair_b, cand_i[ci], c_kl[k, l_] + e_kl[k, l_] - 0.5 * qc, pair_top
                    )
                if lw == lw and (n_kept < n_keep or lw > keep_v[n_keep - 1]):  # not NaN (a singular S)
                    _nb_backward(S, xs, 9)
                    n_kept = _nb_insert_row(keep_v, keep_i, keep_x, n_kept, lw, cand_i[ci], xs)
            if count == n_cand and (n_kept < n_keep or keep_v[n_keep - 1] < cand_v[n_cand - 1]):
                # not proven within the short list: the other pairs, each skipped by its bound (the
                # one of the first pass, then the full quadratic's where that was the position part)
                for ci in range(count):
                    listed[cand_i[ci]] = True
                for k in range(K):
                    for l_ in range(L):
                        if listed[k * L + l_]:
                            continue
                        if n_kept == n_keep and not w_b[k * L + l_] > keep_v[n_keep - 1]:
                            continue
                        for i in range(9):
                            delta[i] = mu_m[k, i] - mu_r[l_, i]
                        if not full_q[k * L + l_]:
                            q = 0.0
                            for j in range(9):
                                z = 0.0
                                for i in range(j + 1):
                                    z += delta[i] * P_kl[k, l_, i, j]
                                q += z * z
                            if n_kept == n_keep and not c_kl[k, l_] - 0.5 * q > keep_v[n_keep - 1]:
                                continue
                        lw = _nb_product_weight(
                            k,
                            l_,
                            Rt,
                            have_cov,
                            cov_m,
                            cov_g,
                            mu_m,
                            mu_r,
                            cov_r,
                            log_wk,
                            log_wl,
                            S,
                            tmp3,
                            delta,
                            xs,
                        )
                        if refine and lw == lw:
                            qc = _nb_cone_quad(S, xs, mu_r, cov_r, l_, a_palm, o_palm, palm_d, w9, z9)
                            moved_sum += _nb_lower_pair(
                                pair_b, k * L + l_, c_kl[k, l_] + e_kl[k, l_] - 0.5 * qc, pair_top
                            )
                        if lw == lw and (n_kept < n_keep or lw > keep_v[n_keep - 1]):
                            _nb_backward(S, xs, 9)
                            n_kept = _nb_insert_row(keep_v, keep_i, keep_x, n_kept, lw, k * L + l_, xs)
                for ci in range(count):
                    listed[cand_i[ci]] = False
            if refine:
                # the slice's bound again, the exactly weighted pairs' maxima held to the palm cone's side:
                # its sum updated by their changes, summed anew if they carried nearly all of it
                s0 = math.exp(tight - pair_top)
                if s0 + moved_sum > 1e-8 * s0:
                    tight = pair_top + math.log(s0 + moved_sum)
                else:
                    top2 = -np.inf
                    for i in range(K * L):
                        top2 = max(top2, pair_b[i])
                    tight = _nb_logsumexp(pair_b, top2)
                skip = tight < line - 1e-6
        if skip:
            for i in range(9):
                e[i] = hand[i]
            hand_moved = _nb_retract(e, u[t], moving[t], col, sign, cos_t, sin_t, lean_c, lean_s)
            out[t, 21] = 0.0
        else:
            # the kept component closest to the hand (eq. 9 means)
            best_d = np.inf
            kept = 0
            for ki in range(n_kept):
                if keep_v[ki] < keep_v[0] + log_ratio:
                    continue
                kept += 1
                l_ = keep_i[ki] - (keep_i[ki] // L) * L
                dd = 0.0
                for i in range(9):
                    m = mu_r[l_, i]
                    for j in range(9):
                        m += cov_r[l_, i, j] * keep_x[ki, j]
                    xs[i] = m
                    if i < 3 or not position_only:
                        dd += (m - hand[i]) ** 2
                if dd < best_d:
                    best_d = dd
                    for i in range(9):
                        e[i] = xs[i]
            out[t, 21] = kept
            if kept == 0:
                for i in range(9):
                    e[i] = hand[i]
            on_cone = _nb_retract(e, u[t], moving[t], col, sign, cos_t, sin_t, lean_c, lean_s)
            for i in range(9):
                out[t, 9 + i] = e[i]
            # ascent (eq. 11): Gauss-Newton on the mean-shift quadratic in the tangent space
            for _ in range(steps):
                _nb_to_object(e, Rt, pt, x_obj)
                top_g, lead_g = _nb_log_dens_lead(x_obj, mu_g, P_g, c_g, lg, gsc, lead_g)
                top_r_, lead_r = _nb_log_dens_lead(e, mu_r, P_r, c_r, lr, gsc, lead_r)
                _nb_accumulate(lg, top_g, lam_g, h_g, x_obj, newton and not on_cone, Ag, bg, Ng, rg, gsc)
                _nb_accumulate(lr, top_r_, lam_r, h_r, e, newton and not on_cone, Ar, br, Nr, rr, gsc)
                # In the robot frame: the gradient g = Omega (bg - Ag x_obj) + (br - Ar e), the
                # mean-shift matrix A = Omega Ag Omega^T + Ar; the tangent step's H = J^T A J, rhs = J^T g.
                for i in range(9):
                    gi = bg[i]
                    ri = br[i]
                    for j in range(9):
                        gi -= Ag[i, j] * x_obj[j]
                        ri -= Ar[i, j] * e[j]
                    bg[i] = gi
                    br[i] = ri
                for blk in range(3):
                    for a in range(3):
                        gv[3 * blk + a] = (
                            Rt[a, 0] * bg[3 * blk] + Rt[a, 1] * bg[3 * blk + 1] + Rt[a, 2] * bg[3 * blk + 2]
                        ) + br[3 * blk + a]
                for a in range(3):
                    rhs[a] = gv[a]
                rhs[3], rhs[4], rhs[5] = _nb_cross_sum(e, gv[3], gv[4], gv[5], gv[6], gv[7], gv[8])
                _nb_rotate_add(Ag, Rt, Ar)
                _nb_tangent_sandwich(Ar, e, AJ, H)
                # On the palm cone the projected iteration's fixed point depends on the step's matrix:
                # there the mean-shift step is kept (the fixed point of the paper's ascent). With ``kkt`` every
                # step is held to the cone's linearization instead, whose fixed point is the constrained maximum.
                use_newton = newton and not on_cone
                tangent = kkt and moving[t]
                if tangent:
                    n0, n1, n2 = _nb_palm_vector(
                        e[3], e[4], e[5], e[6], e[7], e[8], col, sign, lean_c, lean_s
                    )
                    a6[3] = n1 * u[t, 2] - n2 * u[t, 1]  # d(n.u) / d omega = n x u
                    a6[4] = n2 * u[t, 0] - n0 * u[t, 2]
                    a6[5] = n0 * u[t, 1] - n1 * u[t, 0]
                    room = cos_t - (n0 * u[t, 0] + n1 * u[t, 1] + n2 * u[t, 2])  # <= 0 after the retraction
                if use_newton:
                    # Newton: minus the Riemannian Hessian, J^T N J minus the curvature of the
                    # rotation, sum_i sym(g_i r_i^T) - (g_i . r_i) I over both columns r_i.
                    _nb_rotate_add(Ng, Rt, Nr)
                    _nb_tangent_sandwich(Nr, e, AJ, Hn)
                    for blk in (1, 2):
                        gr = (
                            gv[3 * blk] * e[3 * blk]
                            + gv[3 * blk + 1] * e[3 * blk + 1]
                            + gv[3 * blk + 2] * e[3 * blk + 2]
                        )
                        for a in range(3):
                            for c in range(a + 1):
                                cc = 0.5 * (
                                    gv[3 * blk + a] * e[3 * blk + c] + gv[3 * blk + c] * e[3 * blk + a]
                                )
                                if a == c:
                                    cc -= gr
                                Hn[3 + a, 3 + c] -= cc
                    ld = _nb_cholesky(Hn, 6)
                    use_newton = ld == ld
                if use_newton:
                    _nb_cho_solve(Hn, rhs, dstep, 6)
                    if tangent:
                        _nb_cone_tangent(Hn, a6, room, dstep, y6)
                    for c in range(6):  # far from a maximum Newton may jump basins: mean-shift there
                        if abs(dstep[c]) > _NEWTON_RADIUS:
                            use_newton = False
                if not use_newton:
                    log_det = _nb_cholesky(H, 6)
                    if log_det != log_det:  # not positive definite (degenerate): stay at the current pose
                        break
                    _nb_cho_solve(H, rhs, dstep, 6)
                    if tangent:
                        _nb_cone_tangent(H, a6, room, dstep, y6)
                for i in range(9):
                    prev[i] = e[i]
                for a in range(3):
                    e[a] += step_size * dstep[a]
                w0, w1, w2 = dstep[3], dstep[4], dstep[5]
                for blk in (1, 2):  # d r_b = omega x r_b
                    r0, r1, r2 = prev[3 * blk], prev[3 * blk + 1], prev[3 * blk + 2]
                    e[3 * blk] += step_size * (w1 * r2 - w2 * r1)
                    e[3 * blk + 1] += step_size * (w2 * r0 - w0 * r2)
                    e[3 * blk + 2] += step_size * (w0 * r1 - w1 * r0)
                on_cone = _nb_retract(e, u[t], moving[t], col, sign, cos_t, sin_t, lean_c, lean_s)
                # The palm projection can undo most of a step: watch eta itself.
                moved = 0.0
                for i in range(9):
                    moved = max(moved, abs(e[i] - prev[i]))
                if tol > 0.0 and moved < tol:
                    break
        for i in range(9):
            out[t, i] = e[i]
            if skip:
                out[t, 9 + i] = e[i]
        if skip and vi <= forced_from:
            # Skipped by its bound: it can be neither chosen nor the only feasible slice (see the docstring),
            # so its densities at the hand pose are left for _nb_fill_skipped, when they are read.
            out[t, 18] = out[t, 19] = out[t, 20] = np.nan
            out[t, 22] = 0.0
            continue
        _nb_to_object(e, Rt, pt, x_obj)
        lgt = _nb_logsumexp(lg, _nb_log_dens_lead(x_obj, mu_g, P_g, c_g, lg, gsc, lead_g)[0])
        if skip and not hand_moved and hand_lrt == hand_lrt:
            lrt = hand_lrt  # the hand pose off the palm cone's reach (the same pose at every such slice)
        else:
            lrt = _nb_logsumexp(lr, _nb_log_dens_lead(e, mu_r, P_r, c_r, lr, gsc, lead_r)[0])
            if skip and not hand_moved:
                hand_lrt = lrt
        out[t, 18], out[t, 19] = lgt, lrt
        palm, in_shell = _nb_palm_and_shell(e, u[t], moving[t], col, sign, shell, lean_c, lean_s)
        out[t, 20] = palm
        feasible = lgt >= thr_g and lrt >= thr_r and palm >= palm_d and in_shell
        out[t, 22] = 1.0 if feasible else 0.0
        if not skip:
            joint = lgt + lrt
            best_joint = max(best_joint, joint)
            if feasible:
                best_feasible = max(best_feasible, joint)
    index, any_feasible = _nb_choose(out, queued, best_only)
    return True, index, any_feasible


def _nb_fill_skipped(
    out, R, p, v, mu_g, P_g, c_g, mu_r, P_r, c_r, thr_g, thr_r, col, sign, palm_d, shell, lc, ls
):  # fmt: skip
    """The densities, palm cosine and feasibility of the slices :func:`_nb_search` skipped by their bounds
    (``out[t, 18]`` NaN), at the hand pose it wrote there, as the search computes them for its other slices."""
    for t in range(out.shape[0]):
        if out[t, 18] == out[t, 18]:
            continue
        lgt, lrt, palm, _, feasible = _nb_pose_figures(
            out[t, :9].copy(), R[t], p[t], v[t], mu_g, P_g, c_g, mu_r, P_r, c_r, thr_g, thr_r, col, sign, palm_d,
            shell, lc, ls,
        )  # fmt: skip
        out[t, 18], out[t, 19], out[t, 20] = lgt, lrt, palm
        out[t, 22] = 1.0 if feasible else 0.0


def _nb_pose_log_probs(e, Rt, pt, mu_g, P_g, c_g, mu_r, P_r, c_r):
    """``(log p_grasp, log p_reach)`` of the pose ``e (9,)`` at one slice (object rotation Rt, position pt)."""
    x = np.empty(9)
    d = np.empty(9)
    _nb_to_object(e, Rt, pt, x)
    lg = np.empty(mu_g.shape[0])
    lr = np.empty(mu_r.shape[0])
    return (
        _nb_logsumexp(lg, _nb_log_dens(x, mu_g, P_g, c_g, lg, d)),
        _nb_logsumexp(lr, _nb_log_dens(e, mu_r, P_r, c_r, lr, d)),
    )


def _nb_palm_vector(a0, a1, a2, b0, b1, b2, col, sign, lc, ls):
    """The axis of eq. 12 of orthonormal orientation columns ``a, b`` (:func:`_palm_normal`), as a tuple:
    ``sign`` times the column ``col`` (2: a x b), or with a lean (``ls != 0``) ``sign (lc a + ls a x b)``."""
    c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    if ls != 0.0:
        return sign * (lc * a0 + ls * c0), sign * (lc * a1 + ls * c1), sign * (lc * a2 + ls * c2)
    if col == 0:
        return sign * a0, sign * a1, sign * a2
    if col == 1:
        return sign * b0, sign * b1, sign * b2
    return sign * c0, sign * c1, sign * c2


def _nb_cone_tangent(Lf, a, room, d, y):
    """In place on the tangent step d (6,): if d leaves the palm cone to first order (a.d < room, with a (6,)
    the gradient of the palm cosine n.u, zero in position, and room = cos_t - n.u <= 0), d becomes the
    maximizer of the step's quadratic (matrix H = Lf Lf^T, Lf its Cholesky factor) on the cone's
    linearization a.d = room: ``d + H^-1 a (room - a.d) / (a^T H^-1 a)``. Its fixed point (d = 0) is a KKT
    point of the constrained ascent, the gradient normal to the cone; the plain step then projected back
    stops where ``H^-1`` times the gradient is, which moves with H. ``y`` (6,) is scratch."""
    s = a[3] * d[3] + a[4] * d[4] + a[5] * d[5]
    if not s < room:
        return
    _nb_cho_solve(Lf, a, y, 6)
    den = a[3] * y[3] + a[4] * y[4] + a[5] * y[5]
    if den > 1e-300:
        f = (room - s) / den
        for i in range(6):
            d[i] += f * y[i]


def _nb_palm_and_shell(e, u, moving, col, sign, shell, lc, ls):
    """``(palm_cos, in_shell)`` of the pose ``e (9,)``: dot(palm normal, u) for the incoming direction ``u (3,)``
    (1 when not ``moving``), and whether the wrist centre ``p + R offset`` lies within ``[r_min, r_max]`` of
    the shoulder (``shell`` = [on, offset, centre, r_min, r_max]; True when off). ``lc, ls``: the lean's
    cosine and sine (:func:`_palm_normal`)."""
    if moving:
        n0, n1, n2 = _nb_palm_vector(e[3], e[4], e[5], e[6], e[7], e[8], col, sign, lc, ls)
        palm = n0 * u[0] + n1 * u[1] + n2 * u[2]
    else:
        palm = 1.0
    in_shell = True
    if shell[0] > 0.0:
        c2x = e[4] * e[8] - e[5] * e[7]
        c2y = e[5] * e[6] - e[3] * e[8]
        c2z = e[3] * e[7] - e[4] * e[6]
        wx = e[0] + e[3] * shell[1] + e[6] * shell[2] + c2x * shell[3] - shell[4]
        wy = e[1] + e[4] * shell[1] + e[7] * shell[2] + c2y * shell[3] - shell[5]
        wz = e[2] + e[5] * shell[1] + e[8] * shell[2] + c2z * shell[3] - shell[6]
        dist = math.sqrt(wx * wx + wy * wy + wz * wz)
        in_shell = shell[7] <= dist <= shell[8]
    return palm, in_shell


def _nb_pose_figures(
    e, Rt, pt, v, mu_g, P_g, c_g, mu_r, P_r, c_r, thr_g, thr_r, col, sign, palm_d, shell, lc, ls
):  # fmt: skip
    """``(log p_grasp, log p_reach, palm_cos, in_shell, feasible)`` of one pose ``e (9,)`` at one slice (object
    rotation ``Rt``, position ``pt``, velocity ``v``), by the search's rules: both thresholds, the palm cone, the
    shell."""
    lg, lr = _nb_pose_log_probs(e, Rt, pt, mu_g, P_g, c_g, mu_r, P_r, c_r)
    u = np.zeros(3)
    s2 = v[0] ** 2 + v[1] ** 2 + v[2] ** 2
    moving = s2 > _TINY_SPEED**2
    if moving:
        s = -1.0 / math.sqrt(s2)
        for a in range(3):
            u[a] = v[a] * s
    palm, in_shell = _nb_palm_and_shell(e, u, moving, col, sign, shell, lc, ls)
    return lg, lr, palm, in_shell, lg >= thr_g and lr >= thr_r and palm >= palm_d and in_shell


def _nb_pose_feasible(
    e, Rt, pt, v, mu_g, P_g, c_g, mu_r, P_r, c_r, thr_g, thr_r, col, sign, palm_d, shell, lc, ls
):  # fmt: skip
    """The search's feasibility verdict on one pose (:func:`_nb_pose_figures`)."""
    return _nb_pose_figures(
        e, Rt, pt, v, mu_g, P_g, c_g, mu_r, P_r, c_r, thr_g, thr_r, col, sign, palm_d, shell, lc, ls
    )[4]


def _nb_choose(out, mask, best_only):
    """The choice among the slices in ``mask``: the highest likelihood among feasible ones (or the
    earliest feasible), else the highest overall. Returns ``(index, any_feasible)``."""
    index, any_feasible, top = 0, False, -np.inf
    for t in range(out.shape[0]):
        if not mask[t]:
            continue
        if out[t, 22] > 0.0:
            if not any_feasible:
                any_feasible, top, index = True, -np.inf, t
                if not best_only:
                    break
            if out[t, 18] + out[t, 19] > top:
                top, index = out[t, 18] + out[t, 19], t
        elif not any_feasible and out[t, 18] + out[t, 19] > top:
            top, index = out[t, 18] + out[t, 19], t
    return index, any_feasible


if _jit is not None:
    _nb_retract = _jit(_nb_retract)
    _nb_palm_vector = _jit(_nb_palm_vector)
    _nb_cone_tangent = _jit(_nb_cone_tangent)
    _nb_log_dens = _jit(_nb_log_dens)
    _nb_tri_squares = _jit(_nb_tri_squares)
    _nb_log_dens_lead = _jit(_nb_log_dens_lead)
    _nb_logsumexp = _jit(_nb_logsumexp)
    _nb_accumulate = _jit(_nb_accumulate)
    _nb_rotate_add = _jit(_nb_rotate_add)
    _nb_cross_sum = _jit(_nb_cross_sum)
    _nb_tangent_sandwich = _jit(_nb_tangent_sandwich)
    _nb_cholesky = _jit(_nb_cholesky)
    _nb_forward = _jit(_nb_forward)
    _nb_backward = _jit(_nb_backward)
    _nb_cho_solve = _jit(_nb_cho_solve)
    _nb_insert = _jit(_nb_insert)
    _nb_insert_row = _jit(_nb_insert_row)
    _nb_product_weight = _jit(_nb_product_weight)
    _nb_cone_quad = _jit(_nb_cone_quad)
    _nb_lower_pair = _jit(_nb_lower_pair)
    _nb_to_object = _jit(_nb_to_object)
    _nb_valid = _jit(_nb_valid)
    _nb_choose = _jit(_nb_choose)
    _nb_pose_log_probs = _jit(_nb_pose_log_probs)
    _nb_palm_and_shell = _jit(_nb_palm_and_shell)
    _nb_pose_figures = _jit(_nb_pose_figures)
    _nb_pose_feasible = _jit(_nb_pose_feasible)
    _nb_fill_skipped = _jit(_nb_fill_skipped)
    _nb_search = _jit(_nb_search)


# ---------------------------------------------------------------------- the planner
class _Gaussians(NamedTuple):
    """Precomputed evaluation terms of one mixture in its own frame (sklearn's precision Cholesky)."""

    P_cat: Tensor  # (D, K*D): [P_1 | ... | P_K], Sigma_k^-1 = P_k P_k^T
    muP: Tensor  # (K*D,): mu_k^T P_k, concatenated
    log_const: Tensor  # (K,): log pi_k - D/2 log 2 pi + log det P_k
    info: Tensor  # (K, D*D + D): [vec(Lambda_k), Lambda_k mu_k]


def _gaussians(mix: RawMixture, dtype: torch.dtype) -> _Gaussians:
    K, D = mix.means.shape
    L = torch.linalg.cholesky(mix.covariances)
    eye = torch.eye(D, dtype=L.dtype).expand_as(L)
    P = torch.linalg.solve_triangular(L, eye, upper=False).mT  # upper, P P^T = Sigma^-1
    lam = P @ P.mT
    lam = 0.5 * (lam + lam.mT)
    h = (lam @ mix.means.unsqueeze(-1)).squeeze(-1)
    log_const = (
        torch.log(mix.weights) - 0.5 * D * _LOG_2PI + torch.log(torch.diagonal(P, dim1=-2, dim2=-1)).sum(-1)
    )
    out = _Gaussians(
        P.permute(1, 0, 2).reshape(D, K * D),
        (mix.means.unsqueeze(-2) @ P).reshape(K * D),
        log_const,
        torch.cat([lam.reshape(K, D * D), h], dim=-1),
    )
    return _Gaussians(*(x.to(dtype) for x in out))


def _component_log_probs(g: _Gaussians, x: Tensor) -> Tensor:
    """log pi_k N(x | mu_k, Sigma_k): x (..., D) -> (..., K), one GEMM for all components."""
    D = x.shape[-1]
    z = x @ g.P_cat - g.muP
    return g.log_const - 0.5 * z.unflatten(-1, (-1, D)).square().sum(-1)


class CatchPlanner:
    """Best catching pose and time along a forecast flight (paper, section II-B3, eq. 5-12).

    For every slice t with object pose (R_t, p_t): the grasp mixture is moved to the robot frame,
    mu'_k = Omega_t mu_k + P_t, Sigma'_k = Omega_t Sigma_k Omega_t^T (eq. 5-7), and the joint
    density f_t(eta) = sum_{k,l} pi_k pi_l N(eta | mu'_k, Sigma'_k) N(eta | mu_l, Sigma_l), the
    product of eq. 8-10 up to its normalizer, is climbed with the fixed-point form of the gradient
    of eq. 11 from the kept product component closest to the hand. The chosen slice maximizes
    log f_t(eta_t) = log p_grasp(eta_t) + log p_reach(eta_t) among feasible slices (eq. 4 thresholds,
    eq. 12 palm constraint), or is the earliest feasible one. See the module docstring for how.

    Args:
        grasp: graspable-space mixture in the object frame (9-D): a ``GaussianMixture``,
            ``MixtureParams``, :class:`RawMixture` or ``(weights, means, covariances)``.
        reach: reachable-space mixture in the robot base frame (9-D), same forms, or a
            :class:`~torchcatch.catching.reachable.ReachableSpace`: then its mixture and threshold,
            and its wrist shell (if any, and ``cfg.use_shell``) joins the feasibility test.
        cfg: options; thresholds not given there come from the models' ``log_threshold``.

    Raises:
        ShapeError, DataError: invalid mixtures.
        ConfigError: a likelihood threshold is neither in ``cfg`` nor in the model.
    """

    def __init__(self, grasp: Any, reach: Any, cfg: PlannerConfig | None = None) -> None:
        self.cfg = cfg = cfg or PlannerConfig()
        self.grasp, grasp_thr = as_raw_mixture(grasp, "grasp")
        # A reachable space (torchcatch.catching.reachable.ReachableSpace): its mixture, threshold and shell.
        self.shell = getattr(reach, "shell", None) if cfg.use_shell else None
        if hasattr(reach, "gmm") and not hasattr(reach, "means"):
            reach_thr_space = float(reach.log_threshold)
            reach = reach.gmm
        else:
            reach_thr_space = None
        self.reach, reach_thr = as_raw_mixture(reach, "reach")
        reach_thr = (
            reach_thr if reach_thr_space is None or not math.isfinite(reach_thr_space) else reach_thr_space
        )
        sh = self.shell
        self._shell_arr = (
            np.zeros(9) if sh is None else np.array([1.0, *sh.offset, *sh.center, sh.r_min, sh.r_max])
        )
        self.grasp_log_threshold = _threshold(cfg.grasp_log_threshold, grasp_thr, "grasp")
        self.reach_log_threshold = _threshold(cfg.reach_log_threshold, reach_thr, "reach")
        self.dtype = dt = _DTYPES[cfg.dtype]
        self._palm_col, self._palm_sign = _palm_spec(cfg.palm_axis)
        lean = math.radians(cfg.palm_lean_deg)
        self._lean = (math.cos(lean), math.sin(lean)) if cfg.palm_lean_deg != 0.0 else (1.0, 0.0)
        self._g = _gaussians(self.grasp, dt)
        self._r = _gaussians(self.reach, dt)
        K, L = self.n_grasp, self.n_reach
        self._grasp_means = self.grasp.means.to(dt)
        self._grasp_cov = self.grasp.covariances.to(dt)
        self._reach_means = self.reach.means.to(dt)
        self._reach_cov = self.reach.covariances.to(dt)
        self._n_cand = min(cfg.candidates, K * L)
        self._n_keep = min(cfg.keep_top, self._n_cand)
        self._fast = _fast_terms(self.grasp, self.reach, dt)
        # A step smaller than this (m, rad) is rounding noise: the ascent has converged.
        self._tol = max(cfg.tol, 50.0 * torch.finfo(dt).eps)
        pos = RawMixture(self.reach.weights, self.reach.means[:, :3], self.reach.covariances[:, :3, :3])
        self._pos = _gaussians(pos, torch.float64)
        self.position_log_threshold = cfg.position_log_threshold
        if self.position_log_threshold is None:
            self.position_log_threshold = self._sample_position_threshold()
        self.backend = (
            "torch" if cfg.backend == "torch" or (cfg.backend == "auto" and _jit is None) else "numba"
        )
        _check_stride(cfg, self.backend)
        self._nb = _numba_terms(self.grasp, self.reach) if self.backend == "numba" else None
        self._log_ratio = math.log(cfg.prune_ratio)
        self._reach64 = _gaussians(self.reach, torch.float64)  # reach_log_prob, rule_figures
        self._grasp64 = _gaussians(self.grasp, torch.float64)  # rule_figures

    # Options that only steer the search (read at each call): a copy with other values shares every model term.
    _SEARCH_OPTIONS = ("steps", "step_size", "palm_d", "selection", "prune_slices", "ascent", "slice_stride")

    def with_search_options(self, **changes: Any) -> CatchPlanner:
        """A planner on the same models (sharing their precomputed terms) with other search options.

        Args:
            changes: values of ``steps``, ``step_size``, ``palm_d``, ``selection``, ``prune_slices``,
                ``ascent`` or ``slice_stride`` (checked as in :class:`PlannerConfig`).

        Raises:
            ConfigError: another option (those change the precomputed terms: build a new planner), or a bad value.
        """
        other = sorted(set(changes) - set(self._SEARCH_OPTIONS))
        if other:
            raise ConfigError(
                f"with_search_options: {', '.join(map(repr, other))} cannot be changed on a built planner; "
                f"allowed: {', '.join(self._SEARCH_OPTIONS)}"
            )
        copy = object.__new__(CatchPlanner)
        copy.__dict__.update(self.__dict__)
        copy.cfg = dataclasses.replace(self.cfg, **changes)
        _check_stride(copy.cfg, copy.backend)
        return copy

    @property
    def n_grasp(self) -> int:
        return self.grasp.weights.shape[0]

    @property
    def grasp_point(self) -> np.ndarray:
        """``(3,)`` the graspable space's mean palm position in the object frame (m, float64): the
        weight-averaged component means, where on the object the palm meets it on average."""
        w = self.grasp.weights.to(torch.float64)
        return ((w @ self.grasp.means[:, :3].to(torch.float64)) / w.sum()).numpy()

    @property
    def n_reach(self) -> int:
        return self.reach.weights.shape[0]

    # ------------------------------------------------------------------ validation
    def _inputs(self, forecast_t: Tensor, obj_p: Tensor, obj_R: Tensor, obj_v: Tensor, hand_eta: Tensor):
        dt = self.dtype
        ts = torch.as_tensor(forecast_t, dtype=dt)
        p = torch.as_tensor(obj_p, dtype=dt)
        R = torch.as_tensor(obj_R, dtype=dt)
        v = torch.as_tensor(obj_v, dtype=dt)
        hand = torch.as_tensor(hand_eta, dtype=dt)
        if ts.ndim != 1 or ts.shape[0] < 1:
            raise ShapeError(f"forecast_t must be (T,) with T >= 1, got shape {tuple(ts.shape)}")
        T = ts.shape[0]
        named = (("forecast_t", ts, (T,)), ("obj_p", p, (T, 3)), ("obj_R", R, (T, 3, 3)))
        named += (("obj_v", v, (T, 3)), ("hand_eta", hand, (9,)))
        for name, x, shape in named[1:]:
            if tuple(x.shape) != shape:
                raise ShapeError(f"{name} must be {shape} for T = {T} slices, got shape {tuple(x.shape)}")
        # The checks run in NumPy on views of the inputs: a few microseconds instead of a dozen torch ops.
        arrays = [x.detach().numpy() for _, x, _ in named]
        if not np.isfinite(np.concatenate([a.reshape(-1) for a in arrays])).all():
            bad = next(
                name for (name, _, _), a in zip(named, arrays, strict=True) if not np.isfinite(a).all()
            )
            raise DataError(f"{bad} contains NaN or infinite values")
        Rn = arrays[2]
        err = float(np.abs(np.swapaxes(Rn, -1, -2) @ Rn - np.eye(3)).max())
        # det(R) = e3 . (e1 x e2) is -1 for a reflection; with orthonormal columns, e3 - e1 x e2 tells them apart.
        flip = float(np.abs(Rn[..., :, 2] - np.cross(Rn[..., :, 0], Rn[..., :, 1])).max())
        if err > 1e-3 or flip > 1.0:
            raise DataError(
                f"obj_R must be rotation matrices (max |R^T R - I| <= 1e-3, det +1), got error {err:.3g}"
            )
        return ts, p, R, v, hand

    # ------------------------------------------------------------------ the search
    def plan(
        self,
        forecast_t: Tensor | np.ndarray,
        obj_p: Tensor | np.ndarray,
        obj_R: Tensor | np.ndarray,
        obj_v: Tensor | np.ndarray,
        hand_eta: Tensor | np.ndarray,
    ) -> PlanResult:
        """Best catching pose and time over all forecast slices at once.

        The inputs are tensors or arrays; the compiled search reads float64 NumPy arrays without a copy.

        Args:
            forecast_t: (T,) times of the slices (s).
            obj_p: (T, 3) predicted object positions, robot base frame (m).
            obj_R: (T, 3, 3) predicted object orientations.
            obj_v: (T, 3) predicted object linear velocities (m/s).
            hand_eta: (9,) current hand pose [p; R[:, 0]; R[:, 1]].

        Returns:
            :class:`PlanResult`; never NaN: with no feasible slice, ``feasible`` is False and the
            best infeasible slice is returned.
        """
        if self.backend == "numba":
            return self._plan_numba(forecast_t, obj_p, obj_R, obj_v, hand_eta)
        ts, p, R, v, hand = self._inputs(forecast_t, obj_p, obj_R, obj_v, hand_eta)
        with torch.no_grad():
            out = _search(p, R, v, hand, *self._fast, **self._search_options())
        return self._select(ts, out)

    def _plan_numba(self, *inputs: Any) -> PlanResult:
        """:meth:`plan` with the compiled search: inputs go to it as float64 arrays, checks included."""
        try:
            arrays = [as_float64(x) for x in inputs]
        except (TypeError, ValueError, RuntimeError):
            arrays = None
        T = arrays[0].shape[0] if arrays is not None and arrays[0].ndim == 1 else -1
        shapes = ((T,), (T, 3), (T, 3, 3), (T, 3), (9,))
        if T < 1 or any(a.shape != sh for a, sh in zip(arrays, shapes, strict=True)):
            self._inputs(*inputs)  # raises the error that names the bad input
            raise ShapeError(f"forecast inputs have inconsistent shapes for T = {T} slices")
        cfg = self.cfg
        out = np.empty((T, 23))
        valid, index, any_feasible = _nb_search(
            *arrays, *self._nb,
            self._n_cand, self._n_keep, cfg.steps, float(cfg.step_size), self._log_ratio,
            cfg.init_distance == "position", self._palm_col, float(self._palm_sign), float(cfg.palm_d),
            float(self._tol), float(self.grasp_log_threshold), float(self.reach_log_threshold),
            bool(cfg.prune_slices), cfg.selection == "max_likelihood", cfg.ascent == "newton", self._shell_arr,
            cfg.slice_stride, out, *self._lean, cfg.cone_step == "kkt",
        )  # fmt: skip
        if not valid:
            self._inputs(*inputs)  # raises the error that names the bad input
            raise DataError("obj_R must be rotation matrices and all inputs finite")
        # The result from NumPy views of one cast table: a few microseconds, against ~100 for torch indexing.
        nb = self._nb

        def fill() -> None:
            _nb_fill_skipped(
                out, arrays[2], arrays[1], arrays[3], nb[0], nb[1], nb[2], nb[6], nb[7], nb[8],
                float(self.grasp_log_threshold), float(self.reach_log_threshold), self._palm_col,
                float(self._palm_sign), float(cfg.palm_d), self._shell_arr, *self._lean,
            )  # fmt: skip

        return _TablePlanResult(
            out, self.dtype, fill, float(arrays[0][index]), int(index), bool(any_feasible)
        )

    def _search_options(self) -> dict[str, Any]:
        cfg = self.cfg
        return {
            "n_cand": self._n_cand,
            "n_keep": self._n_keep,
            "steps": cfg.steps,
            "step_size": cfg.step_size,
            "log_ratio": math.log(cfg.prune_ratio),
            "position_only": cfg.init_distance == "position",
            "palm_col": self._palm_col,
            "palm_sign": self._palm_sign,
            "palm_d": cfg.palm_d,
            "tol": self._tol,
            "palm_lean": self._lean,
            "kkt": self.cfg.cone_step == "kkt",
        }

    def _select(self, ts: Tensor, out: tuple[Tensor, ...]) -> PlanResult:
        eta, start, log_g, log_r, palm_cos, kept = out
        joint = log_g + log_r
        feasible = self._feasible(eta, log_g, log_r, palm_cos)
        # The choice itself is a handful of scalar decisions: NumPy on views of the tensors is cheapest.
        f, j = feasible.numpy(), joint.numpy()
        any_feasible = bool(f.any())
        if any_feasible and self.cfg.selection == "earliest_feasible":
            index = int(f.argmax())
        elif any_feasible:
            index = int(np.where(f, j, -np.inf).argmax())
        else:
            index = int(j.argmax())
        return PlanResult(
            eta=eta[index],
            t=float(ts[index]),
            log_likelihood=float(j[index]),
            index=index,
            feasible=any_feasible,
            slice_eta=eta,
            slice_start=start,
            slice_log_likelihood=joint,
            slice_grasp_log_prob=log_g,
            slice_reach_log_prob=log_r,
            slice_palm_cos=palm_cos,
            slice_feasible=feasible,
            slice_kept=kept,
        )

    def _to_object(self, eta: Tensor, R: Tensor, p: Tensor) -> Tensor:
        """Omega^T (eta - P): eta (T, ..., 9) in each slice's object frame."""
        shift = torch.cat([p, p.new_zeros(p.shape[:-1] + (6,))], dim=-1)
        extra = eta.ndim - 2
        shift = shift.view(shift.shape[:1] + (1,) * extra + (9,))
        Rx = R.view(R.shape[:1] + (1,) * extra + (3, 3))
        return ((eta - shift).unflatten(-1, (3, 3)) @ Rx).flatten(-2)

    def _log_probs(self, eta: Tensor, R: Tensor, p: Tensor) -> tuple[Tensor, Tensor]:
        lg = torch.logsumexp(_component_log_probs(self._g, self._to_object(eta, R, p)), dim=-1)
        lr = torch.logsumexp(_component_log_probs(self._r, eta), dim=-1)
        return lg, lr

    def pose_figures(
        self, eta: Tensor, obj_p: Tensor, obj_R: Tensor, obj_v: Tensor, palm_d: float | None = None
    ) -> PoseFigures:
        """:meth:`pose_feasible` with its figures: which of the search's rules the pose meets (:class:`PoseFigures`).

        Args: as :meth:`pose_feasible`.
        """
        palm_d = self._palm_d(palm_d)
        if self._nb is not None:  # the compiled figures, as the search computes them
            nb = self._nb
            lg, lr, palm, in_shell, _ = _nb_pose_figures(
                *(as_float64(x).reshape(sh) for x, sh in ((eta, 9), (obj_R, (3, 3)), (obj_p, 3), (obj_v, 3))),
                nb[0], nb[1], nb[2], nb[6], nb[7], nb[8], float(self.grasp_log_threshold),
                float(self.reach_log_threshold), self._palm_col, float(self._palm_sign), float(palm_d),
                self._shell_arr, *self._lean,
            )  # fmt: skip
        else:
            eta_t = torch.as_tensor(eta, dtype=torch.float64).reshape(1, 9)
            obj_p_t = torch.as_tensor(obj_p, dtype=torch.float64).reshape(1, 3)
            obj_R_t = torch.as_tensor(obj_R, dtype=torch.float64).reshape(1, 3, 3)
            dt = self.dtype  # as the torch search evaluates them, in its dtype
            lg_t, lr_t = self._log_probs(eta_t.to(dt), obj_R_t.to(dt), obj_p_t.to(dt))
            v = torch.as_tensor(obj_v, dtype=torch.float64).reshape(1, 3)
            palm_t = _palm_cos(
                eta_t,
                _incoming(v),
                v.norm(dim=-1, keepdim=True) > _TINY_SPEED,
                self._palm_col,
                self._palm_sign,
                self._lean,
            )
            lg, lr, palm = float(lg_t[0]), float(lr_t[0]), float(palm_t[0])
            in_shell = self.shell is None or bool(self.shell.contains(eta_t)[0])
        broken = (
            not lg >= self.grasp_log_threshold,
            not lr >= self.reach_log_threshold,
            not palm >= palm_d,
            not in_shell,
        )
        failed = tuple(rule for rule, bad in zip(POSE_RULES, broken, strict=True) if bad)
        return PoseFigures(float(lg), float(lr), float(palm), in_shell, not failed, failed)

    def pose_feasible(
        self, eta: Tensor, obj_p: Tensor, obj_R: Tensor, obj_v: Tensor, palm_d: float | None = None
    ) -> bool:
        """Whether one catching pose is feasible at one slice, by the search's rules: both thresholds,
        the palm cone of eq. 12 and (with one) the reach model's wrist shell (:meth:`pose_figures` says which
        fail).

        Args:
            eta: (9,) pose [p; R[:, 0]; R[:, 1]] with orthonormal columns.
            obj_p: (3,) object position.  obj_R: (3, 3) object rotation.  obj_v: (3,) object velocity.
            (Tensors or arrays.)
            palm_d: the palm cone's cosine to test instead of the planner's ``palm_d`` (None: the planner's).
        """
        palm_d = self._palm_d(palm_d)
        if self._nb is not None:  # compiled: a few microseconds against ~0.7 ms in torch
            nb = self._nb
            return bool(
                _nb_pose_feasible(
                    *(as_float64(x).reshape(sh) for x, sh in ((eta, 9), (obj_R, (3, 3)), (obj_p, 3), (obj_v, 3))),
                    nb[0], nb[1], nb[2], nb[6], nb[7], nb[8], float(self.grasp_log_threshold),
                    float(self.reach_log_threshold), self._palm_col, float(self._palm_sign), float(palm_d),
                    self._shell_arr, *self._lean,
                )
            )  # fmt: skip
        return self.pose_figures(eta, obj_p, obj_R, obj_v, palm_d).feasible

    def _palm_d(self, palm_d: float | None) -> float:
        """The palm cone's cosine a pose test uses: ``palm_d``, or the planner's if None."""
        if palm_d is None:
            return float(self.cfg.palm_d)
        if not -1.0 <= palm_d <= 1.0:
            raise DataError(f"palm_d must be a cosine in [-1, 1], got {palm_d!r}")
        return float(palm_d)

    # ------------------------------------------------------------------ sampled catching poses
    def grasp_samples(self, n: int, seed: int = 0) -> np.ndarray:
        """Grasps drawn from the graspable space, as catching poses in the object frame.

        The grasp density is invariant under the object's motion (eq. 5-7), so a sample whose density
        meets the grasp threshold stays graspable at every slice: moved to a slice by
        :meth:`moved_samples`, it is a feasible catching pose wherever :meth:`samples_feasible` holds.
        The online loop tries them when the ascent's optimum cannot be reached in time
        (``joint_reach.samples``): the optimum is one pose per slice, and the arm may get in time to
        another grasp of the same object.

        Args:
            n: samples drawn.
            seed: seeds the draw (the same seed, the same samples).

        Returns:
            ``(S, 9)`` float64 poses [p; R e1; R e2] (orthonormal columns), S <= n: the draws whose
            grasp log-density, after orthonormalizing the columns, meets the grasp threshold.

        Raises:
            ConfigError: ``n`` not an int >= 1.
        """
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ConfigError(f"grasp_samples: expected n an int >= 1, got {n!r}")
        gen = torch.Generator().manual_seed(int(seed))
        w = self.grasp.weights.to(torch.float64)
        means, cov = self.grasp.means.to(torch.float64), self.grasp.covariances.to(torch.float64)
        comp = torch.multinomial(w / w.sum(), n, replacement=True, generator=gen)
        z = torch.randn(n, 9, 1, generator=gen, dtype=torch.float64)
        x = means[comp] + (torch.linalg.cholesky(cov)[comp] @ z)[..., 0]
        R = gram_schmidt(x[:, 3:6], x[:, 6:9])
        x = torch.cat([x[:, :3], R[..., 0], R[..., 1]], dim=-1)
        log_g = torch.logsumexp(_component_log_probs(_gaussians(self.grasp, torch.float64), x), dim=-1)
        return x[log_g >= self.grasp_log_threshold].numpy()

    @staticmethod
    def moved_samples(samples: np.ndarray, obj_p: np.ndarray, obj_R: np.ndarray) -> np.ndarray:
        """``(T, S, 9)`` object-frame poses ``samples (S, 9)`` moved to the object poses ``obj_R (T, 3, 3)``,
        ``obj_p (T, 3)`` (eq. 5: p' = R p + p_obj, columns R e1, R e2), in NumPy."""
        S = samples.shape[0]
        x = samples.reshape(1, S, 3, 3)  # rows: p, e1, e2
        out = (x @ np.swapaxes(obj_R, -1, -2)[:, None]).reshape(obj_R.shape[0], S, 9)
        out[:, :, :3] += obj_p[:, None, :]
        return out

    def samples_feasible(
        self, etas: np.ndarray, obj_v: np.ndarray, log_r: np.ndarray | None = None
    ) -> np.ndarray:
        """The search's feasibility rule for moved grasp samples (their grasp threshold holds by
        construction), in NumPy: the palm cone of eq. 12 against ``obj_v (N, 3)``, the wrist shell
        (with one) and, if ``log_r (N,)`` (:meth:`reach_log_prob`) is given, the reach threshold.
        ``etas (N, 9)`` -> ``(N,)`` bool."""
        e1, e2 = etas[:, 3:6], etas[:, 6:9]
        e3 = np.stack(
            (
                e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1],
                e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2],
                e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0],
            ),
            axis=-1,
        )  # fmt: skip  (e1 x e2 written out: np.cross costs ~50 us a call)
        if self._lean[1] != 0.0:
            normal = self._palm_sign * (self._lean[0] * e1 + self._lean[1] * e3)
        else:
            normal = (e1, e2, e3)[self._palm_col] * self._palm_sign
        speed = np.sqrt((obj_v * obj_v).sum(axis=1))
        cos = -(normal * obj_v).sum(axis=1) / np.maximum(speed, _TINY_SPEED)
        ok = (cos >= self.cfg.palm_d) | (speed <= _TINY_SPEED)
        if self.shell is not None:
            sh = self.shell
            off, center = sh.offset, np.asarray(sh.center, dtype=np.float64)
            w = etas[:, :3] + e1 * off[0] + e2 * off[1] + e3 * off[2] - center
            d = np.sqrt((w * w).sum(axis=1))
            ok &= (d >= sh.r_min) & (d <= sh.r_max)
        if log_r is not None:
            ok &= log_r >= self.reach_log_threshold
        return ok

    def reach_log_prob(self, etas: np.ndarray) -> np.ndarray:
        """``(N,)`` log-density of the reach mixture at poses ``etas (N, 9)`` (float64, as the search's)."""
        x = torch.from_numpy(np.ascontiguousarray(etas, dtype=np.float64))
        return torch.logsumexp(_component_log_probs(self._reach64, x), dim=-1).numpy()

    def rule_figures(
        self, eta: Tensor, obj_p: Tensor, obj_R: Tensor, obj_v: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The feasibility rule's figures of many poses, in float64 and differentiable in ``eta``: the grasp
        log-density (in each slice's object frame), the reach log-density and the palm cosine of eq. 12.

        Args:
            eta: ``(T, N, 9)`` poses [p; R e1; R e2], N at each of T slices.
            obj_p: ``(T, 3)`` object positions.  obj_R: ``(T, 3, 3)`` object rotations.  obj_v: ``(T, 3)`` the
                velocities eq. 12 opposes.

        Returns:
            ``(log_g, log_r, palm_cos)``, each ``(T, N)``; compare them with ``grasp_log_threshold``,
            ``reach_log_threshold`` and ``cfg.palm_d`` (:meth:`pose_figures` for one pose, with the shell).
        """
        T, N, _ = eta.shape
        obj_p, obj_R, obj_v = (x.to(torch.float64) for x in (obj_p, obj_R, obj_v))
        log_g = torch.logsumexp(
            _component_log_probs(self._grasp64, self._to_object(eta, obj_R, obj_p)), dim=-1
        )
        log_r = torch.logsumexp(_component_log_probs(self._reach64, eta), dim=-1)
        v = obj_v[:, None].expand(T, N, 3).reshape(T * N, 3)
        moving = v.norm(dim=-1, keepdim=True) > _TINY_SPEED
        palm = _palm_cos(
            eta.reshape(T * N, 9), _incoming(v), moving, self._palm_col, self._palm_sign, self._lean
        )
        return log_g, log_r, palm.reshape(T, N)

    def _feasible(self, eta: Tensor, log_g: Tensor, log_r: Tensor, palm_cos: Tensor) -> Tensor:
        """``(N,)`` the search's feasibility rule for poses ``eta (N, 9)`` with their densities and palm
        cosines: both thresholds, the palm cone of eq. 12 and (with one) the reach model's wrist shell."""
        feasible = (
            (log_g >= self.grasp_log_threshold)
            & (log_r >= self.reach_log_threshold)
            & (palm_cos >= self.cfg.palm_d)
        )
        if self.shell is not None:
            feasible = feasible & self.shell.contains(eta.to(torch.float64))
        return feasible

    # ------------------------------------------------------------------ conditional queries
    def position_reachability(self, position: Tensor) -> Reachability:
        """Marginal log-density of positions in the reachable space, and whether it clears the threshold.

        Args:
            position: (..., 3) hand positions, robot base frame.

        Returns:
            ``Reachability(log_density (...), reachable (...) bool)``; the threshold is
            ``position_log_threshold`` (from the config, or the 1% quantile of the marginal
            log-density of reach-mixture samples, mirroring the paper's 99% rule).
        """
        x = torch.as_tensor(position, dtype=torch.float64)
        if x.ndim < 1 or x.shape[-1] != 3:
            raise ShapeError(f"position must be (..., 3), got shape {tuple(x.shape)}")
        if not torch.isfinite(x).all():
            raise DataError("position contains NaN or infinite values")
        log_d = torch.logsumexp(_component_log_probs(self._pos, x), dim=-1)
        return Reachability(log_d, log_d >= self.position_log_threshold)

    def _sample_position_threshold(self) -> float:
        g = torch.Generator().manual_seed(self.cfg.seed)
        n = self.cfg.threshold_samples
        comp = torch.multinomial(self.reach.weights, n, replacement=True, generator=g)
        chol = torch.linalg.cholesky(self.reach.covariances[comp, :3, :3])
        z = torch.randn(n, 3, 1, dtype=torch.float64, generator=g)
        x = self.reach.means[comp, :3] + (chol @ z).squeeze(-1)
        log_d = torch.logsumexp(_component_log_probs(self._pos, x), dim=-1)
        return float(torch.quantile(log_d, 0.01))

    def best_orientation(
        self,
        position: Tensor,
        obj_p: Tensor | None = None,
        obj_R: Tensor | None = None,
        obj_v: Tensor | None = None,
        steps: int | None = None,
    ) -> OrientationResult:
        """Most likely hand orientation at given positions (position held fixed).

        Without an object pose the density is the reach mixture; with one (a slice of the forecast)
        it is the joint grasp x reach density of that slice. The ascent is the step of :func:`tangent_step`
        restricted to rotations (the position is held), followed by Gram-Schmidt (and the palm projection when ``obj_v`` is given). It starts from the mean of
        every component conditioned on the position (K + L starts with an object, L without) and
        keeps the best result.

        Args:
            position: (3,) or (N, 3) positions.
            obj_p: (3,) object position, obj_R: (3, 3) its orientation (both or neither).
            obj_v: (3,) object velocity for the palm constraint (needs the object pose).
            steps: ascent steps (default: ``cfg.steps``).

        Returns:
            ``OrientationResult(eta (N, 9) or (9,), log_likelihood (N,) or ())``.
        """
        dt = self.dtype
        x = torch.as_tensor(position, dtype=dt)
        single = x.ndim == 1
        x = x.reshape(1, -1) if single else x
        if x.ndim != 2 or x.shape[-1] != 3:
            raise ShapeError(
                f"position must be (3,) or (N, 3), got shape {tuple(torch.as_tensor(position).shape)}"
            )
        if (obj_p is None) != (obj_R is None):
            raise ShapeError("give both obj_p (3,) and obj_R (3, 3), or neither")
        if obj_v is not None and obj_p is None:
            raise ShapeError("obj_v needs the object pose obj_p and obj_R")
        N = x.shape[0]
        with_obj = obj_p is not None
        if with_obj:
            R = torch.as_tensor(obj_R, dtype=dt).reshape(1, 3, 3).expand(N, 3, 3)
            p = torch.as_tensor(obj_p, dtype=dt).reshape(1, 3).expand(N, 3)
        else:
            R = torch.eye(3, dtype=dt).expand(N, 3, 3)
            p = torch.zeros(N, 3, dtype=dt)
        u = (
            _incoming(torch.as_tensor(obj_v, dtype=dt).reshape(1, 3).expand(N, 3))
            if obj_v is not None
            else None
        )
        # Starts: conditional means of each component given the position, mu_o + S_op S_pp^-1 (x - mu_p).
        mixes = [RawMixture(self.reach.weights, self._reach_means, self._reach_cov)]
        if with_obj:
            moved = transform_pose_mixture(
                RawMixture(self.grasp.weights.to(dt), self._grasp_means, self._grasp_cov), R[:1], p[:1]
            )
            mixes.append(RawMixture(moved.weights[0], moved.means[0], moved.covariances[0]))
        starts = []
        for mix in mixes:  # at most two mixtures
            S = mix.covariances
            gain = torch.linalg.solve(S[:, :3, :3], S[:, :3, 3:]).mT  # (C, 6, 3)
            cond = mix.means[:, 3:] + (
                (x.unsqueeze(1) - mix.means[:, :3]).unsqueeze(-1).mT @ gain.mT
            ).squeeze(-2)
            starts.append(cond)  # (N, C, 6)
        ori = torch.cat(starts, dim=1)
        C = ori.shape[1]
        eta = torch.cat([x.unsqueeze(1).expand(N, C, 3), ori], dim=-1)  # (N, C, 9)
        Rb, pb = (
            R.unsqueeze(1).expand(N, C, 3, 3).reshape(-1, 3, 3),
            p.unsqueeze(1).expand(N, C, 3).reshape(-1, 3),
        )
        ub = u.unsqueeze(1).expand(N, C, 3).reshape(-1, 3) if u is not None else None
        eta = eta.reshape(-1, 9)
        Wb = _omega(Rb)
        P_obj = torch.cat([(pb.unsqueeze(-2) @ Rb).squeeze(-2), pb.new_zeros(pb.shape[0], 6)], dim=-1)
        with torch.no_grad():
            eta = self._orient(eta, ub)
            for _ in range(self.cfg.steps if steps is None else steps):
                eta = self._orient(self._fixed_point_orientation(eta, Wb, Rb, pb, P_obj, with_obj), ub)
            if with_obj:
                lg, lr = self._log_probs(eta, Rb, pb)
                ll = lg + lr
            else:
                ll = torch.logsumexp(_component_log_probs(self._r, eta), dim=-1)
        ll = ll.view(N, C)
        best = ll.argmax(-1)
        eta = eta.view(N, C, 9)[torch.arange(N), best]
        ll = ll[torch.arange(N), best]
        return OrientationResult(eta[0], ll[0]) if single else OrientationResult(eta, ll)

    def _orient(self, eta: Tensor, u: Tensor | None) -> Tensor:
        R = gram_schmidt(eta[..., 3:6], eta[..., 6:9])
        if u is not None:
            R = project_palm(R, u, self.cfg.palm_d, self.cfg.palm_axis, self.cfg.palm_lean_deg)
        return torch.cat([eta[..., :3], R[..., :, 0], R[..., :, 1]], dim=-1)

    def _fixed_point_orientation(
        self, eta: Tensor, W: Tensor, R: Tensor, p: Tensor, P_obj: Tensor, with_obj: bool
    ) -> Tensor:
        rr = torch.softmax(_component_log_probs(self._r, eta), dim=-1)
        ir = rr @ self._r.info
        A = ir[:, :81].view(-1, 9, 9)
        b = ir[:, 81:]
        if with_obj:
            rg = torch.softmax(_component_log_probs(self._g, self._to_object(eta, R, p)), dim=-1)
            ig = rg @ self._g.info
            Ag = ig[:, :81].view(-1, 9, 9)
            A = A + W @ Ag @ W.mT
            b = b + (W @ (ig[:, 81:] + (Ag @ P_obj.unsqueeze(-1)).squeeze(-1)).unsqueeze(-1)).squeeze(-1)
        return tangent_step(eta, A, b, orientation_only=True)


def as_float64(x: Any) -> np.ndarray:
    """``x`` (a tensor or an array) as a C-contiguous float64 array; a CPU tensor's memory through
    ``Tensor.numpy`` (``np.asarray`` on a tensor takes its ``__array__`` path, ~5-10 us a call)."""
    if isinstance(x, Tensor):
        x = x.numpy(force=x.requires_grad or x.device.type != "cpu")
    return np.ascontiguousarray(x, dtype=np.float64)


def _numba_terms(grasp: RawMixture, reach: RawMixture) -> tuple[np.ndarray, ...]:
    """The slice-independent arrays of :func:`_nb_search` (float64, contiguous), the bounds' terms included."""

    def parts(mix: RawMixture) -> list[Tensor]:
        # the factor in orientation-first order (see _nb_log_dens_lead)
        order = torch.tensor([3, 4, 5, 6, 7, 8, 0, 1, 2])
        chol = torch.linalg.cholesky(mix.covariances[:, order][:, :, order])
        eye = torch.eye(9, dtype=chol.dtype).expand_as(chol)
        P = torch.linalg.solve_triangular(chol, eye, upper=False).mT  # upper, P P^T = Sigma^-1 (reordered)
        back = torch.argsort(order)
        lam = (P @ P.mT)[:, back][:, :, back]  # the precision in the pose's own order
        lam = 0.5 * (lam + lam.mT)
        h = (lam @ mix.means.unsqueeze(-1)).squeeze(-1)
        c = torch.log(mix.weights) - 4.5 * _LOG_2PI + torch.log(torch.diagonal(P, dim1=-2, dim2=-1)).sum(-1)
        return [mix.means, P, c, lam, h, mix.covariances]

    g, r = parts(grasp), parts(reach)
    # Bounds of the eq. 10 weights, rotation-invariant so precomputed: lower and upper bounds of
    # Sigma'_k = Omega Sigma_k Omega^T that commute with every Omega = diag(R, R, R) are block-scalar,
    # D = diag(d_p I3, d_1 I3, d_2 I3). With d_i the extreme eigenvalues of Sigma_k's diagonal blocks
    # and c the extreme eigenvalue of D^-1/2 Sigma_k D^-1/2 (at most 3 for the largest ones),
    # c_lo D_lo <= Sigma'_k <= c_hi D_hi; so S = Sigma'_k + Sigma_l >= Sigma_l + c_lo D_lo (the
    # determinant's bound, or lambda_min(Sigma_k) I if larger) and S <= Sigma_l + c_hi D_hi (the
    # quadratic's). Block-wise, position variances are not inflated to the orientation ones.
    eye = torch.eye(9, dtype=torch.float64)
    lam_k = torch.linalg.eigvalsh(grasp.covariances)  # (K, 9)
    sig_l = torch.linalg.eigvalsh(reach.covariances)  # (L, 9)
    blocks = torch.stack([grasp.covariances[:, 3 * i : 3 * i + 3, 3 * i : 3 * i + 3] for i in range(3)], 1)
    block_eig = torch.linalg.eigvalsh(blocks)  # (K, 3, 3)

    def block_scalar(d: Tensor, extreme: int) -> Tensor:
        d = d.repeat_interleave(3, dim=-1)  # (K, 9)
        scaled = grasp.covariances / torch.sqrt(d.unsqueeze(-1) * d.unsqueeze(-2))
        return torch.linalg.eigvalsh(scaled)[:, extreme, None].clamp_min(0.0) * d

    d_hi = block_scalar(block_eig[..., -1], -1)
    d_lo = block_scalar(block_eig[..., 0].clamp_min(1e-300), 0)
    upper = reach.covariances.unsqueeze(0) + torch.diag_embed(d_hi).unsqueeze(1)  # (K, L, 9, 9)
    chol = torch.linalg.cholesky(upper)
    P_kl = torch.linalg.solve_triangular(chol, eye.expand_as(chol), upper=False).mT
    lower = reach.covariances.unsqueeze(0) + torch.diag_embed(d_lo).unsqueeze(1)
    log_det_low = torch.maximum(
        torch.linalg.slogdet(lower)[1], torch.log(sig_l.unsqueeze(0) + lam_k[:, :1, None]).sum(-1)
    )  # (K, L)
    c_kl = (
        torch.log(grasp.weights).unsqueeze(-1) + torch.log(reach.weights) - 0.5 * (9 * _LOG_2PI + log_det_low)
    )
    # The slice bound: max over eta of pi_k N(eta | mu'_k, Sigma'_k) pi_l N(eta | mu_l, Sigma_l) is
    # pi_k pi_l (2 pi)^-9 exp(-q_kl / 2) / sqrt(det Sigma_k det Sigma_l), q_kl = (mu'_k - mu_l)^T S^-1 (...):
    # the weight bound's constant c_kl plus e_kl (det S cancels).
    log_det_k = torch.linalg.slogdet(grasp.covariances)[1]
    log_det_l = torch.linalg.slogdet(reach.covariances)[1]
    e_kl = (
        torch.log(grasp.weights).unsqueeze(-1)
        + torch.log(reach.weights)
        - 9 * _LOG_2PI
        - 0.5 * (log_det_k.unsqueeze(-1) + log_det_l)
        - c_kl
    )
    extra = [torch.log(grasp.weights), torch.log(reach.weights), P_kl, c_kl, e_kl]
    return tuple(np.ascontiguousarray(x.numpy(), dtype=np.float64) for x in g + r + extra)


def _check_stride(cfg: PlannerConfig, backend: str) -> None:
    if backend == "torch" and cfg.slice_stride != 1:
        raise ConfigError(
            f"key 'slice_stride': {cfg.slice_stride} needs the numba backend (the torch search visits "
            "every slice); use slice_stride 1 or install numba"
        )


def _threshold(from_cfg: float | None, from_model: float | None, name: str) -> float:
    if from_cfg is not None:
        return float(from_cfg)
    if from_model is not None:
        return from_model
    raise ConfigError(
        f"no {name} likelihood threshold: set '{name}_log_threshold' in PlannerConfig or fit the model's "
        f"threshold (GaussianMixture.fit_threshold)"
    )
