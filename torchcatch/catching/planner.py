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
- Product components are formed explicitly (eq. 8-10, one 9 x 9 Cholesky each) only to choose the
  start of the ascent. Pruning keeps, per slice, the ``keep_top`` heaviest product components
  (exact eq. 10 weights), minus any lighter than ``prune_ratio`` times the heaviest; the start is
  the mean of the kept component closest to the current hand pose (Euclidean distance in the 9-D
  pose space by default, or in position only; the paper's "6-D" is ambiguous). To avoid forming all
  K x L products, ``candidates`` pairs per slice are first short-listed by a cheap score, the reach
  density at the moved grasp mean, ``log pi_k pi_l N(mu'_k | mu_l, Sigma_l)`` (eq. 10 uses
  ``Sigma'_k + Sigma_l``; grasp covariances are much smaller than reach ones), and the exact
  weights are computed for the short list only.

The palm constraint (eq. 12, read with the paper's text): the palm normal ``n`` must make an angle
of at most ``arccos(d)`` with the object's incoming direction ``-v / |v|``, i.e.
``dot(n, -v / |v|) >= d`` (d = 0.5 allows 60 degrees). After every Gram-Schmidt step a violating
pose is rotated, about ``n x (-v)``, by the smallest angle that puts ``n`` on the cone boundary
(the nearest rotation, in geodesic distance, whose palm satisfies the constraint), so the ascent
is a projected fixed-point iteration and every returned pose satisfies the constraint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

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
# Poses are projected slightly inside the palm cone, so rounding never puts a returned pose outside.
_PALM_MARGIN = 1e-4
_TINY_SPEED = 1e-9  # m/s; below it the object has no direction and the palm constraint is void


@dataclass
class PlannerConfig:
    """Options of :class:`CatchPlanner`."""

    seed: int = 0  # seeds the samples that set the position-reachability threshold
    steps: int = 12  # ascent steps per slice (12: agreement with the 20-step NumPy search)
    step_size: float = 1.0  # relaxation of each step: eta += step_size * (eta_fixed_point - eta)
    candidates: int = 24  # product components formed explicitly per slice (short-listed by the cheap score)
    keep_top: int = 6  # of those, the heaviest kept per slice (exact eq. 10 weights) ...
    prune_ratio: float = 1e-3  # ... unless lighter than this times the heaviest
    palm_d: float = 0.5  # eq. 12: cos of the largest angle between palm normal and -v (0.5: 60 deg)
    palm_axis: Literal["+x", "-x", "+y", "-y", "+z", "-z"] = "-x"  # palm normal = sign * R[:, axis]
    selection: Literal["max_likelihood", "earliest_feasible"] = "max_likelihood"
    init_distance: Literal["pose9", "position"] = "pose9"  # metric to pick the start component
    dtype: Literal["float32", "float64"] = "float32"
    grasp_log_threshold: float | None = None  # None: the grasp model's own threshold
    reach_log_threshold: float | None = None  # None: the reach model's own threshold
    position_log_threshold: float | None = None  # None: 1% quantile of reach-mixture samples
    threshold_samples: int = 4096  # samples for the default position threshold

    def __post_init__(self) -> None:
        for key in ("steps", "candidates", "keep_top", "threshold_samples"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"key '{key}': expected an int >= 1, got {value!r}")
        if self.keep_top > self.candidates:
            raise ConfigError(
                f"key 'keep_top': must be <= candidates ({self.candidates}), got {self.keep_top}"
            )
        if not 0.0 < self.step_size <= 1.0:
            raise ConfigError(f"key 'step_size': expected a value in (0, 1], got {self.step_size!r}")
        if not 0.0 < self.prune_ratio < 1.0:
            raise ConfigError(f"key 'prune_ratio': expected a value in (0, 1), got {self.prune_ratio!r}")
        if not -1.0 < self.palm_d < 1.0:
            raise ConfigError(f"key 'palm_d': expected a cosine in (-1, 1), got {self.palm_d!r}")
        if self.palm_axis not in _PALM_AXES:
            raise ConfigError(str(unknown("palm axis", self.palm_axis, _PALM_AXES)))
        if self.dtype not in _DTYPES:
            raise ConfigError(str(unknown("dtype", self.dtype, _DTYPES)))


@dataclass
class PlanResult:
    """The best catching configuration of one forecast, with the per-slice figures behind it.

    Attributes:
        eta: (9,) catching pose [p; R[:, 0]; R[:, 1]], orthonormal columns, robot base frame.
        t: catching time, the forecast time of the chosen slice (s).
        log_likelihood: log p_grasp(eta) + log p_reach(eta) at the chosen slice.
        index: the chosen slice.
        feasible: both thresholds met and the palm constraint held at the chosen slice; when no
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


class OrientationResult(NamedTuple):
    """Best orientation at given positions: ``eta (N, 9)`` (positions unchanged) and its log-density."""

    eta: Tensor
    log_likelihood: Tensor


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


def project_palm(R: Tensor, incoming: Tensor, d: float, axis: str = "-x") -> Tensor:
    """Rotate each R by the smallest angle that makes its palm normal satisfy eq. 12.

    The palm normal is ``n = sign * R[:, axis]``; the constraint is ``dot(n, u) >= d`` with u the
    unit incoming direction ``-v / |v|``. A violating R is rotated about ``n x u`` until the angle
    between n and u is ``arccos(d)`` (minus a tiny margin); where u = 0 nothing changes.

    Args:
        R: (..., 3, 3) rotations.
        incoming: (..., 3) unit vectors -v / |v|, or zero where the object has no velocity.
        d: cosine threshold in (-1, 1).
        axis: one of "+x", "-x", "+y", "-y", "+z", "-z".

    Returns:
        (..., 3, 3) rotations satisfying the constraint.
    """
    col, sign = _palm_spec(axis)
    n = sign * R[..., :, col]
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
        reach: reachable-space mixture in the robot base frame (9-D), same forms.
        cfg: options; thresholds not given there come from the models' ``log_threshold``.

    Raises:
        ShapeError, DataError: invalid mixtures.
        ConfigError: a likelihood threshold is neither in ``cfg`` nor in the model.
    """

    def __init__(self, grasp: Any, reach: Any, cfg: PlannerConfig | None = None) -> None:
        self.cfg = cfg = cfg or PlannerConfig()
        self.grasp, grasp_thr = as_raw_mixture(grasp, "grasp")
        self.reach, reach_thr = as_raw_mixture(reach, "reach")
        self.grasp_log_threshold = _threshold(cfg.grasp_log_threshold, grasp_thr, "grasp")
        self.reach_log_threshold = _threshold(cfg.reach_log_threshold, reach_thr, "reach")
        self.dtype = _DTYPES[cfg.dtype]
        self._palm_col, self._palm_sign = _palm_spec(cfg.palm_axis)
        self._g = _gaussians(self.grasp, self.dtype)
        self._r = _gaussians(self.reach, self.dtype)
        K, L = self.n_grasp, self.n_reach
        dt = self.dtype
        self._grasp_means = self.grasp.means.to(dt)
        self._grasp_cov = self.grasp.covariances.to(dt)
        self._reach_means = self.reach.means.to(dt)
        self._reach_cov = self.reach.covariances.to(dt)
        # Short-list score log pi_k + log pi_l + log N(mu'_k | mu_l, Sigma_l): log pi_k plus reach terms.
        self._log_wk = torch.log(self.grasp.weights).to(dt)
        self._n_cand = min(cfg.candidates, K * L)
        self._n_keep = min(cfg.keep_top, self._n_cand)
        pos = RawMixture(self.reach.weights, self.reach.means[:, :3], self.reach.covariances[:, :3, :3])
        self._pos = _gaussians(pos, torch.float64)
        self.position_log_threshold = cfg.position_log_threshold
        if self.position_log_threshold is None:
            self.position_log_threshold = self._sample_position_threshold()

    @property
    def n_grasp(self) -> int:
        return self.grasp.weights.shape[0]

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
        for name, x, shape in (
            ("obj_p", p, (T, 3)),
            ("obj_R", R, (T, 3, 3)),
            ("obj_v", v, (T, 3)),
            ("hand_eta", hand, (9,)),
        ):
            if tuple(x.shape) != shape:
                raise ShapeError(f"{name} must be {shape} for T = {T} slices, got shape {tuple(x.shape)}")
        for name, x in (("forecast_t", ts), ("obj_p", p), ("obj_R", R), ("obj_v", v), ("hand_eta", hand)):
            if not torch.isfinite(x).all():
                raise DataError(f"{name} contains NaN or infinite values")
        err = (R.mT @ R - torch.eye(3, dtype=dt)).abs().amax()
        if err > 1e-3 or (torch.linalg.det(R) < 0).any():
            raise DataError(
                f"obj_R must be rotation matrices (max |R^T R - I| <= 1e-3, det +1), got error {float(err):.3g}"
            )
        return ts, p, R, v, hand

    # ------------------------------------------------------------------ the search
    def plan(
        self, forecast_t: Tensor, obj_p: Tensor, obj_R: Tensor, obj_v: Tensor, hand_eta: Tensor
    ) -> PlanResult:
        """Best catching pose and time over all forecast slices at once.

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
        ts, p, R, v, hand = self._inputs(forecast_t, obj_p, obj_R, obj_v, hand_eta)
        with torch.no_grad():
            out = self._search(p, R, v, hand)
        return self._select(ts, out)

    def _search(self, p: Tensor, R: Tensor, v: Tensor, hand: Tensor) -> dict[str, Tensor]:
        cfg = self.cfg
        T = p.shape[0]
        K, L, M = self.n_grasp, self.n_reach, self._n_cand
        W = _omega(R)  # (T, 9, 9)
        u = _incoming(v)  # (T, 3)
        P_obj = torch.cat([(p.unsqueeze(-2) @ R).squeeze(-2), p.new_zeros(T, 6)], dim=-1)  # Omega^T P

        # Start: short-list pairs by the reach density at the moved grasp means, then exact eq. 8-10.
        mu_g = _move_means(self._grasp_means, R, p)  # (T, K, 9)
        score = (_component_log_probs(self._r, mu_g) + self._log_wk.unsqueeze(-1)).reshape(T, K * L)
        idx = torch.topk(score, M, dim=-1).indices  # (T, M)
        k_idx, l_idx = idx // L, idx % L
        cov_g = W.unsqueeze(1) @ self._grasp_cov[k_idx] @ W.mT.unsqueeze(1)  # (T, M, 9, 9)
        cov_r = self._reach_cov[l_idx]
        mean_r = self._reach_means[l_idx]
        delta = torch.gather(mu_g, 1, k_idx.unsqueeze(-1).expand(T, M, 9)) - mean_r
        chol, _ = torch.linalg.cholesky_ex(cov_g + cov_r)
        x = torch.cholesky_solve(delta.unsqueeze(-1), chol)
        means = mean_r + (cov_r @ x).squeeze(-1)  # eq. 9 as mu_l + Sigma_l S^-1 (mu'_k - mu_l)
        log_det = 2.0 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
        log_w = (  # eq. 10 exactly: log pi_k + log pi_l + log N(mu'_k | mu_l, Sigma'_k + Sigma_l)
            self._log_wk[k_idx]
            + torch.log(self.reach.weights.to(self.dtype))[l_idx]
            - 0.5 * (9 * _LOG_2PI + log_det + (delta.unsqueeze(-1) * x).sum((-2, -1)))
        )
        top = torch.topk(log_w, self._n_keep, dim=-1)
        log_w = top.values  # sorted, the heaviest first
        means = torch.gather(means, 1, top.indices.unsqueeze(-1).expand(T, self._n_keep, 9))
        kept = log_w >= log_w[:, :1] + math.log(cfg.prune_ratio)
        diff = means - hand
        if cfg.init_distance == "position":
            diff = diff[..., :3]
        dist = torch.where(kept, diff.square().sum(-1), torch.full_like(log_w, math.inf))
        start = torch.gather(means, 1, dist.argmin(-1).view(T, 1, 1).expand(T, 1, 9)).squeeze(1)

        eta = self._project(start, u)
        start = eta
        for _ in range(cfg.steps):
            eta_new = self._step(eta, W, R, p, P_obj)
            if cfg.step_size != 1.0:
                eta_new = eta + cfg.step_size * (eta_new - eta)
            eta = self._project(eta_new, u)
        log_g, log_r = self._log_probs(eta, R, p)
        n = self._palm_sign * eta[:, 3:6] if self._palm_col == 0 else self._palm_normal(eta)
        palm_cos = torch.where(u.abs().sum(-1) > 0, (n * u).sum(-1), torch.ones_like(log_g))
        feasible = (
            (log_g >= self.grasp_log_threshold)
            & (log_r >= self.reach_log_threshold)
            & (palm_cos >= cfg.palm_d)
        )
        return {
            "eta": eta,
            "start": start,
            "log_g": log_g,
            "log_r": log_r,
            "palm_cos": palm_cos,
            "feasible": feasible,
            "kept": kept.sum(-1),
        }

    def _palm_normal(self, eta: Tensor) -> Tensor:
        R = gram_schmidt(eta[..., 3:6], eta[..., 6:9])
        return self._palm_sign * R[..., :, self._palm_col]

    def _project(self, eta: Tensor, u: Tensor) -> Tensor:
        """Gram-Schmidt on the orientation columns, then the palm-cone projection."""
        R = project_palm(gram_schmidt(eta[..., 3:6], eta[..., 6:9]), u, self.cfg.palm_d, self.cfg.palm_axis)
        return torch.cat([eta[..., :3], R[..., :, 0], R[..., :, 1]], dim=-1)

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

    def _step(self, eta: Tensor, W: Tensor, R: Tensor, p: Tensor, P_obj: Tensor) -> Tensor:
        """One ascent step of the joint density: mean-shift quadratic (eq. 11), maximized on the manifold.

        eta (T, 9) -> (T, 9); W = Omega (T, 9, 9), P_obj = Omega^T P (T, 9).
        """
        rg = torch.softmax(_component_log_probs(self._g, self._to_object(eta, R, p)), dim=-1)
        rr = torch.softmax(_component_log_probs(self._r, eta), dim=-1)
        ig = rg @ self._g.info  # object frame: [sum r_k Lambda_k, sum r_k Lambda_k mu_k]
        ir = rr @ self._r.info
        Ag = ig[:, :81].view(-1, 9, 9)
        # robot frame: Lambda'_k = Omega Lambda_k Omega^T, Lambda'_k mu'_k = Omega (Lambda_k mu_k + Lambda_k Omega^T P)
        A = W @ Ag @ W.mT + ir[:, :81].view(-1, 9, 9)
        b = (W @ (ig[:, 81:] + (Ag @ P_obj.unsqueeze(-1)).squeeze(-1)).unsqueeze(-1)).squeeze(-1) + ir[:, 81:]
        return tangent_step(eta, A, b)

    def _select(self, ts: Tensor, out: dict[str, Tensor]) -> PlanResult:
        joint = out["log_g"] + out["log_r"]
        feasible = out["feasible"]
        any_feasible = bool(feasible.any())
        if any_feasible and self.cfg.selection == "earliest_feasible":
            index = int(torch.nonzero(feasible)[0, 0])
        elif any_feasible:
            index = int(torch.where(feasible, joint, torch.full_like(joint, -math.inf)).argmax())
        else:
            index = int(joint.argmax())
        return PlanResult(
            eta=out["eta"][index],
            t=float(ts[index]),
            log_likelihood=float(joint[index]),
            index=index,
            feasible=any_feasible,
            slice_eta=out["eta"],
            slice_start=out["start"],
            slice_log_likelihood=joint,
            slice_grasp_log_prob=out["log_g"],
            slice_reach_log_prob=out["log_r"],
            slice_palm_cos=out["palm_cos"],
            slice_feasible=feasible,
            slice_kept=out["kept"],
        )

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
            R = project_palm(R, u, self.cfg.palm_d, self.cfg.palm_axis)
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


def _threshold(from_cfg: float | None, from_model: float | None, name: str) -> float:
    if from_cfg is not None:
        return float(from_cfg)
    if from_model is not None:
        return from_model
    raise ConfigError(
        f"no {name} likelihood threshold: set '{name}_log_threshold' in PlannerConfig or fit the model's "
        f"threshold (GaussianMixture.fit_threshold)"
    )
